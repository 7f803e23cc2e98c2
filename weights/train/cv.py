"""Image-wise 5-fold cross-validation of a training recipe on the 80 Cornell images.

    python weights/train/cv.py --recipe c24-mix            # every fold not yet done
    python weights/train/cv.py --recipe c24-mix --folds 1,3  # a subset (a second worker)
    python weights/train/cv.py --recipe c24-mix --summary    # only print the table

Proceeds fold by fold: a fold with `runs/RECIPE/foldK/result.json` is done; a fold with
`last.pt` resumes where it stopped. Each fold trains on 64 images (plus the recipe's
simulated scenes) and is scored on its 16 held-out images with `tfgrasp-quantize eval`
(f32, top-1, rasterised IoU, the engine's default post-processing) on the last checkpoint,
never a selected one; `result.json` keeps the trainer's own (`pyeval.py`) score beside it.
`--rescore` scores finished folds again with the current engine (after a change to the
engine's post-processing). `runs/RECIPE/summary.json` holds per-fold results and mean /
spread over finished folds.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import train  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent

# Each recipe is a list of train.py arguments (besides --out and --fold).
RECIPES = {
    # Cornell only, the augmentations of data.Augment.
    "c24-cornell": ["--embed", "24", "--steps", "3000", "--bf16"],
    # Cornell and 1905 simulated scenes (seeds 1,000,000-1,001,999), half of each batch.
    "c24-mix": ["--embed", "24", "--steps", "3000", "--bf16", "--sim-scenes", "2000",
                "--sim-fraction", "0.5"],
    # The fixes of README "Why the network did not learn": input x10 (folded into the patch
    # embedding on export) and the pixel-shuffle PatchExpand (scored by pyeval, as train.py
    # scores every --shuffle run).
    "c24s-cornell": ["--embed", "24", "--steps", "1500", "--bf16", "--input-scale", "10",
                     "--shuffle", "--eval-every", "250"],
    # c24s-cornell without the rotation augmentation (under it the cos/sin heads stay at 0).
    "c24s-norot-cornell": ["--embed", "24", "--steps", "3000", "--bf16", "--input-scale", "10",
                           "--shuffle", "--no-rotate", "--eval-every", "250"],
    # Input x10 alone, in the reference layout (runs in the engine).
    "c24x10-cornell": ["--embed", "24", "--steps", "1500", "--bf16", "--input-scale", "10",
                       "--eval-every", "250"],
    # c24s-norot-cornell with half of each batch from the 1905 simulated scenes of c24-mix
    # (their objects lie at every yaw, so the angle heads see rotations in the data itself).
    "c24s-norot-mix": ["--embed", "24", "--steps", "3000", "--bf16", "--input-scale", "10",
                       "--shuffle", "--no-rotate", "--sim-scenes", "2000", "--sim-fraction",
                       "0.5"],
    # c24s-norot-mix trained twice as long (the cosine schedule spans the 6000 steps).
    "c24s-norot-mix-6k": ["--embed", "24", "--steps", "6000", "--bf16", "--input-scale", "10",
                          "--shuffle", "--no-rotate", "--sim-scenes", "2000", "--sim-fraction",
                          "0.5"],
    # c24s-norot-mix with cos, sin and width scored against the best-matching rectangle
    # where rectangles overlap (train.best_label_loss).
    "c24s-norot-mix-best": ["--embed", "24", "--steps", "3000", "--bf16", "--input-scale",
                            "10", "--shuffle", "--no-rotate", "--sim-scenes", "2000",
                            "--sim-fraction", "0.5", "--grasp-loss", "best"],
    # c24s-norot-mix at the paper's width (embed 48): the recipe the shipped embed-48 model needs.
    "c48s-norot-mix": ["--embed", "48", "--steps", "3000", "--bf16", "--input-scale", "10",
                       "--shuffle", "--no-rotate", "--sim-scenes", "2000", "--sim-fraction",
                       "0.5"],
    # c24s-norot-mix with the authors' rotations (multiples of 90 degrees) and a lower
    # learning rate (3e-4, 300-step warm-up; the authors train at 1e-4): on single boxes the
    # angle learnt under any-angle rotations at 1e-3 was lost again within 100 steps.
    # f32: bfloat16 autocast ran at 14 s a step here against 1.2-2 s for f32 (2026-12-23).
    "c24s-quarter-mix": ["--embed", "24", "--steps", "3000", "--input-scale", "10",
                         "--shuffle", "--quarter-turns", "--lr", "3e-4", "--warmup", "300",
                         "--sim-scenes", "2000", "--sim-fraction", "0.5"],
    # c24s-quarter-mix with rotations by any angle (on single boxes the angle is learnt under
    # them at this learning rate: README "The learning rate").
    "c24s-rot-mix": ["--embed", "24", "--steps", "3000", "--input-scale", "10", "--shuffle",
                     "--lr", "3e-4", "--warmup", "300", "--sim-scenes", "2000",
                     "--sim-fraction", "0.5"],
    # c24s-quarter-mix with cos, sin and width scored against the best-matching rectangle
    # (train.best_label_loss): at 3e-4 the map loss still left the angle constant at step 1000.
    "c24s-quarter-mix-best": ["--embed", "24", "--steps", "3000", "--input-scale", "10",
                              "--shuffle", "--quarter-turns", "--lr", "3e-4", "--warmup",
                              "300", "--sim-scenes", "2000", "--sim-fraction", "0.5",
                              "--grasp-loss", "best"],
    # Cornell alone (no simulated scenes, in which few objects show an axis), rotations by any
    # angle, lr 3e-4: does the angle follow real objects under rotations at this rate?
    "c24s-rot-cornell": ["--embed", "24", "--steps", "3000", "--input-scale", "10",
                         "--shuffle", "--lr", "3e-4", "--warmup", "300"],
    # c24s-rot-mix started from a network that has learnt single boxes (300 steps of
    # angle_learn.py, runs/boxes300.pt): from it the random scenes' angle is learnt.
    "c24s-rot-mix-boxinit": ["--embed", "24", "--steps", "3000", "--input-scale", "10",
                             "--shuffle", "--lr", "3e-4", "--warmup", "300", "--sim-scenes",
                             "2000", "--sim-fraction", "0.5",
                             "--init", str(HERE / "runs" / "boxes300.pt")],
    # c24s-rot-mix-boxinit on the table-surface input (`--input table`): clip(d - table, -1, 1)
    # with the table's fitted quadratic surface instead of the crop's mean, which leaves a
    # Cornell table's tilt and curvature in the input (simulated tables are flat).
    "c24s-rot-mix-boxinit-table": ["--embed", "24", "--steps", "3000", "--input-scale", "10",
                                   "--shuffle", "--lr", "3e-4", "--warmup", "300",
                                   "--sim-scenes", "2000", "--sim-fraction", "0.5",
                                   "--init", str(HERE / "runs" / "boxes300.pt"),
                                   "--input", "table"],
    # c24s-rot-mix-boxinit trained twice as long (the cosine schedule spans the 6000
    # steps): its held-out top-1 still climbed at step 3000.
    "c24s-rot-mix-boxinit-6k": ["--embed", "24", "--steps", "6000", "--input-scale", "10",
                                "--shuffle", "--lr", "3e-4", "--warmup", "300",
                                "--sim-scenes", "2000", "--sim-fraction", "0.5",
                                "--init", str(HERE / "runs" / "boxes300.pt")],
    # c24s-rot-mix-boxinit at embed 48, from its own 300-step box network.
    "c48s-rot-mix-boxinit": ["--embed", "48", "--steps", "3000", "--input-scale", "10",
                             "--shuffle", "--lr", "3e-4", "--warmup", "300", "--sim-scenes",
                             "2000", "--sim-fraction", "0.5",
                             "--init", str(HERE / "runs" / "boxes300_e48.pt")],
    # c24s-rot-mix-boxinit-table at embed 48 (c48s-rot-mix-boxinit on the table-surface input).
    "c48s-rot-mix-boxinit-table": ["--embed", "48", "--steps", "3000", "--input-scale", "10",
                                   "--shuffle", "--lr", "3e-4", "--warmup", "300",
                                   "--sim-scenes", "2000", "--sim-fraction", "0.5",
                                   "--init", str(HERE / "runs" / "boxes300_e48.pt"),
                                   "--input", "table"],
    "c48-mix": ["--embed", "48", "--steps", "3000", "--bf16", "--sim-scenes", "2000",
                "--sim-fraction", "0.5"],
}


def summary(recipe: str) -> dict:
    root = HERE / "runs" / recipe
    per_fold = {}
    for k in range(train.FOLDS):
        f = root / f"fold{k}" / "result.json"
        if f.exists():
            per_fold[k] = json.loads(f.read_text())
    accs = [r["accuracy"] for r in per_fold.values()]
    out = {
        "recipe": recipe,
        "args": RECIPES[recipe],
        "folds_done": sorted(per_fold),
        "per_fold": per_fold,
        "mean": statistics.mean(accs) if accs else None,
        "stdev": statistics.stdev(accs) if len(accs) > 1 else None,
        "min": min(accs) if accs else None,
        "max": max(accs) if accs else None,
    }
    root.mkdir(parents=True, exist_ok=True)
    (root / "summary.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


def write_result(out: pathlib.Path, fold: int, trainer: dict) -> None:
    """`result.json` of a finished fold: `tfgrasp-quantize eval` of its `model.pt` on the
    held-out images, with the trainer's own score (`trainer`) beside it."""
    cornell = train.SHARED / "data" / "cornell"
    ids = sorted(s.id for s in train.data.load_dir(cornell))
    sd = train.torch.load(out / "model.pt", map_location="cpu", weights_only=True)
    res = train.evaluate(sd, train.folds(ids, fold), cornell)
    res["scorer"] = "tfgrasp-quantize eval"
    res["trainer"] = trainer
    (out / "result.json").write_text(json.dumps(res) + "\n")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--recipe", required=True, choices=sorted(RECIPES))
    p.add_argument("--folds", default="0,1,2,3,4")
    p.add_argument("--threads", default="1")
    p.add_argument("--summary", action="store_true")
    p.add_argument("--rescore", action="store_true")
    a = p.parse_args()
    if a.rescore:
        for k in [int(f) for f in a.folds.split(",")]:
            out = HERE / "runs" / a.recipe / f"fold{k}"
            if (out / "result.json").exists():
                prev = json.loads((out / "result.json").read_text())
                write_result(out, k, prev.get("trainer", prev))
    elif not a.summary:
        for k in [int(f) for f in a.folds.split(",")]:
            out = HERE / "runs" / a.recipe / f"fold{k}"
            if (out / "result.json").exists():
                continue
            args = train.parser().parse_args(
                RECIPES[a.recipe] + ["--out", str(out), "--fold", str(k), "--threads", a.threads]
            )
            write_result(out, k, train.run(args))
            summary(a.recipe)
    s = summary(a.recipe)
    for k, r in s["per_fold"].items():
        print(f"fold {k}: {r['correct']}/{r['images']} = {100 * r['accuracy']:.1f}%")
    if s["mean"] is not None:
        sd = f" ± {100 * s['stdev']:.1f}" if s["stdev"] is not None else ""
        print(f"{a.recipe}: top-1 {100 * s['mean']:.1f}%{sd} (folds {s['folds_done']})")


if __name__ == "__main__":
    main()
