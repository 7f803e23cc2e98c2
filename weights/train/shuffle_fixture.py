"""Writes the pixel-shuffle parity fixture: `TFGrasp(shuffle=True)` on seeded random weights.

    PY=weights/train/.venv/bin/python
    cargo build --release -p tfgrasp-quantize
    $PY weights/train/shuffle_fixture.py          # writes tests/fixtures/shuffle_c24_seed14.safetensors

The weights are `tfgrasp-quantize random-checkpoint --shuffle --seed 14 --embed 24` (depth
input), which the Rust test regenerates from the seed with
`tfgrasp_quantize::checkpoint::random::random_checkpoint`, so the checkpoint itself is not
kept. The input is the reference's prepared depth crop of Cornell pcd0100 (`input` of
`$TFGRASP_SHARED/reference/trained_c24_d_cornell01/pcd0100_activations.safetensors`).

The fixture (safetensors, little-endian f32) holds the four heads of this module's network
at every 3rd row and column (75 x 75 each; 3 is coprime to the x4 expand, so every one of
a token's 16 sub-pixels is sampled), `argmax` (row, col of the raw quality maximum) and
`grasps` (up to 5 rows of row, col, angle, length, quality): the engine's post-processing
(`core/src/postprocess.rs`: Gaussian blur sigma 2 / 2 / 1, edge-replicated, truncate 4;
peaks above 0.2 that are the maximum of their 41 x 41 window, outside a 20-pixel border,
strongest first, at least 20 pixels apart in Chebyshev distance) ported to numpy.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import tempfile

import numpy as np
import torch
from safetensors.numpy import save_file
from safetensors.torch import load_file

import model

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHARED = pathlib.Path(os.environ.get("TFGRASP_SHARED", ROOT / ".." / "shared"))
INPUT = "reference/trained_c24_d_cornell01/pcd0100_activations.safetensors"
STRIDE = 3
SIDE = 224
MIN_DISTANCE = 20
THRESHOLD = 0.2
TOP = 5


def kernel(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """scipy.ndimage's Gaussian kernel: radius int(truncate * sigma + 0.5), normalised."""
    r = int(truncate * sigma + 0.5)
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def blur(a: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur, mode 'nearest' (edge-replicated), rows then columns."""
    k = kernel(sigma)
    r = len(k) // 2
    out = a.astype(np.float64)
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        p = np.pad(out, pad, mode="edge")
        n = out.shape[axis]
        out = sum(
            k[i] * (p[i : i + n] if axis == 0 else p[:, i : i + n]) for i in range(len(k))
        )
    return out


def grasps(pos, cos, sin, width) -> np.ndarray:
    """Up to TOP grasps (row, col, angle, length, quality), the engine's rule."""
    q = blur(pos, 2.0)
    ang = blur(np.arctan2(sin, cos) / 2, 2.0)
    wid = 150.0 * blur(width, 1.0)
    if (q == q[0, 0]).all():
        return np.zeros((0, 5), np.float32)
    md = MIN_DISTANCE
    cand = []
    for r in range(md, SIDE - md):
        for c in range(md, SIDE - md):
            v = q[r, c]
            if not v > THRESHOLD:
                continue
            win = q[max(r - md, 0) : r + md + 1, max(c - md, 0) : c + md + 1]
            if v >= win.max():
                cand.append((-v, r * SIDE + c, r, c))
    cand.sort()
    out = []
    for negv, _, r, c in cand:
        if all(max(abs(r - ar), abs(c - ac)) >= md for ar, ac, *_ in out):
            out.append((r, c, ang[r, c], wid[r, c], -negv))
        if len(out) == TOP:
            break
    return np.array(out, np.float32).reshape(-1, 5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--embed", type=int, default=24)
    ap.add_argument("--quantize", default=str(ROOT / "target/release/tfgrasp-quantize"))
    ap.add_argument("--out", default=str(ROOT / "tests/fixtures/shuffle_c24_seed14.safetensors"))
    args = ap.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        ck = pathlib.Path(tmp) / "random.safetensors"
        subprocess.run(
            [args.quantize, "random-checkpoint", "--shuffle", "--seed", str(args.seed),
             "--embed", str(args.embed), "--in-chans", "1", "-o", str(ck)],
            check=True,
        )
        sd = load_file(str(ck))
    assert model.is_shuffle(sd), "random-checkpoint --shuffle wrote no shuffle marker"
    in_chans, embed = model.config_of(sd)
    net = model.TFGrasp(in_chans, embed, shuffle=True).eval()
    # The random checkpoint has no derived buffers (relative position index, shift
    # masks): the module's own stand in for them; every learned tensor must load.
    missing, unexpected = net.load_state_dict(sd, strict=False)
    assert not unexpected, unexpected
    assert all(k.endswith(("relative_position_index", "attn_mask")) for k in missing), missing
    x = load_file(str(SHARED / INPUT))["input"]
    assert tuple(x.shape) == (1, 1, SIDE, SIDE), x.shape
    with torch.no_grad():
        heads = [h[0, 0].double().numpy() for h in net(x)]
    pos = heads[0]
    top = grasps(*heads)
    r, c = np.unravel_index(int(np.argmax(pos)), pos.shape)
    tensors = {
        name: np.ascontiguousarray(h[::STRIDE, ::STRIDE].astype("<f4"))
        for name, h in zip(("pos", "cos", "sin", "width"), heads)
    }
    tensors["argmax"] = np.array([r, c], "<f4")
    tensors["grasps"] = top.astype("<f4")
    meta = {
        "script": "weights/train/shuffle_fixture.py",
        "weights": f"tfgrasp-quantize random-checkpoint --shuffle --seed {args.seed} "
                   f"--embed {args.embed} --in-chans 1",
        "input": INPUT,
        "stride": str(STRIDE),
        "torch": torch.__version__,
    }
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(out), metadata=meta)
    print(f"wrote {out} ({out.stat().st_size} bytes): argmax ({r}, {c}), "
          f"{len(top)} grasps, top-1 {json.dumps(top[:1].tolist())}")
    for name, h in zip(("pos", "cos", "sin", "width"), heads):
        print(f"  {name}: mean {h.mean():+.4f} std {h.std():.4f} range [{h.min():.3f}, {h.max():.3f}]")


if __name__ == "__main__":
    main()
