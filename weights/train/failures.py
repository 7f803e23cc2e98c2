"""What goes wrong in a checkpoint's wrong top-1 grasps on Cornell (pyeval's scoring).

Each wrong image is put in the first class that makes its grasp correct, trying the
ground-truth rectangles nearest the grasp centre first:

- `angle`: the rectangle's angle at the network's centre, length and jaw;
- `length`: the rectangle's length (and the jaw the scorer derives from it, half the
  length) at the network's centre and angle;
- `angle+length`: the rectangle's angle and length at the network's centre;
- `jaw`: the rectangle's angle, length and jaw (the network predicts no jaw: the scorer's
  is half the length, the reference's convention);
- `position`: none of these (the centre is off every rectangle; the distance to the nearest
  rectangle centre is printed);
- `none`: no grasp above the quality threshold.

    python weights/train/failures.py runs/R/fold0/model.pt --fold 0

prints the held-out and the training images of the fold apart (the input, mean or table,
comes from the checkpoint).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import data
import model
import pyeval
import train


def failure(g, rects: np.ndarray) -> str:
    """The class of a wrong grasp `g` (see the module doc)."""
    if g is None:
        return "none"
    row, col, angle, length, jaw = g
    centres = rects.mean(axis=1)
    dist = np.hypot(centres[:, 0] - row, centres[:, 1] - col)
    for i in np.argsort(dist):
        gt = rects[i]
        gt_angle = pyeval.rect_angle(gt)
        gt_length = float(np.hypot(*(gt[1] - gt[0])))
        gt_jaw = float(np.hypot(*(gt[2] - gt[1])))
        if pyeval.correct((row, col, gt_angle, length, jaw), rects):
            return "angle"
        if pyeval.correct((row, col, angle, gt_length, gt_length / 2), rects):
            return "length"
        if pyeval.correct((row, col, gt_angle, gt_length, gt_length / 2), rects):
            return "angle+length"
        if pyeval.correct((row, col, gt_angle, gt_length, gt_jaw), rects):
            return "jaw"
    return f"position({dist.min():.0f}px)"


@torch.no_grad()
def classify(net: torch.nn.Module, samples: list[data.Sample]) -> list[tuple[str, str]]:
    """(id, "ok" or the failure class) of each sample's top-1 grasp."""
    net.eval()
    out = []
    for s in samples:
        x, rects = pyeval.eval_crop(s)
        maps = [m[0, 0].float().numpy() for m in net(torch.from_numpy(x[None]))]
        g = pyeval.top_grasp(maps)
        out.append((s.id, "ok" if pyeval.correct(g, rects) else failure(g, rects)))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--fold", type=int, required=True, help="the fold whose images are held out")
    p.add_argument("--cornell", default=str(train.SHARED / "data" / "cornell"))
    a = p.parse_args()
    net = model.load(a.checkpoint)
    data.INPUT = net.input
    samples = data.load_dir(a.cornell)
    held = set(train.folds([s.id for s in samples], a.fold))
    results = classify(net, samples)
    for name, keep in (("held out", True), ("trained on", False)):
        part = [(i, k) for i, k in results if (i in held) == keep]
        wrong = [f"{i}:{k}" for i, k in part if k != "ok"]
        print(f"{name}: {len(part) - len(wrong)}/{len(part)} correct; wrong: {' '.join(wrong)}")


if __name__ == "__main__":
    main()
