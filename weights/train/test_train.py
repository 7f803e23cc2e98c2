"""Checks of the training pipeline that can each fail: targets, augmentation, scorer, locality.

    python -m pytest weights/train/test_train.py

* The target maps of the reference crop, decoded the way the Rust post-processing decodes
  network outputs, give a correct top-1 grasp (angle sign, closing-line convention, width
  scale and crop offset all agree with `tfgrasp-quantize eval`'s).
* Under every augmentation the quality target lies on the object (closer than the table
  plane fitted to the view), so input and targets are warped alike.
* `pyeval` (the Python scorer) agrees with `tfgrasp-quantize eval` on real checkpoints.
* Folding `--input-scale` into the patch embedding gives the same network.
* Locality: with the pixel-shuffle PatchExpand an output pixel depends mostly on the input
  around it; with the reference's plain-reshape PatchExpand (what the fixtures define) it
  depends on input about 150 pixels away, which is why networks of that layout learn an
  input-independent grasp (weights/train/README.md, "Why the network did not learn").
"""

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest
import torch

import data
import model
import pyeval

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHARED = pathlib.Path(os.environ.get("TFGRASP_SHARED", ROOT / ".." / "shared"))
CORNELL = SHARED / "data" / "cornell"
QUANTIZE = ROOT / "target" / "release" / "tfgrasp-quantize"


@pytest.fixture(scope="module")
def samples():
    return data.load_dir(CORNELL)


def test_targets_decode_to_correct_grasps(samples):
    ok = 0
    for s in samples:
        _, t = data.view(s, data.Augment.none(), None)
        _, rects = pyeval.eval_crop(s)
        ok += pyeval.correct(pyeval.top_grasp(t), rects)
    assert ok >= 0.95 * len(samples), f"{ok}/{len(samples)} target maps decode to a correct grasp"


def _residual(d):
    yy, xx = np.mgrid[: d.shape[0], : d.shape[1]]
    a = np.stack([yy.ravel(), xx.ravel(), np.ones(d.size)], 1)
    coef = np.linalg.lstsq(a, d.ravel(), rcond=None)[0]
    return d - (a @ coef).reshape(d.shape)


def test_augmented_targets_lie_on_objects(samples):
    rng = np.random.default_rng(1)
    aug = data.Augment()
    closer = 0
    n = 0
    for s in samples[::4]:
        for _ in range(3):
            x, t = data.view(s, aug, rng)
            q = t[0] > 0.5
            if q.sum() < 20:
                continue
            r = _residual(x[0].astype(np.float64))
            n += 1
            closer += r[q].mean() < r[~q].mean() - 0.005
    assert n >= 40 and closer >= 0.9 * n, f"{closer}/{n} views have the grasp region on the object"


@pytest.mark.skipif(not QUANTIZE.exists(), reason="needs target/release/tfgrasp-quantize")
@pytest.mark.parametrize("folder", ["trained_c24_d_cornell01", "trained_c48_d_cornell01"])
def test_pyeval_matches_rust_scorer(samples, folder):
    ck = SHARED / "reference" / folder / "weights.pt"
    torch.set_num_threads(1)
    correct, images, _ = pyeval.accuracy(model.load(str(ck)), samples)
    rep = json.loads(subprocess.run(
        [str(QUANTIZE), "eval", str(ck), "--dataset", f"cornell:{CORNELL}", "--json"],
        check=True, capture_output=True, text=True).stdout)
    assert images == rep["images"]
    assert abs(correct - rep["correct"]) <= 1, (correct, rep["correct"])


def _influence(shuffle: bool, pixel):
    torch.manual_seed(0)
    net = model.TFGrasp(1, 24, shuffle=shuffle).eval()
    x = (torch.randn(1, 1, 224, 224) * 0.1).requires_grad_()
    net(x)[0][0, 0, pixel[0], pixel[1]].backward()
    g = x.grad[0, 0].abs().numpy()
    yy, xx = np.mgrid[:224, :224]
    near = g[(abs(yy - pixel[0]) <= 16) & (abs(xx - pixel[1]) <= 16)].sum() / g.sum()
    return np.unravel_index(g.argmax(), g.shape), near


@pytest.mark.parametrize("pixel", [(100, 200), (30, 30), (112, 60)])
def test_pixel_shuffle_output_is_local(pixel):
    peak, near = _influence(True, pixel)
    assert abs(peak[0] - pixel[0]) <= 8 and abs(peak[1] - pixel[1]) <= 8, peak
    assert near > 0.25, near


def test_reference_reshape_output_is_not_local():
    # Pixel (r, c) of the reference's output is painted by 56x56 token
    # (r // 4, 14 * (r % 4) + c // 16): for (100, 200) that is token (25, 12), input pixels
    # around (100, 50).
    peak, near = _influence(False, (100, 200))
    assert abs(peak[1] - 50) <= 8, peak
    assert near < 0.05, near


def test_shuffle_state_dict_marks_layout_and_round_trips():
    net = model.TFGrasp(1, 24, shuffle=True)
    sd = net.state_dict()
    assert model.config_of(sd) == (1, 24)
    assert model.is_shuffle(sd)
    assert not model.is_shuffle(model.TFGrasp(1, 24).state_dict())
    again = model.TFGrasp(1, 24, shuffle=model.is_shuffle(sd))
    again.load_state_dict(sd, strict=True)


def test_folded_input_scale_is_the_same_function():
    torch.manual_seed(0)
    net = model.TFGrasp(1, 24).eval()
    x = torch.randn(1, 1, 224, 224) * 0.05
    folded = model.TFGrasp(1, 24).eval()
    folded.load_state_dict(model.fold_input_scale(net.state_dict(), 10.0))
    with torch.no_grad():
        for a, b in zip(net(10 * x), folded(x)):
            assert torch.allclose(a, b, atol=1e-4), (a - b).abs().max()
