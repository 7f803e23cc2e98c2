"""Cornell-format grasp data for training: loading, hole filling, augmentation, targets.

A sample is a depth frame in metres (H x W, any size; Cornell is 640 x 480) and its
ground-truth rectangles (N x 4 x 2 points as (row, col), the first edge along the
closing line, as in `pcdXXXXcpos.txt`). `Augment` draws a 224 x 224 view of a sample
(rotation, zoom, translation, mirror, depth noise) with the same affine map applied to
the rectangles, and `targets` rasterises them into the four training maps the way the
authors' loader does (GG-CNN): quality 1 on the middle third of each rectangle, the
rectangle's angle as cos 2a / sin 2a, and its length / 150 as width.

Without augmentation the view is the reference's evaluation crop: centred on the mean
of all rectangle corners, clamped inside the frame, normalised clip(d - mean, -1, 1).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")  # Cornell TIFFs carry a tag OpenCV warns about
import cv2  # noqa: E402
import numpy as np  # noqa: E402

OUT = 224
WIDTH_SCALE = 150.0
# How a view's depth becomes the network input: "mean", the reference's clip(d - mean, -1, 1);
# "table", clip(d - table, -1, 1) with the surface of `table_surface` (train.py --input).
INPUT = "mean"
# Grid step (pixels), rounds and height (m above the last fit) of `table_surface`.
SURFACE_STEP, SURFACE_ROUNDS, SURFACE_ABOVE = 4, 4, 0.005


@dataclasses.dataclass
class Sample:
    id: str
    depth: np.ndarray  # (H, W) float32 metres, no NaN
    rects: np.ndarray  # (N, 4, 2) float32 (row, col)


def read_rects(path: pathlib.Path) -> np.ndarray:
    """Rectangles of a `cpos.txt`: groups of four `x y` lines; groups with NaN dropped."""
    pts = []
    for line in path.read_text().split("\n"):
        parts = line.split()
        if len(parts) == 2:
            x, y = float(parts[0]), float(parts[1])
            pts.append((y, x))
    pts = np.asarray(pts, dtype=np.float32).reshape(-1, 4, 2)
    return pts[~np.isnan(pts).any(axis=(1, 2))]


def fill_holes(depth: np.ndarray) -> np.ndarray:
    """NaN / inf / non-positive pixels filled by OpenCV Navier-Stokes inpainting."""
    bad = ~np.isfinite(depth) | (depth <= 0)
    if not bad.any():
        return depth.astype(np.float32)
    d = np.where(bad, 0.0, depth).astype(np.float32)
    scale = float(np.abs(d).max()) or 1.0
    filled = cv2.inpaint(d / scale, bad.astype(np.uint8), 1, cv2.INPAINT_NS)
    return (filled * scale).astype(np.float32)


def load_dir(root: str | pathlib.Path, ids: set[str] | None = None) -> list[Sample]:
    """Every `pcdXXXXcpos.txt` with its `pcdXXXXd.tiff` in `root` and one level below."""
    root = pathlib.Path(root)
    out = []
    files = sorted(list(root.glob("pcd*cpos.txt")) + list(root.glob("*/pcd*cpos.txt")))
    for cpos in files:
        sid = re.sub(r"cpos\.txt$", "", cpos.name)
        if ids is not None and sid not in ids:
            continue
        depth = cv2.imread(str(cpos.with_name(sid + "d.tiff")), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise FileNotFoundError(cpos.with_name(sid + "d.tiff"))
        rects = read_rects(cpos)
        if len(rects) == 0:
            continue
        out.append(Sample(sid, fill_holes(depth.astype(np.float32)), rects))
    return out


def rect_params(rects: np.ndarray):
    """(centre (N,2) row/col, angle (N,), length (N,), jaw (N,)) as GG-CNN defines them."""
    d01 = rects[:, 1] - rects[:, 0]
    d12 = rects[:, 2] - rects[:, 1]
    angle = (np.arctan2(-d01[:, 0], d01[:, 1]) + np.pi / 2) % np.pi - np.pi / 2
    length = np.hypot(d01[:, 0], d01[:, 1])
    jaw = np.hypot(d12[:, 0], d12[:, 1])
    return rects.mean(axis=1), angle, length, jaw


def compact_polygons(rects: np.ndarray) -> np.ndarray:
    """The middle third (along the closing line) of each rectangle, (N, 4, 2) row/col."""
    centre, angle, length, jaw = rect_params(rects)
    l3 = length / 3
    xo, yo = np.cos(angle), np.sin(angle)
    y1, x1 = centre[:, 0] + l3 / 2 * yo, centre[:, 1] - l3 / 2 * xo
    y2, x2 = centre[:, 0] - l3 / 2 * yo, centre[:, 1] + l3 / 2 * xo
    w = jaw / 2
    return np.stack(
        [
            np.stack([y1 - w * xo, x1 - w * yo], -1),
            np.stack([y2 - w * xo, x2 - w * yo], -1),
            np.stack([y2 + w * xo, x2 + w * yo], -1),
            np.stack([y1 + w * xo, x1 + w * yo], -1),
        ],
        1,
    )


def label_layers(rects: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each rectangle's own labels: (masks (N, 224, 224) bool, the middle third of each;
    values (N, 3) float32, its cos 2a, sin 2a and width/150)."""
    masks = np.zeros((len(rects), OUT, OUT), bool)
    values = np.zeros((len(rects), 3), np.float32)
    if len(rects) == 0:
        return masks, values
    _, angle, length, _ = rect_params(rects)
    for k, (poly, a, ln) in enumerate(zip(compact_polygons(rects), angle, length)):
        m = np.zeros((OUT, OUT), np.uint8)
        cv2.fillPoly(m, [np.round(poly[:, ::-1]).astype(np.int32)], 1)
        masks[k] = m.astype(bool)
        values[k] = (np.cos(2 * a), np.sin(2 * a), min(max(ln, 0.0), WIDTH_SCALE) / WIDTH_SCALE)
    return masks, values


def targets(rects: np.ndarray) -> np.ndarray:
    """(4, 224, 224) float32: quality, cos 2a, sin 2a, width/150 for rectangles in the view.

    Where rectangles overlap, the last one's values win (the authors' loader)."""
    maps = np.zeros((4, OUT, OUT), np.float32)
    masks, values = label_layers(rects)
    for sel, v in zip(masks, values):
        maps[0][sel] = 1.0
        maps[1:, sel] = v[:, None]
    return maps


def angle_ambiguous(rects: np.ndarray, agreement: float = 0.9) -> np.ndarray:
    """(224, 224) bool: grasp pixels whose covering rectangles disagree on the angle (the
    resultant length of their (cos 2a, sin 2a) is below `agreement`): a round object's fan
    of diameters, a box graspable across either side. The image does not tell which of
    those angles the map target took."""
    masks, values = label_layers(rects)
    if len(masks) == 0:
        return np.zeros((OUT, OUT), bool)
    count = masks.sum(0)
    c = np.tensordot(values[:, 0], masks, 1)
    s = np.tensordot(values[:, 1], masks, 1)
    return (count > 0) & (np.hypot(c, s) < agreement * count)


@dataclasses.dataclass
class Augment:
    """Random view parameters; `none()` gives the reference's evaluation crop."""

    rotate: bool = True  # uniform angle in [0, 2 pi)
    quarter_turns: bool = False  # with rotate: multiples of 90 degrees only (the authors' loader)
    zoom: tuple[float, float] = (0.8, 1.25)  # >1 magnifies
    shift: float = 40.0  # crop-centre translation, pixels of the source frame
    mirror: bool = True
    noise: float = 0.002  # depth noise std (metres), drawn in [0, noise]

    @staticmethod
    def none() -> "Augment":
        return Augment(rotate=False, zoom=(1.0, 1.0), shift=0.0, mirror=False, noise=0.0)


def table_surface(d: np.ndarray) -> np.ndarray:
    """The table under a view's depth `d` (H, W), evaluated at every pixel: a quadratic
    surface in the pixel coordinates (the depth of a tilted plane seen by the Cornell camera
    curves: a plane leaves 80% of the table's pixels more than 5 mm off), fitted by least
    squares to every `SURFACE_STEP`-th pixel and refitted `SURFACE_ROUNDS` - 1 times without
    the points standing more than `SURFACE_ABOVE` above (nearer the camera than) the last fit."""
    h, w = d.shape

    def basis(r, c):
        r, c = r / h, c / w
        return np.stack([np.ones_like(r), r, c, r * r, c * c, r * c], -1)

    rr, cc = np.mgrid[0:h:SURFACE_STEP, 0:w:SURFACE_STEP].astype(np.float64)
    a = basis(rr, cc).reshape(-1, 6)
    z = d[::SURFACE_STEP, ::SURFACE_STEP].ravel().astype(np.float64)
    keep = np.ones(z.size, bool)
    coef = np.zeros(6)
    coef[0] = z.mean()
    for _ in range(SURFACE_ROUNDS):
        if keep.sum() < 6:
            break
        coef = np.linalg.lstsq(a[keep], z[keep], rcond=None)[0]
        keep = z - a @ coef > -SURFACE_ABOVE
    r, c = np.arange(h)[:, None] / h, np.arange(w)[None, :] / w
    return coef[0] + coef[1] * r + coef[2] * c + coef[3] * r * r + coef[4] * c * c + coef[5] * r * c


def normalise(d: np.ndarray) -> np.ndarray:
    """The network input of a view's depth (see `INPUT`)."""
    base = table_surface(d) if INPUT == "table" else d.mean()
    return np.clip(d - base, -1, 1).astype(np.float32)


def view(sample: Sample, aug: Augment, rng: np.random.Generator):
    """(input (1, 224, 224) float32, targets (4, 224, 224) float32) of one random view."""
    d, rects = view_rects(sample, aug, rng)
    return d, targets(rects)


def view_rects(sample: Sample, aug: Augment, rng: np.random.Generator):
    """(input (1, 224, 224) float32, the rectangles inside the view (N, 4, 2) row/col)."""
    h, w = sample.depth.shape
    centre = sample.rects.reshape(-1, 2).mean(axis=0).astype(np.int64).astype(np.float64)
    if aug == Augment.none():
        top = min(max(centre[0] - OUT // 2, 0), h - OUT)
        left = min(max(centre[1] - OUT // 2, 0), w - OUT)
        m = np.array([[1, 0, -left], [0, 1, -top]], np.float64)
    else:
        centre = centre + rng.uniform(-aug.shift, aug.shift, 2)
        if not aug.rotate:
            theta = 0.0
        elif aug.quarter_turns:
            theta = float(rng.integers(0, 4)) * np.pi / 2
        else:
            theta = rng.uniform(0, 2 * np.pi)
        s = np.exp(rng.uniform(np.log(aug.zoom[0]), np.log(aug.zoom[1])))
        c, sn = np.cos(theta), np.sin(theta)
        a = s * np.array([[c, -sn], [sn, c]])  # acts on (x=col, y=row)
        if aug.mirror and rng.random() < 0.5:
            a = a @ np.diag([-1.0, 1.0])
        t = np.array([OUT / 2, OUT / 2]) - a @ centre[::-1]
        m = np.concatenate([a, t[:, None]], 1)
    d = cv2.warpAffine(
        sample.depth, m, (OUT, OUT), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    if aug.noise > 0:
        d = d + rng.normal(0, rng.uniform(0, aug.noise), d.shape).astype(np.float32)
    d = normalise(d)
    pts = sample.rects[..., ::-1].reshape(-1, 2).astype(np.float64)  # (x, y)
    pts = pts @ m[:, :2].T + m[:, 2]
    rects = pts[:, ::-1].reshape(-1, 4, 2).astype(np.float32)
    inside = ((rects.mean(1) >= 0) & (rects.mean(1) < OUT)).all(1)
    return d[None], rects[inside]
