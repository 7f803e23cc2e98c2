"""Learnability check of the angle heads: one box of fixed size per scene at a random yaw.

    python weights/train/angle_learn.py make --out DIR --scenes 256 --seed 3000000
    python weights/train/angle_learn.py train --train DIR/train --test DIR/test --steps 600

`make` writes scene files (a 3 x 10 x 5 cm box, position jittered by +-4 cm around the
point under the camera, yaw uniform in [-pi, pi)) and exports each with
`tfgrasp sim --scene FILE --export-dataset` (noise seed `--seed + i`, >= 1,000,000: never
an evaluation seed); the last quarter goes to `DIR/test`. Only grasps across the 3 cm side
fit the gripper, so every scene has one label angle (three parallel rectangles) and the
angle is a function of the image alone.

`train` fits a fresh network (pixel shuffle, input x10, the squared-error map loss of
`train.loss_fn`) on the training scenes' evaluation crops, optionally with
`data.Augment` views, and prints every `--eval-every` steps the correlation of the cos and
sin heads with their targets on the grasp pixels of the test scenes, and the median error
of the decoded angle (`atan2(sin, cos) / 2`, the engine's rule) at those pixels, against
that of a constant prediction (the test scenes' mean label angle).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import data  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]


def make(a):
    rng = np.random.default_rng(a.seed)
    if a.seed < 1_000_000:
        raise SystemExit("seeds below 1,000,000 are evaluation scenes")
    scenes = a.out / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    n_test = a.scenes // 4
    for i in range(a.scenes):
        yaw = float(rng.uniform(-math.pi, math.pi))
        pos = [a.centre[0] + float(rng.uniform(-0.04, 0.04)),
               a.centre[1] + float(rng.uniform(-0.04, 0.04)), 0.0]
        scene = {"table_z": 0.0, "objects": [
            {"shape": {"kind": "box", "size": list(a.size)}, "position": pos, "yaw": yaw}]}
        f = scenes / f"box{i:04d}.json"
        f.write_text(json.dumps(scene))
        split = "test" if i >= a.scenes - n_test else "train"
        out = a.out / split / f"box{i:04d}"
        subprocess.run([str(REPO / "target" / "release" / "tfgrasp"), "sim", "--scene", str(f),
                        "--scenes", "1", "--seed", str(a.seed + i), "--export-dataset", str(out)],
                       check=True, capture_output=True)


def head_stats(net, samples, scale):
    import torch

    views = [data.view_rects(s, data.Augment.none(), None) for s in samples]
    with torch.no_grad():
        out = net.eval()(torch.from_numpy(np.stack([v[0] for v in views])) * scale)
    net.train()
    t = np.stack([data.targets(v[1]) for v in views])
    on = t[:, 0] > 0.5
    c, s = out[1][:, 0].float().numpy(), out[2][:, 0].float().numpy()
    q = out[0][:, 0].float().numpy()
    stats = {"corr_quality": round(float(np.corrcoef(q.ravel(), t[:, 0].ravel())[0, 1]), 3)}
    # Every grasp pixel, and those whose rectangles agree on the angle (data.angle_ambiguous).
    clear = on & ~np.stack([data.angle_ambiguous(v[1]) for v in views])
    for suffix, sel in (("", on), ("_unambiguous", clear)):
        pred = np.arctan2(s[sel], c[sel]) / 2
        tgt = np.arctan2(t[:, 2][sel], t[:, 1][sel]) / 2
        err = np.abs((pred - tgt + np.pi / 2) % np.pi - np.pi / 2)
        mean = np.angle(np.exp(2j * tgt).mean()) / 2
        err0 = np.abs((mean - tgt + np.pi / 2) % np.pi - np.pi / 2)
        stats |= {"corr_cos" + suffix: round(float(np.corrcoef(c[sel], t[:, 1][sel])[0, 1]), 3),
                  "corr_sin" + suffix: round(float(np.corrcoef(s[sel], t[:, 2][sel])[0, 1]), 3),
                  "angle_err_median_deg" + suffix: round(float(np.degrees(np.median(err))), 1),
                  "constant_err_median_deg" + suffix: round(float(np.degrees(np.median(err0))), 1),
                  "std_cos_pred" + suffix: round(float(c[sel].std()), 3)}
    return stats


def train(a):
    import torch

    import model
    import train as trainer

    torch.set_num_threads(1)
    torch.manual_seed(a.seed)
    tr, te = data.load_dir(a.train), data.load_dir(a.test)
    print(json.dumps({"train": len(tr), "test": len(te)}), flush=True)
    if a.aug == "none":
        aug = data.Augment.none()
    else:
        aug = data.Augment(rotate=a.aug != "norot", quarter_turns=a.aug == "quarter",
                           noise=0.002)
    net = model.TFGrasp(1, a.embed, shuffle=True)
    if a.init:
        net.load_state_dict(torch.load(a.init, map_location="cpu", weights_only=True))
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=0.01)
    rng = np.random.default_rng(a.seed)
    t0, acc, n = time.time(), 0.0, 0
    for step in range(1, a.steps + 1):
        for g in opt.param_groups:
            g["lr"] = a.lr * min(1.0, step / a.warmup)
        views = [data.view_rects(tr[i], aug, rng) for i in rng.integers(0, len(tr), a.batch)]
        x = torch.from_numpy(np.stack([v[0] for v in views])) * a.input_scale
        y = torch.from_numpy(np.stack([data.targets(v[1]) for v in views]))
        ambiguous = None
        if a.skip_ambiguous:
            ambiguous = torch.from_numpy(np.stack([data.angle_ambiguous(v[1]) for v in views]))
            ambiguous = ambiguous[:, None]
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=a.bf16):
            pred = net(x)
        loss = trainer.loss_fn([p.float() for p in pred], y, ambiguous=ambiguous)
        trainer.optimizer_step(net, opt, loss)
        acc, n = acc + loss.item(), n + 1
        if step % 25 == 0:
            print(json.dumps({"step": step, "loss": round(acc / n, 4),
                              "s_per_step": round((time.time() - t0) / n, 2)}), flush=True)
            t0, acc, n = time.time(), 0.0, 0
        if step % a.eval_every == 0:
            print(json.dumps({"step": step, "test": head_stats(net, te, a.input_scale),
                              "train": head_stats(net, tr[:32], a.input_scale)}), flush=True)
    if a.save:
        torch.save(net.state_dict(), a.save)  # trained on input x --input-scale, not folded


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make")
    m.add_argument("--out", type=pathlib.Path, required=True)
    m.add_argument("--scenes", type=int, default=256)
    m.add_argument("--seed", type=int, default=3_000_000)
    m.add_argument("--size", type=float, nargs=3, default=(0.03, 0.10, 0.05))
    m.add_argument("--centre", type=float, nargs=2, default=(0.35, 0.0),
                   help="table point under the camera (base frame, m; random scenes' objects "
                   "lie around it)")
    t = sub.add_parser("train")
    t.add_argument("--train", type=pathlib.Path, required=True)
    t.add_argument("--test", type=pathlib.Path, required=True)
    t.add_argument("--steps", type=int, default=600)
    t.add_argument("--eval-every", type=int, default=100)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--warmup", type=int, default=50)
    t.add_argument("--embed", type=int, default=24)
    t.add_argument("--batch", type=int, default=8)
    t.add_argument("--input-scale", type=float, default=10.0)
    t.add_argument("--aug", choices=("none", "norot", "quarter", "full"), default="none",
                   help="quarter: the full augmentation with rotations by multiples of 90 degrees")
    t.add_argument("--bf16", action="store_true")
    t.add_argument("--init", type=pathlib.Path, help="start from this run's --save")
    t.add_argument("--save", type=pathlib.Path, help="write the final state_dict here")
    t.add_argument("--skip-ambiguous", action="store_true",
                   help="no cos/sin loss where rectangles disagree on the angle (data.angle_ambiguous)")
    t.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    make(a) if a.cmd == "make" else train(a)


if __name__ == "__main__":
    main()
