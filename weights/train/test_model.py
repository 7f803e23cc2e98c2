"""The PyTorch network against the reference fixtures in `shared/reference`.

    python -m pytest weights/train/test_model.py

Every recorded activation and the four heads must match the authors' implementation
within TOL (absolute, on activations of order 1-10), the state_dict must load strictly,
and the buffers our code derives (relative position index, shift masks) must equal the
reference's.
"""

import os
import pathlib
import tempfile

import pytest
import torch
from safetensors.torch import load_file

import model

SHARED = pathlib.Path(
    os.environ.get("TFGRASP_SHARED", pathlib.Path(__file__).resolve().parents[2] / ".." / "shared")
)
REF = SHARED / "reference"
TOL = 1e-4

CASES = [
    ("random_c24_rgbd", "pcd0100"),
    ("random_c24_rgbd", "pcd0137"),
    ("trained_c24_d_cornell01", "pcd0100"),
    ("trained_c24_d_cornell01", "pcd0121"),
    ("trained_c24_d_cornell01", "pcd0150"),
    ("trained_c48_d_cornell01", "pcd0100"),
    ("trained_c48_d_cornell01", "pcd0121"),
    ("trained_c48_d_cornell01", "pcd0150"),
]


def _net(folder):
    return model.load(str(REF / folder / "weights.pt")).eval()


@pytest.mark.parametrize("folder,sample", CASES)
def test_activations_match_reference(folder, sample):
    net = _net(folder)
    fixture = load_file(str(REF / folder / f"{sample}_activations.safetensors"))
    record = {}
    with torch.no_grad():
        net(fixture["input"], record)
    names = [k for k in fixture if k != "input"]
    assert {"pos", "cos", "sin", "width"} <= set(names)
    for name in names:
        assert name in record, f"no activation named {name}"
        got, want = record[name], fixture[name]
        assert got.shape == want.shape, (name, got.shape, want.shape)
        err = (got - want).abs().max().item()
        assert err <= TOL, f"{folder}/{sample} {name}: max abs error {err:.3g} > {TOL}"


@pytest.mark.parametrize("folder", sorted({f for f, _ in CASES}))
def test_derived_buffers_equal_reference(folder):
    ref = torch.load(REF / folder / "weights.pt", map_location="cpu", weights_only=True)
    ours = _net(folder).state_dict()
    assert set(ours) == set(ref)
    for key in ref:
        if key.endswith("relative_position_index") or key.endswith("attn_mask"):
            assert torch.equal(ours[key], ref[key]), key


def test_fresh_network_has_reference_keys_and_shapes():
    ref = torch.load(REF / "trained_c48_d_cornell01" / "weights.pt", weights_only=True)
    ours = model.TFGrasp(in_chans=1, embed_dim=48).state_dict()
    assert {k: tuple(v.shape) for k, v in ours.items()} == {
        k: tuple(v.shape) for k, v in ref.items()
    }


def test_saved_state_dict_round_trips():
    net = model.TFGrasp(in_chans=1, embed_dim=24)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "w.pt")
        torch.save(net.state_dict(), path)
        back = model.load(path)
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k


def test_table_input_marker_round_trips():
    """The exported state_dict of a table-input network carries `TABLE_KEY` (which
    `tfgrasp-quantize` reads); `load` takes the network without it and names the input."""
    net = model.TFGrasp(in_chans=1, embed_dim=24)
    marked = model.mark_input(net.state_dict(), "table")
    assert model.TABLE_KEY in marked and model.input_of(marked) == "table"
    assert model.input_of(model.mark_input(net.state_dict(), "mean")) == "mean"
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "w.pt")
        torch.save(marked, path)
        back = model.load(path)
    assert back.input == "table"
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k


def _tool(name):
    path = pathlib.Path(__file__).resolve().parents[2] / "target" / "release" / name
    if not path.exists():
        pytest.skip(f"{path} not built (cargo build --release)")
    return str(path)


def test_quantize_tool_imports_our_checkpoint():
    """A state_dict saved by this code converts, and the f32 blob detects what the .pt does."""
    import json
    import subprocess

    quantize = _tool("tfgrasp-quantize")
    torch.manual_seed(3)
    net = model.TFGrasp(in_chans=1, embed_dim=24)
    cornell = SHARED / "data" / "cornell"
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        for f in cornell.glob("**/pcd010[0-2]*"):
            os.symlink(f.resolve(), d / f.name)
        torch.save(net.state_dict(), d / "w.pt")
        subprocess.run([quantize, "convert", str(d / "w.pt"), "--precision", "f32", "-o",
                        str(d / "w.tfg")], check=True, capture_output=True)
        reports = [
            json.loads(subprocess.run([quantize, "eval", str(d / m), "--dataset", f"cornell:{d}",
                                       "--json", "--jobs", "1"], check=True,
                                      capture_output=True, text=True).stdout)
            for m in ("w.pt", "w.tfg")
        ]
    assert reports[0]["images"] == 3
    for a, b in zip(reports[0]["per_image"], reports[1]["per_image"]):
        assert (a["grasp"] or {}).get("row") == (b["grasp"] or {}).get("row"), (a, b)
        assert (a["grasp"] or {}).get("col") == (b["grasp"] or {}).get("col"), (a, b)
