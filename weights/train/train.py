"""Train TF-Grasp on Cornell-format data (Cornell images plus simulated scenes).

    python weights/train/train.py --out runs/c24-mix-f0 --embed 24 --fold 0 \
        --sim-scenes 2000 --sim-fraction 0.5 --steps 6000

Resumable: `OUT/last.pt` holds model, optimiser, step and every RNG state, written every
`--ckpt-every` steps and at the end; running the same command again continues from it
(the command's arguments are stored and must match). `OUT/model.pt` is the latest
state_dict alone (what `tfgrasp-quantize convert` takes), and
`OUT/model_stepN.pt` the one each held-out evaluation scored. `OUT/log.jsonl` gets one line
per `--log-every` steps (loss, lr, seconds per step) and one per evaluation (held-out
Cornell top-1, scored by `tfgrasp-quantize eval` itself on the f32 checkpoint).

Data: `--cornell DIR` (the 80 shared images). `--fold K` holds out fold K of an
image-wise 5-fold split (a fixed shuffle of the sorted ids, see `folds`); `--fold -1`
trains on every image. Simulated scenes come from `tfgrasp sim --export-dataset` with
seeds from `--sim-seed` (>= 1,000,000: lower seeds are evaluation scenes), cached in
`--sim-cache`. Recipe: AdamW, linear warm-up then cosine decay, gradient-norm clip 1,
squared error per map weighted by 1 + 10 x quality target (the authors' recipe).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import random
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import data  # noqa: E402
import model  # noqa: E402
import pyeval  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]
SHARED = pathlib.Path(os.environ.get("TFGRASP_SHARED", REPO.parent / "shared"))
MIN_TRAIN_SEED = 1_000_000
FOLDS = 5


def folds(ids: list[str], k: int) -> list[str]:
    """Held-out ids of fold k: a fixed (seed 0) shuffle of the sorted ids, every 5th."""
    order = sorted(ids)
    random.Random(0).shuffle(order)
    return sorted(order[k::FOLDS])


def tool(name: str) -> pathlib.Path:
    """A release binary of the workspace (built on demand)."""
    path = REPO / "target" / "release" / name
    if not path.exists():
        subprocess.run(["cargo", "build", "--release", "--bin", name], cwd=REPO, check=True)
    return path


def sim_dataset(cache: pathlib.Path, seed: int, scenes: int) -> pathlib.Path:
    """The exported scenes of seeds seed..seed+scenes-1, exported once into `cache`."""
    if seed < MIN_TRAIN_SEED:
        raise SystemExit(f"--sim-seed {seed}: seeds below {MIN_TRAIN_SEED} are evaluation scenes")
    out = cache / f"sim_{seed}_{scenes}"
    if not (out / "DONE").exists():
        out.mkdir(parents=True, exist_ok=True)
        cmd = [str(tool("tfgrasp")), "sim", "--export-dataset", str(out), "--seed", str(seed),
               "--scenes", str(scenes)]
        subprocess.run(cmd, check=True)
        (out / "DONE").write_text(" ".join(cmd) + "\n")
    return out


def evaluate(state_dict: dict, ids: list[str], cornell: pathlib.Path) -> dict:
    """Top-1 of `tfgrasp-quantize eval` (f32, rasterised IoU) on the given Cornell ids."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for sid in ids:
            for f in cornell.glob(f"**/{sid}*"):
                os.symlink(f.resolve(), tmp / f.name)
        ckpt = tmp / "ckpt.pt"
        torch.save(state_dict, ckpt)
        res = subprocess.run(
            [str(tool("tfgrasp-quantize")), "eval", str(ckpt), "--dataset", f"cornell:{tmp}",
             "--json", "--jobs", "1"],
            check=True, capture_output=True, text=True,
        )
    rep = json.loads(res.stdout)
    return {"images": rep["images"], "correct": rep["correct"], "accuracy": rep["accuracy"]}


def lr_at(step: int, args) -> float:
    if step < args.warmup:
        return args.lr * (step + 1) / args.warmup
    t = (step - args.warmup) / max(1, args.steps - args.warmup)
    return args.lr * (args.min_lr_ratio + (1 - args.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


def loss_fn(pred, tgt, angle_weight: float = 1.0, ambiguous=None):
    """Squared error per map weighted by 1 + 10 x quality; cos and sin x `angle_weight`.

    `ambiguous` (B, 1, H, W) bool (`data.angle_ambiguous`): pixels where cos and sin are
    not scored at all."""
    w = 1 + 10 * tgt[:, 0:1]
    w_angle = angle_weight * (w if ambiguous is None else w * ~ambiguous)
    weights = (w, w_angle, w_angle, w)
    return sum(((p - tgt[:, i : i + 1]) ** 2 * weights[i]).mean() for i, p in enumerate(pred))


def best_label_loss(pred, quality, masks, values, angle_weight: float = 1.0):
    """Like `loss_fn`, but where rectangles overlap a pixel's cos, sin and width are scored
    against the one rectangle covering it that they match best.

    `quality` (B, 1, H, W) is the quality target; `masks` (B, K, H, W) bool and `values`
    (B, K, 3) the rectangles' own labels (`data.label_layers`, padded with empty masks).
    Overlapping rectangles of different angles (a round object grasped along any
    diameter, a box across either side) then no longer pull the angle towards their mean,
    which is no grasp at all; with one rectangle per pixel this is `loss_fn`.
    """
    w_on = 11.0  # 1 + 10 x quality target on grasp pixels, as in loss_fn
    k = torch.tensor((angle_weight, angle_weight, 1.0))
    heads = torch.cat(pred[1:4], 1)  # (B, 3, H, W)
    err = ((heads[:, None] - values[..., None, None]) ** 2 * k[:, None, None]).sum(2)
    best = err.masked_fill(~masks, float("inf")).amin(1)  # (B, H, W)
    on = masks.any(1)
    off = ((heads**2) * k[:, None, None]).sum(1)
    ang = torch.where(on, w_on * best.masked_fill(~on, 0.0), off).mean()
    q = ((pred[0] - quality) ** 2 * (1 + 10 * quality)).mean()
    return q + ang


def optimizer_step(net: torch.nn.Module, opt: torch.optim.Optimizer, loss: torch.Tensor):
    """One update: gradients of `loss`, clipped to norm 1, applied by `opt`."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()


def label_batch(rects: list[np.ndarray]):
    """(quality (B, 1, H, W), masks (B, K, H, W), values (B, K, 3)) of views' rectangles,
    padded to the most rectangles K of any view with empty masks."""
    layers = [data.label_layers(r) for r in rects]
    k = max(1, max(len(m) for m, _ in layers))
    masks = np.zeros((len(rects), k, data.OUT, data.OUT), bool)
    values = np.zeros((len(rects), k, 3), np.float32)
    for i, (m, v) in enumerate(layers):
        masks[i, : len(m)], values[i, : len(v)] = m, v
    quality = masks.any(1, keepdims=True).astype(np.float32)
    return torch.from_numpy(quality), torch.from_numpy(masks), torch.from_numpy(values)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=pathlib.Path)
    p.add_argument("--embed", type=int, default=24)
    p.add_argument("--cornell", type=pathlib.Path, default=SHARED / "data" / "cornell")
    p.add_argument("--fold", type=int, default=-1, help="held-out fold 0-4, -1 for none")
    p.add_argument("--sim-scenes", type=int, default=0)
    p.add_argument("--sim-seed", type=int, default=MIN_TRAIN_SEED)
    p.add_argument("--sim-fraction", type=float, default=0.5,
                   help="share of each batch drawn from the simulated scenes")
    p.add_argument("--sim-cache", type=pathlib.Path, default=REPO / "weights" / "train" / "cache")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--min-lr-ratio", type=float, default=0.02)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--weight-decay", type=float, default=0.01)
    p.add_argument("--zoom", type=float, nargs=2, default=(0.8, 1.25))
    p.add_argument("--shift", type=float, default=40.0)
    p.add_argument("--noise", type=float, default=0.002)
    p.add_argument("--no-rotate", action="store_true", help="no rotation augmentation")
    p.add_argument("--init", help="start from this state_dict (trained on the same input "
                   "scale, e.g. `angle_learn.py --save`) instead of random weights")
    p.add_argument("--quarter-turns", action="store_true",
                   help="rotations by multiples of 90 degrees only (the authors' loader)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--input-scale", type=float, default=1.0,
                   help="train on input x this; folded into the patch embedding on export")
    p.add_argument("--shuffle", action="store_true",
                   help="pixel-shuffle PatchExpand (not the reference layout; scored by pyeval)")
    p.add_argument("--angle-weight", type=float, default=1.0,
                   help="loss weight of the cos and sin maps")
    p.add_argument("--grasp-loss", choices=("map", "best"), default="map",
                   help="map: squared error against the rasterised target maps (the last "
                   "rectangle wins where they overlap); best: against the best-matching "
                   "overlapping rectangle (best_label_loss)")
    p.add_argument("--fit-images", type=int, default=16,
                   help="training images scored at each evaluation (training-set fit)")
    p.add_argument("--bf16", action="store_true",
                   help="bfloat16 autocast for the forward pass (weights and optimiser stay f32)")
    p.add_argument("--input", choices=("mean", "table"), default="mean",
                   help="network input: mean, clip(d - mean, -1, 1) (the reference); table, "
                   "clip(d - table surface, -1, 1) (data.table_surface)")
    p.add_argument("--log-every", type=int, default=25)
    p.add_argument("--ckpt-every", type=int, default=200)
    p.add_argument("--eval-every", type=int, default=500)
    return p


RESUME_KEYS = ("embed", "fold", "sim_scenes", "sim_seed", "sim_fraction", "steps", "batch",
               "lr", "min_lr_ratio", "warmup", "weight_decay", "zoom", "shift", "noise", "seed",
               "bf16", "input_scale", "shuffle", "angle_weight", "no_rotate", "grasp_loss",
               "quarter_turns", "init", "input")


def run(args) -> dict:
    """Trains to `args.steps` (resuming), returns the final held-out evaluation (or {})."""
    torch.set_num_threads(args.threads)
    data.INPUT = args.input
    args.out.mkdir(parents=True, exist_ok=True)
    all_ids = sorted(s.id for s in data.load_dir(args.cornell))
    held = folds(all_ids, args.fold) if args.fold >= 0 else []
    train_ids = set(all_ids) - set(held)
    cornell = data.load_dir(args.cornell, train_ids)
    sim = []
    if args.sim_scenes:
        sim = data.load_dir(sim_dataset(args.sim_cache, args.sim_seed, args.sim_scenes))
    aug = data.Augment(rotate=not args.no_rotate, quarter_turns=args.quarter_turns,
                       zoom=tuple(args.zoom), shift=args.shift, noise=args.noise)

    net = model.TFGrasp(in_chans=1, embed_dim=args.embed, shuffle=args.shuffle)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    step = 0
    last = args.out / "last.pt"
    config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()
              if k in RESUME_KEYS}
    if last.exists():
        ck = torch.load(last, map_location="cpu", weights_only=False)
        for k, default in (("input_scale", 1.0), ("shuffle", False), ("angle_weight", 1.0),
                           ("no_rotate", False), ("grasp_loss", "map"),
                           ("quarter_turns", False), ("init", None), ("input", "mean")):
            ck["config"].setdefault(k, default)  # written before these options existed
        if ck["config"] != config:
            diff = {k: (ck["config"].get(k), v) for k, v in config.items() if ck["config"].get(k) != v}
            raise SystemExit(f"{last} was written with other arguments: {diff}")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
    elif args.init:
        init = torch.load(args.init, map_location="cpu", weights_only=True)
        net.load_state_dict(model.network_state(init))
    def emit(rec):
        # Opened per line, so a checkout that replaces the file (the logs are committed)
        # never leaves the run writing into an unlinked one.
        with open(args.out / "log.jsonl", "a") as log:
            log.write(json.dumps(rec) + "\n")

    def exported():
        return model.mark_input(model.fold_input_scale(net.state_dict(), args.input_scale),
                                args.input)

    def score(ids):
        if args.shuffle:  # scored in Python, as every run of this layout so far
            ev = model.TFGrasp(1, args.embed, shuffle=True)
            ev.load_state_dict(model.network_state(exported()))
            c, n, _ = pyeval.accuracy(ev, data.load_dir(args.cornell, set(ids)))
            return {"images": n, "correct": c, "accuracy": c / n, "scorer": "pyeval"}
        return evaluate(exported(), ids, args.cornell)

    fit_ids = sorted(train_ids)[: args.fit_images]

    def save():
        tmp = last.with_suffix(".tmp")
        torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "step": step,
                    "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                    "config": config}, tmp)
        os.replace(tmp, last)
        tmp = args.out / "model.tmp"
        torch.save(exported(), tmp)
        os.replace(tmp, args.out / "model.pt")

    if step == 0:
        emit({"event": "start", "config": config, "train_cornell": len(cornell),
              "sim": len(sim), "held_out": held})
    net.train()
    acc_loss, acc_n, t0 = 0.0, 0, time.time()
    result = {}
    while step < args.steps:
        n_sim = int(rng.binomial(args.batch, args.sim_fraction)) if sim else 0
        picks = [sim[i] for i in rng.integers(0, len(sim), n_sim)] if n_sim else []
        picks += [cornell[i] for i in rng.integers(0, len(cornell), args.batch - n_sim)]
        views = [data.view_rects(s, aug, rng) for s in picks]
        x = torch.from_numpy(np.stack([v[0] for v in views])) * args.input_scale
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
            pred = net(x)
        pred = [p.float() for p in pred]
        if args.grasp_loss == "best":
            quality, masks, values = label_batch([v[1] for v in views])
            loss = best_label_loss(pred, quality, masks, values, args.angle_weight)
        else:
            y = torch.from_numpy(np.stack([data.targets(v[1]) for v in views]))
            loss = loss_fn(pred, y, args.angle_weight)
        optimizer_step(net, opt, loss)
        step += 1
        acc_loss += loss.item()
        acc_n += 1
        if step % args.log_every == 0:
            emit({"step": step, "loss": acc_loss / acc_n, "lr": lr_at(step - 1, args),
                  "s_per_step": (time.time() - t0) / acc_n})
            acc_loss, acc_n, t0 = 0.0, 0, time.time()
        if step % args.ckpt_every == 0 or step == args.steps:
            save()
        if step % args.eval_every == 0 or step == args.steps:
            net.eval()
            torch.save(exported(), args.out / f"model_step{step}.pt")
            rec = {"step": step, "epoch": step * args.batch * (1 - args.sim_fraction * bool(sim))
                   / len(cornell), "train_fit": score(fit_ids)}
            if held:
                result = score(held)
                rec["held_out"] = result
            net.train()
            emit(rec)
            t0 = time.time()
    if held and not result:
        result = score(held)
    return result


if __name__ == "__main__":
    run(parser().parse_args())
