"""Top-1 grasp accuracy of a PyTorch network in Python, mirroring `tfgrasp-quantize eval`.

For networks the Rust engine cannot run (e.g. a PatchExpand variant), and for scoring
training-set fit without a subprocess. The pipeline follows the reference, as the Rust
one does: the Cornell crop around the mean of the ground-truth corners
(`data.view(..., Augment.none())`), `clip(d - mean, -1, 1)`, Gaussian blur sigma 2 of the
quality map (edge-replicated, truncate 4), the strongest pixel above 0.2 outside a
20-pixel border as the top-1 grasp, angle the axial mean of `atan2(sin, cos) / 2` (the
engine's default `AngleAverage::Axial`: `atan2` of the blurred sine and cosine of the
doubled angle, halved; `axial=False` blurs the angle itself, as the reference does) and
width `150 * width` blurred (sigma 2 / 1) at that pixel, jaw = length / 2; correct when the rectangle has IoU
> 0.25 with a ground-truth rectangle (coordinates rounded, as the reference loads them)
whose angle is within 30 degrees. Differences from the Rust scorer: OpenCV inpainting of
depth holes (over the full frame) instead of the crop-local fill, and a convex
point-in-polygon raster; `test_pyeval.py` checks the agreement on real checkpoints.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

import data

BORDER = 20
THRESHOLD = 0.2
IOU = 0.25
ANGLE = math.pi / 6


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    r = int(4 * sigma + 0.5)
    return cv2.GaussianBlur(a, (2 * r + 1, 2 * r + 1), sigma, borderType=cv2.BORDER_REPLICATE)


def top_grasp(maps, axial: bool = True):
    """(row, col, angle, length, jaw) of the strongest grasp, or None."""
    q, c, s, w = (np.asarray(m, np.float32) for m in maps)
    qb = _blur(q, 2.0)
    inner = qb[BORDER:-BORDER, BORDER:-BORDER]
    idx = np.unravel_index(int(np.argmax(inner)), inner.shape)
    if inner[idx] <= THRESHOLD:
        return None
    r, col = idx[0] + BORDER, idx[1] + BORDER
    doubled = np.arctan2(s, c)
    if axial:
        ang = math.atan2(_blur(np.sin(doubled), 2.0)[r, col], _blur(np.cos(doubled), 2.0)[r, col]) / 2
    else:
        ang = _blur(doubled / 2, 2.0)[r, col]
    length = 150.0 * _blur(w, 1.0)[r, col]
    return r, col, float(ang), float(length), float(length) / 2


def corners(g) -> np.ndarray:
    """`Grasp::corners` of `core/src/grasp.rs`: (4, 2) row/col."""
    r, c, a, length, jaw = g
    dy, dx = math.sin(a), math.cos(a)
    h, j = length / 2, jaw / 2
    r1, c1, r2, c2 = r + h * dy, c - h * dx, r - h * dy, c + h * dx
    return np.array([[r1 - j * dx, c1 - j * dy], [r2 - j * dx, c2 - j * dy],
                     [r2 + j * dx, c2 + j * dy], [r1 + j * dx, c1 + j * dy]])


def _mask(rect: np.ndarray, side: int = 400) -> np.ndarray:
    rr, cc = np.mgrid[-88:side - 88, -88:side - 88].astype(np.float64)
    sign = []
    for i in range(4):
        p, q = rect[i], rect[(i + 1) % 4]
        sign.append((q[0] - p[0]) * (cc - p[1]) - (q[1] - p[1]) * (rr - p[0]))
    sign = np.stack(sign)
    return (sign >= -1e-9).all(0) | (sign <= 1e-9).all(0)


def rect_angle(r: np.ndarray) -> float:
    d = r[1] - r[0]
    return (math.atan2(-d[0], d[1]) + math.pi / 2) % math.pi - math.pi / 2


def correct(g, gt_rects: np.ndarray) -> bool:
    if g is None:
        return False
    det = corners(g)
    m = _mask(det)
    a = rect_angle(det)
    for gt in gt_rects:
        d = (a - rect_angle(gt) + math.pi / 2) % math.pi - math.pi / 2
        if abs(d) > ANGLE:
            continue
        mg = _mask(gt)
        inter = (m & mg).sum()
        if inter / max(1, (m | mg).sum()) > IOU:
            return True
    return False


def eval_crop(sample: data.Sample):
    """(input (1, 224, 224), ground-truth rectangles in the crop) of the reference crop."""
    x, _ = data.view(sample, data.Augment.none(), None)
    h, w = sample.depth.shape
    centre = sample.rects.reshape(-1, 2).mean(axis=0).astype(np.int64)
    top = min(max(centre[0] - data.OUT // 2, 0), h - data.OUT)
    left = min(max(centre[1] - data.OUT // 2, 0), w - data.OUT)
    rects = np.round(sample.rects).astype(np.float64) - np.array([top, left], np.float64)
    return x, rects


@torch.no_grad()
def accuracy(net: torch.nn.Module, samples: list[data.Sample], batch: int = 8,
             axial: bool = True):
    """(correct, images, per-image list of bools) of top-1 on `samples` (`axial`: see
    `top_grasp`)."""
    was = net.training
    net.eval()
    ok = []
    for i in range(0, len(samples), batch):
        crops = [eval_crop(s) for s in samples[i : i + batch]]
        x = torch.from_numpy(np.stack([c[0] for c in crops]))
        out = [o[:, 0].float().numpy() for o in net(x)]
        for k, (_, rects) in enumerate(crops):
            ok.append(correct(top_grasp([o[k] for o in out], axial), rects))
    net.train(was)
    return sum(ok), len(ok), ok
