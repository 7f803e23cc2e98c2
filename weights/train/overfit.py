"""Sanity check: can a recipe fit a handful of training images?

    python weights/train/overfit.py --images 8 --steps 200 [--shuffle] [--input-scale 10] [--aug]

Trains a fresh network on the first `--images` training images of fold 0 (sorted ids, never
the held-out ones) and prints the loss every 25 steps and, every `--eval-every` steps, the
top-1 on those same images (`pyeval`, which agrees with `tfgrasp-quantize eval`) with the
top-1 pixel of each image: a network that ignores its input puts it at the same pixel in
every image. Without `--aug` the views are the evaluation crops themselves.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import data  # noqa: E402
import model  # noqa: E402
import pyeval  # noqa: E402
import train  # noqa: E402


@torch.no_grad()
def head_fit(net, samples) -> dict:
    """Per head on the evaluation crops: correlation of prediction and target on grasp pixels.

    A head stuck at an input-independent output has correlation near 0 (cos/sin: near 0
    also means the angle is not learned).
    """
    views = [data.view(s, data.Augment.none(), None) for s in samples]
    out = net.eval()(torch.from_numpy(np.stack([v[0] for v in views])))
    t = np.stack([v[1] for v in views])
    on = t[:, 0] > 0.5
    res = {}
    for i, name in enumerate(("quality", "cos", "sin", "width")):
        p = out[i][:, 0].numpy()
        sel = np.ones_like(on) if name == "quality" else on
        res[f"corr_{name}"] = round(float(np.corrcoef(p[sel], t[:, i][sel])[0, 1]), 3)
    return res


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cornell", type=pathlib.Path, default=train.SHARED / "data" / "cornell")
    p.add_argument("--images", type=int, default=8)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--embed", type=int, default=24)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--input-scale", type=float, default=1.0)
    p.add_argument("--shuffle", action="store_true")
    p.add_argument("--aug", action="store_true")
    p.add_argument("--no-rotate", action="store_true", help="with --aug: no rotation")
    p.add_argument("--angle-weight", type=float, default=1.0,
                   help="loss weight of the cos and sin maps")
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--eval-every", type=int, default=100)
    a = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    ids = sorted(s.id for s in data.load_dir(a.cornell))
    held = set(train.folds(ids, 0))
    chosen = [i for i in ids if i not in held][: a.images]
    samples = data.load_dir(a.cornell, set(chosen))
    aug = data.Augment(rotate=not a.no_rotate) if a.aug else data.Augment.none()
    net = model.TFGrasp(1, a.embed, shuffle=a.shuffle)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=0.01)
    rng = np.random.default_rng(0)
    t0, acc, n = time.time(), 0.0, 0
    for step in range(1, a.steps + 1):
        for g in opt.param_groups:
            g["lr"] = a.lr * min(1.0, step / a.warmup)
        views = [data.view(samples[i], aug, rng) for i in rng.integers(0, len(samples), a.batch)]
        x = torch.from_numpy(np.stack([v[0] for v in views])) * a.input_scale
        y = torch.from_numpy(np.stack([v[1] for v in views]))
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=a.bf16):
            pred = net(x)
        loss = train.loss_fn([q.float() for q in pred], y, a.angle_weight)
        train.optimizer_step(net, opt, loss)
        acc, n = acc + loss.item(), n + 1
        if step % 25 == 0:
            print(json.dumps({"step": step, "loss": round(acc / n, 4),
                              "s_per_step": round((time.time() - t0) / n, 2)}), flush=True)
            t0, acc, n = time.time(), 0.0, 0
        if step % a.eval_every == 0:
            ev = model.TFGrasp(1, a.embed, shuffle=a.shuffle)
            ev.load_state_dict(model.fold_input_scale(net.state_dict(), a.input_scale))
            c, k, _ = pyeval.accuracy(ev, samples)
            with torch.no_grad():
                q = ev.eval()(torch.from_numpy(np.stack([pyeval.eval_crop(s)[0] for s in samples])))[0]
            peaks = [list(map(int, np.unravel_index(int(m.argmax()), m.shape))) for m in q[:, 0]]
            print(json.dumps({"step": step, "train_top1": f"{c}/{k}", "peaks": peaks,
                              **head_fit(ev, samples)}), flush=True)


if __name__ == "__main__":
    main()
