"""GPU benchmarks (issue 19, part 5): one script for a machine that has a CUDA GPU.

``python scripts/bench_gpu.py --merge BENCHMARKS.md`` replaces this script's region of
BENCHMARKS.md with the GPU's name and:

- inference, batch 1, full 1 x 5 x 13 x 256 x 256 input: eager fp32, TF32, fp16 and bf16
  autocast, the compiled fast path (BatchNorm folded, channels-last, inductor) in fp16 and bf16,
  and the same captured in a CUDA graph (replayed with one copy of the input: batch-1 latency
  without launch overhead); int8 through ONNX Runtime's TensorRT execution provider when
  onnxruntime-gpu with TensorRT is installed (QDQ model calibrated on random clips), else the
  row says what is missing. Median latency, ratio to eager fp32, largest difference to eager on
  each output. Target on an H100-class GPU: batch-1 latency at most 4 ms.
- training step with pairs as one 2B batch, all loss terms: eager fp32 against bf16 autocast +
  channels-last + torch.compile (``speed=fast``), and its peak memory.

Without a CUDA device it writes one line saying so (``--quick`` checks the script on the CPU).
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_deploy import pair_step  # noqa: E402
from bench_perf import build_net, log, median_ms, random_bev, table  # noqa: E402

from motionnet_pl.deploy.fast import compile_for_inference  # noqa: E402


def timed(fn, rounds: int) -> list[float]:
    """Seconds per call of ``fn`` (CUDA-synchronised), after two warm-up calls."""
    for _ in range(2):
        fn()
    torch.cuda.synchronize()
    out = []
    for _ in range(rounds):
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        torch.cuda.synchronize()
        out.append(time.perf_counter() - t0)
    return out


def cuda_graph(fast, bev: torch.Tensor):
    """``fast`` captured in a CUDA graph: a callable that copies a new input into the static
    one and replays the graph (the returned outputs are the graph's static tensors)."""
    static = bev.clone()
    for _ in range(3):  # warm up on a side stream, as graph capture requires
        fast(static)
    torch.cuda.synchronize()
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        outputs = fast(static)

    def replay(x: torch.Tensor):
        static.copy_(x)
        graph.replay()
        return outputs

    return replay


def int8_tensorrt(net, bev: torch.Tensor):
    """int8 through ONNX Runtime's TensorRT provider, or the reason it is not available."""
    try:
        import onnxruntime as ort
    except ImportError:
        return None, "onnxruntime not installed"
    if "TensorrtExecutionProvider" not in ort.get_available_providers():
        return None, "no TensorrtExecutionProvider (pip install onnxruntime-gpu with TensorRT)"
    import tempfile

    from onnxruntime.quantization import CalibrationDataReader, QuantType, quantize_static

    from motionnet_pl.deploy.export import export_onnx

    tmp = Path(tempfile.mkdtemp())
    fp32, int8 = tmp / "model.onnx", tmp / "model_int8.onnx"
    export_onnx(net.cpu(), fp32, bev.cpu())

    class Clips(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter([{"bev": random_bev(1, bev.shape[-1], seed=s).numpy()}
                               for s in range(8)])  # fmt: skip

        def get_next(self):
            return next(self.items, None)

    quantize_static(str(fp32), str(int8), Clips(), weight_type=QuantType.QInt8)
    session = ort.InferenceSession(str(int8), providers=["TensorrtExecutionProvider"])
    x = bev.cpu().numpy()
    return (lambda: session.run(None, {"bev": x})), None


def measure_inference(size: int, rounds: int) -> dict:
    device = torch.device("cuda")
    net = build_net().to(device)
    bev = random_bev(1, size).to(device)
    with torch.inference_mode():
        ref = net(bev)
    eager = {"fold_bn": False, "channels_last": False, "compile": False, "device": device}
    fast = {"fold_bn": True, "channels_last": True, "compile": True, "device": device}
    rows, diffs = {}, {}

    def add(name, fn, out=None):
        log(f"gpu inference: {name}")
        rows[name] = timed(fn, rounds)
        if out is not None:
            diffs[name] = [float((getattr(out, k) - getattr(ref, k)).abs().max())
                           for k in ("disp", "cls", "state")]  # fmt: skip

    def autocast(dtype):
        def run():
            with torch.inference_mode(), torch.autocast("cuda", dtype=dtype):
                return net(bev)

        return run

    plain = compile_for_inference(net, precision="fp32", **eager)
    add("eager fp32", lambda: plain(bev), plain(bev))
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = True
    add("eager TF32", lambda: plain(bev), plain(bev))
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    for name, dtype in (("fp16", torch.float16), ("bf16", torch.bfloat16)):
        add(f"eager {name} autocast", autocast(dtype))
    compiled = compile_for_inference(net, precision="fp32", **fast)
    for name, dtype in (("fp16", torch.float16), ("bf16", torch.bfloat16)):

        def run(x, d=dtype):
            with torch.inference_mode(), torch.autocast("cuda", dtype=d):
                return compiled(x)

        add(f"fast {name} (fold + CL + compile)", lambda r=run: r(bev), run(bev))
        graph = cuda_graph(run, bev)
        add(f"fast {name} + CUDA graph", lambda g=graph: g(bev), graph(bev))
    fn, why = int8_tensorrt(build_net(), bev)
    if fn is not None:
        add("int8, ONNX Runtime TensorRT", fn)
    return {"size": size, "times": rows, "diffs": diffs, "int8_missing": why}


def measure_train(size: int, rounds: int, pairs: int) -> dict:
    rows, memory = {}, {}
    for name, fast in (("eager fp32", False), ("speed=fast (bf16 + CL + compile)", True)):
        log(f"gpu train: {name}")
        torch.cuda.reset_peak_memory_stats()
        step = pair_step(pairs, size, fast, device=torch.device("cuda"))
        rows[name] = timed(step, rounds)
        memory[name] = torch.cuda.max_memory_allocated() / 2**20
    return {"size": size, "pairs": pairs, "times": rows, "memory": memory}


def render(results: dict | None, started: str) -> str:
    lines = ["## GPU (scripts/bench_gpu.py)", ""]
    if results is None:
        lines.append(f"Run {started}: no CUDA device in this run; GPU figures not measured.")
        return "\n".join(lines) + "\n"
    lines += [f"Run {started} on **{results['name']}**, torch {torch.__version__}.", ""]
    r = results["inference"]
    eager = median_ms(r["times"]["eager fp32"])
    rows = []
    for name, t in r["times"].items():
        d = " / ".join(f"{v:.1e}" for v in r["diffs"][name]) if name in r["diffs"] else ""
        rows.append([name, f"{median_ms(t):.2f}", f"{eager / median_ms(t):.2f}x", d])
    lines += [f"### Inference, batch 1, 5 x 13 x {r['size']} x {r['size']} (target <= 4 ms)", "",
              table(["configuration", "median ms", "speed-up", "max abs diff disp / cls / state"],
                    rows), ""]  # fmt: skip
    if r["int8_missing"]:
        lines += [f"int8: not measured ({r['int8_missing']}).", ""]
    t = results["train"]
    eager = median_ms(t["times"]["eager fp32"])
    rows = [[name, f"{median_ms(v):.1f}", f"{eager / median_ms(v):.2f}x",
             f"{t['memory'][name]:.0f}"] for name, v in t["times"].items()]  # fmt: skip
    lines += [f"### Training step, {t['pairs']} pairs as one batch, all loss terms", "",
              table(["configuration", "median ms", "speed-up", "peak MiB"], rows), ""]  # fmt: skip
    return "\n".join(lines).rstrip() + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--merge", default=None)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
    started = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    results = None
    if torch.cuda.is_available():
        size = 64 if args.quick else 256
        rounds = 3 if args.quick else args.rounds
        results = {
            "name": torch.cuda.get_device_name(0),
            "inference": measure_inference(size, rounds),
            "train": measure_train(size, max(3, rounds // 10), 1 if args.quick else 8),
        }
    text = render(results, started)
    if args.out:
        Path(args.out).write_text(text)
    if args.merge:
        from bench_merge import merge_region

        merge_region(args.merge, "bench_gpu.py", text)
    if not args.out and not args.merge:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
