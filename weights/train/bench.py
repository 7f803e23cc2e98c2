"""PyTorch, ONNX Runtime and tfgrasp on the same weights, timed in one interleaved run.

    python weights/train/bench.py                                   # embed 48 reference weights
    python weights/train/bench.py --weights W.pt --rounds 10 --runs 3
    python weights/train/bench.py --smoke                           # one repetition each

Backends (batch 1, 224x224 depth):
- PyTorch fp32, network only, 1 and 2 threads (`torch.set_num_threads`);
- ONNX Runtime fp32 and dynamic int8 (`quantize_dynamic`, QInt8 weights), network only,
  1 thread, from `torch.onnx.export` of weights/train/model.py;
- `tfgrasp bench` for f32, fp16 and int8 blobs converted from the same state_dict with
  `tfgrasp-quantize convert` (int8 calibrated on 16 Cornell images), whole frame
  (640x480 depth in, preprocessing, network, grasp detection), one thread.
Each round runs every backend `--runs` times in turn (after `--warmup` untimed runs the
first time a backend is used), so machine noise hits every backend alike; the table gives
each backend's median over all rounds and its speed relative to PyTorch fp32 on 1 thread.
`--json` writes the table and every timing as JSON.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import data  # noqa: E402
import model  # noqa: E402
from train import SHARED, tool  # noqa: E402

DEFAULT_WEIGHTS = SHARED / "reference" / "trained_c48_d_cornell01" / "weights.pt"


def cornell_input() -> np.ndarray:
    """The reference crop of Cornell pcd0100 as network input (1, 1, 224, 224)."""
    s = data.load_dir(SHARED / "data" / "cornell", {"pcd0100"})[0]
    x, _ = data.view(s, data.Augment.none(), np.random.default_rng(0))
    return x[None]


class Torch:
    def __init__(self, net, x, threads):
        self.name = f"PyTorch fp32, {threads} thread{'s' if threads > 1 else ''} (network)"
        self.net, self.x, self.threads = net, torch.from_numpy(x), threads

    def run(self, n):
        torch.set_num_threads(self.threads)
        out = []
        with torch.inference_mode():
            for _ in range(n):
                t = time.perf_counter()
                self.net(self.x)
                out.append(1e3 * (time.perf_counter() - t))
        return out


class Ort:
    def __init__(self, path, x, label):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self.sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.name = f"ONNX Runtime {label}, 1 thread (network)"
        self.feed = {self.sess.get_inputs()[0].name: x}

    def run(self, n):
        out = []
        for _ in range(n):
            t = time.perf_counter()
            self.sess.run(None, self.feed)
            out.append(1e3 * (time.perf_counter() - t))
        return out


class Tfgrasp:
    def __init__(self, blob, label):
        self.blob = blob
        self.name = f"tfgrasp {label}, 1 thread (whole frame)"
        self.stages = None

    def run(self, n, warmup=1):
        res = subprocess.run(
            [str(tool("tfgrasp")), "bench", "--model", str(self.blob), "--runs", str(n),
             "--warmup", str(warmup), "--selected-only", "--json"],
            check=True, capture_output=True, text=True,
        )
        rep = json.loads(res.stdout)
        self.stages = rep["stages"]
        self.kernels = rep["kernels"]["selected"]
        return rep["runs_ms"]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--weights", type=pathlib.Path, default=DEFAULT_WEIGHTS)
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--runs", type=int, default=3, help="runs per backend per round")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--smoke", action="store_true", help="one round of one run, no warm-up")
    p.add_argument("--json", type=pathlib.Path, help="also write the results here")
    a = p.parse_args()
    if a.smoke:
        a.rounds, a.runs, a.warmup = 1, 1, 0

    net = model.load(str(a.weights)).eval()
    x = cornell_input()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        sd = tmp / "w.pt"
        torch.save(net.state_dict(), sd)
        onnx_f32 = tmp / "w.onnx"
        torch.onnx.export(net, (torch.from_numpy(x),), str(onnx_f32), input_names=["depth"],
                          output_names=["pos", "cos", "sin", "width"], opset_version=17,
                          dynamo=False)
        from onnxruntime.quantization import QuantType, quantize_dynamic

        onnx_int8 = tmp / "w.int8.onnx"
        quantize_dynamic(str(onnx_f32), str(onnx_int8), weight_type=QuantType.QInt8)
        blobs = {}
        quantize = str(tool("tfgrasp-quantize"))
        for prec in ("f32", "f16", "int8"):
            blobs[prec] = tmp / f"w.{prec}.tfg"
            cmd = [quantize, "convert", str(sd), "--precision", prec, "-o", str(blobs[prec])]
            if prec == "int8":
                cmd += ["--calibrate", f"cornell:{SHARED / 'data' / 'cornell'}"]
            subprocess.run(cmd, check=True, capture_output=True)

        backends = [
            Torch(net, x, 1), Torch(net, x, 2),
            Ort(onnx_f32, x, "fp32"), Ort(onnx_int8, x, "dynamic int8"),
            Tfgrasp(blobs["f32"], "f32"), Tfgrasp(blobs["f16"], "fp16"),
            Tfgrasp(blobs["int8"], "int8"),
        ]
        times = {b.name: [] for b in backends}
        for b in backends:  # warm-up
            if a.warmup and not isinstance(b, Tfgrasp):
                b.run(a.warmup)
        for _ in range(a.rounds):
            for b in backends:
                if isinstance(b, Tfgrasp):
                    times[b.name] += b.run(a.runs, warmup=max(1, a.warmup))
                else:
                    times[b.name] += b.run(a.runs)

    med = {k: statistics.median(v) for k, v in times.items()}
    base = med[backends[0].name]
    embed = net.embed_dim
    print(f"weights {a.weights} (depth, embed {embed}); {platform.processor() or platform.machine()}, "
          f"torch {torch.__version__}, onnxruntime "
          f"{__import__('onnxruntime').__version__}; {a.rounds} round(s) x {a.runs} run(s), "
          f"interleaved")
    print(f"| backend | median ms | speed vs PyTorch fp32 1 thread |")
    print(f"|---|---|---|")
    for b in backends:
        print(f"| {b.name} | {med[b.name]:.1f} | {base / med[b.name]:.2f}x |")
    int8 = backends[-1]
    print(f"tfgrasp int8 whole frame vs PyTorch fp32 network, 1 thread: "
          f"{base / med[int8.name]:.2f}x (kernels {int8.kernels})")
    print("tfgrasp int8 stages (median ms of the last round): "
          + ", ".join(f"{s['name']} {s['median_ms']:.1f}" for s in int8.stages))
    if a.json:
        a.json.write_text(json.dumps({"weights": str(a.weights), "embed": embed, "median_ms": med,
                                      "ratio_vs_torch1": {k: base / v for k, v in med.items()},
                                      "times_ms": times, "int8_stages": int8.stages}, indent=1))


if __name__ == "__main__":
    main()
