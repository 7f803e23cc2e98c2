"""Writes core/tests/fixtures/table_surface.json: `data.normalise` with the table-surface
input on real Cornell crops, for `core/tests/preprocess_parity.rs`, which checks that the
engine's `DepthNorm::TableSurface` prepares the same network input as the trainer.

    weights/train/.venv/bin/python weights/train/table_fixture.py

Each crop is the 224x224 window the evaluation takes of a Cornell depth frame (around the
mean of the ground-truth corners), free of holes (so no inpainting enters); the fixture holds the surface's coefficients and the
normalised input at every 8th pixel of every 8th row, with its mean over the whole crop.
"""

from __future__ import annotations

import json
import os
import pathlib

import cv2
import numpy as np

import data

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = pathlib.Path(os.environ.get("TFGRASP_SHARED", REPO.parent / "shared"))
CORNELL = SHARED / "data" / "cornell" / "01"
OUT = REPO / "core" / "tests" / "fixtures" / "table_surface.json"
# Frames with objects of several sizes and shapes.
SAMPLES = ["pcd0100", "pcd0121", "pcd0150", "pcd0177"]
STEP = 8


def main():
    records = []
    data.INPUT = "table"
    for sid in SAMPLES:
        frame = cv2.imread(str(CORNELL / f"{sid}d.tiff"), cv2.IMREAD_UNCHANGED)
        centre = data.read_rects(CORNELL / f"{sid}cpos.txt").reshape(-1, 2).mean(axis=0)
        top, left = (min(max(int(v) - data.OUT // 2, 0), n - data.OUT)
                     for v, n in zip(centre, frame.shape))
        crop = frame[top : top + data.OUT, left : left + data.OUT].astype(np.float32)
        if not (np.isfinite(crop).all() and (crop > 0).all()):
            raise SystemExit(f"{sid}: the crop at ({top}, {left}) has holes")
        surface = data.table_surface(crop)
        x = data.normalise(crop)
        records.append({
            "sample": sid, "top": top, "left": left, "step": STEP,
            "surface_corners": [float(surface[0, 0]), float(surface[0, -1]),
                                float(surface[-1, 0]), float(surface[-1, -1])],
            "input_mean": float(x.astype(np.float64).mean()),
            "input": [float(v) for v in x[::STEP, ::STEP].ravel()],
        })
    OUT.write_text(json.dumps({"crops": records}) + "\n")
    print(f"wrote {OUT} ({len(records)} crops)")


if __name__ == "__main__":
    main()
