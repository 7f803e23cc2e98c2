"""Checks of the training pipeline that can each fail: targets, augmentation, scorer, locality.

    python -m pytest weights/train/test_train.py

* The target maps of the reference crop, decoded the way the Rust post-processing decodes
  network outputs, give a correct top-1 grasp (angle sign, closing-line convention, width
  scale and crop offset all agree with `tfgrasp-quantize eval`'s).
* Under every augmentation the quality target lies on the object (closer than the table
  plane fitted to the view), so input and targets are warped alike.
* `pyeval` (the Python scorer) agrees with `tfgrasp-quantize eval` on real checkpoints.
* Folding `--input-scale` into the patch embedding gives the same network.
* `optimizer_step` clips the gradient to norm 1 and leaves smaller gradients alone.
* The best-matching-rectangle loss is the map loss where rectangles do not overlap, and
  where they do it accepts either rectangle's angle but not their mean.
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
import train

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
@pytest.mark.parametrize("angle_average", ["axial", "linear"])
def test_pyeval_matches_rust_scorer(samples, folder, angle_average):
    ck = SHARED / "reference" / folder / "weights.pt"
    torch.set_num_threads(1)
    correct, images, _ = pyeval.accuracy(model.load(str(ck)), samples,
                                         axial=angle_average == "axial")
    rep = json.loads(subprocess.run(
        [str(QUANTIZE), "eval", str(ck), "--dataset", f"cornell:{CORNELL}", "--json",
         "--angle-average", angle_average],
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


def _rect(centre, angle, length=60.0, jaw=30.0):
    """Cornell corners (row, col) of a rectangle, first edge along the closing line."""
    d = np.array([-np.sin(angle), np.cos(angle)]) * length / 2  # (row, col) along the line
    n = np.array([np.cos(angle), np.sin(angle)]) * jaw / 2
    c = np.array(centre, float)
    return np.array([c - d - n, c + d - n, c + d + n, c - d + n], np.float32)


def _heads(cos, sin, width, where=None):
    """Network outputs: a random quality map, constant cos/sin/width (only on `where`)."""
    torch.manual_seed(0)
    q = torch.rand(1, 1, data.OUT, data.OUT)
    on = torch.ones(1, 1, data.OUT, data.OUT) if where is None else where.float()[:, None]
    return [q] + [v * on for v in (cos, sin, width)]


def test_optimizer_step_clips_the_update_to_unit_gradient_norm():
    net = torch.nn.Linear(4, 1, bias=False)
    torch.nn.init.zeros_(net.weight)
    opt = torch.optim.SGD(net.parameters(), lr=1.0)
    big = 1000.0 * net(torch.ones(1, 4)).sub(1.0).pow(2).sum()  # gradient norm 4000
    train.optimizer_step(net, opt, big)
    assert torch.allclose(net.weight.norm(), torch.tensor(1.0), rtol=1e-5)
    small = 1e-3 * net(torch.ones(1, 4)).sum()  # gradient norm 2e-3: not clipped
    before = net.weight.detach().clone()
    train.optimizer_step(net, opt, small)
    assert torch.allclose((before - net.weight).norm(), torch.tensor(2e-3), rtol=1e-4)


def test_best_label_loss_is_map_loss_without_overlap():
    rects = np.stack([_rect((60, 60), 0.3), _rect((160, 160), -1.0)])
    pred = [p + 0.1 * torch.randn_like(p) for p in _heads(0.2, -0.4, 0.3)]
    quality, masks, values = train.label_batch([rects])
    assert masks.sum(1).max() == 1
    tgt = torch.from_numpy(data.targets(rects))[None]
    a = train.loss_fn(pred, tgt, 2.0)
    b = train.best_label_loss(pred, quality, masks, values, 2.0)
    assert torch.allclose(a, b, rtol=1e-5), (a, b)


def test_best_label_loss_accepts_either_overlapping_angle_not_their_mean():
    # A square grasped across either side: two rectangles on one centre, 90 degrees apart
    # (cos 2a = +1 and -1), as the simulated boxes and Cornell's round objects have.
    rects = np.stack([_rect((112, 112), 0.0), _rect((112, 112), np.pi / 2)])
    quality, masks, values = train.label_batch([rects])
    both = masks.all(1)
    assert both.sum() > 100
    width = float(values[0, 0, 2])

    def angle_error(cos):
        pred = _heads(cos, 0.0, width, both)
        q = ((pred[0] - quality) ** 2 * (1 + 10 * quality)).mean()
        return float(train.best_label_loss(pred, quality, masks, values) - q)

    # On the overlap, cos 2a = +1 and cos 2a = -1 are each a perfect grasp ...
    first, second, mean = angle_error(1.0), angle_error(-1.0), angle_error(0.0)
    # ... and the mean of the two (cos 2a = 0: a diagonal grasp) is penalised more than
    # either, although the last-rectangle-wins target would favour it over the first.
    assert mean > first and mean > second, (first, second, mean)
    tgt = torch.from_numpy(data.targets(rects))[None]
    map_first = train.loss_fn(_heads(1.0, 0.0, width, both), tgt)
    map_mean = train.loss_fn(_heads(0.0, 0.0, width, both), tgt)
    assert map_mean < map_first


def _box_sample(axis_deg: float, grasp_offset_deg: float = 90.0) -> data.Sample:
    """A 480 x 640 frame: a tilted table and a 14 x 100 px box 3 cm tall whose long axis
    is at `axis_deg` (y up), with three rectangles across it (`grasp_offset_deg` from the
    axis, Cornell corner order) along its middle."""
    yy, xx = np.mgrid[:480, :640].astype(np.float32)
    depth = 0.7 + 0.0002 * yy + 0.0001 * xx
    a = np.radians(axis_deg)
    u = np.array([-np.sin(a), np.cos(a)])  # (row, col) along the axis
    n = np.array([np.cos(a), np.sin(a)])   # (row, col) across it
    c = np.array([240.0, 330.0])
    rel = np.stack([yy - c[0], xx - c[1]], -1)
    on = (np.abs(rel @ u) < 50) & (np.abs(rel @ n) < 7)
    depth[on] -= 0.03
    g = np.radians(axis_deg + grasp_offset_deg)
    rects = np.stack([_rect(c + f * u, g, length=40.0, jaw=20.0) for f in (-25, 0, 25)])
    return data.Sample("box", depth.astype(np.float32), rects)


def _fixed_rng(theta=0.0, mirror=False, zoom=1.0, shift=(0.0, 0.0)):
    import angle_check
    return angle_check.FixedRng(shift=shift, theta=theta, zoom=zoom, mirror=mirror)


@pytest.mark.parametrize("axis_deg", [20.0, -55.0])
def test_augmented_angle_targets_turn_with_the_image(axis_deg):
    # The object's principal axis is measured from the augmented depth view itself; the
    # closing-line angle the target maps encode (atan2(sin, cos) / 2, the engine's rule)
    # must keep its angle to that axis under every rotation, and have it negated by a
    # mirror. Rotating the rectangles the other way than the image, or a mirror that does
    # not negate the angle, moves this difference by twice the rotation angle (or twice
    # the angle itself); at a box's axis of 20 or -55 degrees a sign error of sin 2a is
    # no longer hidden by grasps near 0 or 90 degrees.
    import angle_check

    s = _box_sample(axis_deg, 90.0 - 20.0)  # grasps 70 degrees from the axis
    aug = data.Augment(rotate=True, zoom=(0.8, 1.25), shift=40.0, mirror=True, noise=0.0)
    cases = [(0.0, False, 1.0), (30.0, False, 1.0), (100.0, False, 1.0), (245.0, False, 0.8),
             (0.0, True, 1.0), (60.0, True, 1.25)]
    for deg, mirror, zoom in cases:
        x, rects = data.view_rects(s, aug, _fixed_rng(np.radians(deg), mirror, zoom))
        axis, elong, obj = angle_check.object_axis(x[0], rects.mean(1), 0.01)
        assert elong > 3, (deg, mirror, elong)
        t = data.targets(rects)
        sel = (t[0] > 0.5) & obj
        assert sel.sum() > 50
        label, spread = angle_check.line_mean(np.degrees(np.arctan2(t[2][sel], t[1][sel]) / 2))
        assert spread > 0.99
        expect = -70.0 if mirror else 70.0
        dev = float(angle_check.wrap180(label - axis - expect))
        assert abs(dev) < 3.0, (deg, mirror, zoom, label, axis, dev)


def test_quarter_turns_rotate_by_multiples_of_90_degrees(samples):
    def angle(rects):  # circular mean of the closing lines' directions, degrees
        d = rects[:, 1] - rects[:, 0]  # (row, col) of corner 0 to 1
        return np.degrees(np.angle(np.exp(1j * np.arctan2(-d[:, 0], d[:, 1])).mean()))

    s = samples[0]
    base = angle(data.view_rects(s, data.Augment.none(), None)[1])
    aug = data.Augment(rotate=True, quarter_turns=True, zoom=(1.0, 1.0), shift=0.0,
                       mirror=False, noise=0.0)
    rng = np.random.default_rng(0)
    turns = set()
    for _ in range(24):
        rects = data.view_rects(s, aug, rng)[1]
        turn = (base - angle(rects)) % 360
        assert min(turn % 90, 90 - turn % 90) < 0.5, f"turned by {turn:.1f} degrees"
        turns.add(int(round(turn / 90)) % 4)
    assert turns == {0, 1, 2, 3}


def test_angle_ambiguous_marks_disagreeing_overlaps_only():
    across = np.stack([_rect((112, 112), 0.0), _rect((112, 112), np.pi / 2)])
    masks, _ = data.label_layers(across)
    amb = data.angle_ambiguous(across)
    assert (amb == masks.all(0)).all() and amb.sum() > 100
    parallel = np.stack([_rect((112, 112), 0.3), _rect((112, 118), 0.3 + np.radians(5))])
    assert data.angle_ambiguous(parallel).sum() == 0
    assert data.angle_ambiguous(np.zeros((0, 4, 2), np.float32)).sum() == 0


def test_loss_skips_cos_and_sin_on_ambiguous_pixels_only():
    rects = np.stack([_rect((112, 112), 0.0), _rect((112, 112), np.pi / 2)])
    tgt = torch.from_numpy(data.targets(rects))[None]
    amb = torch.from_numpy(data.angle_ambiguous(rects))[None, None]
    base = _heads(1.0, 0.0, 0.3)
    moved = [p.clone() for p in base]
    moved[1][amb] = -5.0  # cos on the ambiguous pixels only
    assert train.loss_fn(moved, tgt, ambiguous=amb) == train.loss_fn(base, tgt, ambiguous=amb)
    assert train.loss_fn(moved, tgt) != train.loss_fn(base, tgt)
    moved[1][0, 0, 10, 10] = -5.0  # and one background pixel, which is still scored
    assert train.loss_fn(moved, tgt, ambiguous=amb) != train.loss_fn(base, tgt, ambiguous=amb)


def test_table_surface_recovers_a_curved_table_under_objects():
    """`data.table_surface` fits the table, not the objects on it: on a quadratic table
    with a 3 cm box over an eighth of the view the box stands 3 cm above the surface and the
    table 0 (a plane fit would leave the curvature, the mean would leave the whole tilt)."""
    r, c = np.mgrid[0:data.OUT, 0:data.OUT] / data.OUT
    table = 0.9 + 0.2 * r - 0.05 * c + 0.03 * r * r + 0.01 * r * c
    d = table.copy()
    box = (slice(80, 170), slice(60, 130))
    d[box] -= 0.03
    surface = data.table_surface(d.astype(np.float32))
    assert np.abs(surface - table).max() < 1e-5
    old, data.INPUT = data.INPUT, "table"
    try:
        x = data.normalise(d.astype(np.float32))
    finally:
        data.INPUT = old
    on_box = np.zeros(x.shape, bool)
    on_box[box] = True
    assert np.abs(x[on_box] + 0.03).max() < 1e-5
    assert np.abs(x[~on_box]).max() < 1e-5


def test_failure_classes_name_what_would_make_the_grasp_correct():
    """`failures.failure` names the first fix that makes a wrong grasp correct: a horizontal
    rectangle 60 x 30 at (100, 100) against grasps at its centre with a wrong angle, a wrong
    length, both, and one far off it; and a thin rectangle that only its own jaw matches."""
    import math

    import failures

    rect = pyeval.corners((100.0, 100.0, 0.0, 60.0, 30.0))[None]
    assert pyeval.correct((100.0, 100.0, 0.0, 60.0, 30.0), rect)
    assert failures.failure((100.0, 100.0, math.pi / 2, 60.0, 30.0), rect) == "angle"
    assert failures.failure((100.0, 100.0, 0.0, 6.0, 3.0), rect) == "length"
    assert failures.failure((100.0, 100.0, math.pi / 2, 6.0, 3.0), rect) == "angle+length"
    assert failures.failure((100.0, 180.0, 0.0, 60.0, 30.0), rect) == "position(80px)"
    assert failures.failure(None, rect) == "none"
    # A jaw far from half the length: only the rectangle's own jaw makes the grasp correct.
    thin = pyeval.corners((100.0, 100.0, 0.0, 60.0, 4.0))[None]
    assert failures.failure((100.0, 100.0, 0.0, 60.0, 30.0), thin) == "jaw"
