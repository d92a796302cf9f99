"""Deployment and training-shape benchmarks (issue 19), written as Markdown.

``make bench`` replaces this script's region of BENCHMARKS.md (``--merge BENCHMARKS.md``).
Sections (``--sections``, all by default):

- ``int8``: full 1 x 5 x 13 x 256 x 256 input, batch 1: eager fp32, the fast path (bf16 where
  the CPU has it natively, else fp32: ``precision="auto"``) and int8
  through both backends of ``deploy.quantize`` (OpenVINO + NNCF, PT2E + inductor), round-robin
  in one process, ratios to eager fp32; the largest difference to eager on each output and the
  class argmax agreement on the occupied cells (random weights, random occupancy).
- ``accuracy``: ``make train``'s checkpoint on the synthetic test split through the Lightning
  test loop: the training forward against the fast path and int8 (calibrated on the train
  split), every metric and the per-cell class argmax on the non-empty cells.
- ``sparse``: the stem's first convolution (the only layer that sees the binary occupancy)
  dense against a scatter over the occupied voxels, equal outputs, and its share of the whole
  network's time.
- ``streaming``: ``StreamingPredictor`` on the fast path and on int8, each over at least
  300 consecutive sweeps of one synthetic scene in a fresh process: the distribution of the
  end-to-end latency per sweep and of the network stage.
- ``train``: one training step with pairs as one 2B batch (``MotionNetModule.training_step``),
  all loss terms: eager fp32 against ``speed=fast``, round-robin; the fast path at 8 pairs with
  its peak memory (fresh process); the DataLoader's pair batches per second beside it.

``--quick`` shrinks every size for a smoke check of the script itself. On a CPU without VNNI /
AMX the library refuses int8 (``deploy.quantize.check_int8_available``) and its rows are left
out with the reason; ``--force-int8`` measures them anyway (the bench only: what int8 would
give there).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_perf import (  # noqa: E402
    ALL,
    EAGER,
    LOADER_CACHE,
    OCCUPANCY,
    WORLD,
    build_net,
    latest_checkpoint,
    load_text,
    log,
    loss_terms,
    median_ms,
    not_measured,
    not_measured_lines,
    random_batch,
    random_bev,
    round_robin,
    table,
    to_device,
    vm_hwm_mib,
)

from motionnet_pl.data.grid import Grid  # noqa: E402
from motionnet_pl.deploy.fast import compile_for_inference  # noqa: E402
from motionnet_pl.deploy.quantize import CALIBRATION_CLIPS  # noqa: E402
from motionnet_pl.utils import hardware  # noqa: E402

SECTIONS = ("int8", "accuracy", "sparse", "streaming", "train")
# The fast path as compile_for_inference(precision="auto") picks it on this CPU.
FAST_PRECISION = hardware.auto_inference_precision("cpu")
BF16 = FAST_PRECISION == "bf16"
FAST_CFG = {**ALL, "precision": FAST_PRECISION}
FAST_NAME = f"fast {FAST_PRECISION} (fold + CL + compile{' + bf16' if BF16 else ''})"
INT8_OV = {**EAGER, "precision": "int8", "int8_backend": "openvino"}
INT8_PT2E = {**ALL, "precision": "int8", "int8_backend": "pt2e"}
CONFIGS: dict[str, dict] = {
    "eager fp32": EAGER,
    FAST_NAME: FAST_CFG,
    "int8, OpenVINO + NNCF": INT8_OV,
    "int8, PT2E + inductor (torchao)": INT8_PT2E,
}
FASTEST = "int8, OpenVINO + NNCF"
FORCED = False  # int8 measured on a CPU the library refuses it on (--force-int8)


def int8_refusal(force: bool) -> str | None:
    """Why the library refuses int8 on this CPU (None: it does not). ``force``: let it run
    anyway, for this process (the bench's ``--force-int8``)."""
    from motionnet_pl.deploy import quantize

    try:
        quantize.check_int8_available("cpu", "openvino")
        return None
    except quantize.Int8Error as err:
        if not force:
            return str(err)
        global FORCED
        FORCED = True
        quantize.int8_cpu_features = lambda: ["forced by --force-int8"]
        return None


def active_configs(skip_int8: bool) -> dict[str, dict]:
    return {k: v for k, v in CONFIGS.items() if not (skip_int8 and v["precision"] == "int8")}


def percentiles(values: list[float]) -> dict[str, float]:
    """Median, p90, p99 and max of ``values`` (seconds) in ms."""
    ordered = sorted(values)

    def at(q: float) -> float:
        return 1000 * ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]

    return {"median": at(0.5), "p90": at(0.9), "p99": at(0.99), "max": 1000 * ordered[-1]}


def calibration(size: int, clips: int = 8) -> list[torch.Tensor]:
    return [random_bev(1, size, seed=100 + i) for i in range(clips)]


# --------------------------------------------------------------------------------- sections
def measure_int8(size: int, rounds: int, skip_int8: bool) -> dict:
    net = build_net()
    bev = random_bev(1, size)
    occupancy = bev.to(torch.uint8)  # what the voxeliser gives a deployment (0 / 1)
    with torch.inference_mode():
        ref = net(bev)
    occupied = bev[0, -1].amax(0).bool()
    fns, prepare_s, diffs, agree = {}, {}, {}, {}
    for name, cfg in active_configs(skip_int8).items():
        log(f"int8: preparing {name}")
        t0 = time.perf_counter()
        extra = {"calibration": calibration(size)} if cfg["precision"] == "int8" else {}
        fast = compile_for_inference(net, **cfg, **extra)
        x = bev if cfg is EAGER else occupancy
        out = fast(x)
        fast(x)
        prepare_s[name] = time.perf_counter() - t0
        pairs = [(out.absolute_disp(), ref.absolute_disp()), (out.cls, ref.cls),
                 (out.state, ref.state)]  # fmt: skip
        diffs[name] = [float((a - b).abs().max()) for a, b in pairs]
        same = out.cls.argmax(1)[0] == ref.cls.argmax(1)[0]
        agree[name] = float(same[occupied].float().mean())
        fns[name] = lambda fast=fast, x=x: fast(x)
    log("int8: timing")
    times = round_robin(fns, rounds, "cpu", repeat=3)
    return {"size": size, "times": times, "prepare_s": prepare_s, "diffs": diffs, "agree": agree}


ACCURACY: dict[str, dict | None] = {
    "eager fp32 (training forward)": None,
    f"fast {FAST_PRECISION}": {"precision": FAST_PRECISION},
    "int8, OpenVINO + NNCF": {"precision": "int8", "int8_backend": "openvino"},
    "int8, PT2E + inductor": {"precision": "int8", "int8_backend": "pt2e"},
}


def measure_accuracy(ckpt: Path | None, skip_int8: bool) -> dict | None:
    """Every test metric of ``make train``'s checkpoint on the synthetic test split, and the
    class argmax agreement with the training forward on the non-empty cells."""
    if ckpt is None or not (LOADER_CACHE / "manifest.json").is_file():
        return None
    import lightning as L
    from hydra.utils import instantiate
    from omegaconf import OmegaConf, open_dict

    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import load_weights
    from motionnet_pl.config.compose import compose_config

    cfg = compose_config("eval", "experiment=default", f"ckpt_path={ckpt}")
    rows, agree, reference = {}, {}, None
    for name, inference in ACCURACY.items():
        if skip_int8 and inference and inference["precision"] == "int8":
            continue
        log(f"accuracy: {name}")
        with open_dict(cfg):
            cfg.speed.inference = OmegaConf.create(inference) if inference else None
        module = build_module(cfg)
        load_weights(module, ckpt)
        datamodule = instantiate(cfg.data)
        trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)  # fmt: skip
        trainer.test(module, datamodule=datamodule, verbose=False)
        rows[name] = dict(module.test_results)
        predict = module.__dict__["_fast_predictor"] or module.net.eval()
        classes = []
        with torch.inference_mode():
            for batch in datamodule.test_dataloader():
                mask = batch["non_empty"].bool()
                classes.append(predict(batch["bev"]).cls.argmax(1)[mask])
        classes = torch.cat(classes)
        reference = classes if reference is None else reference
        agree[name] = float((classes == reference).float().mean())
    return {"ckpt": str(ckpt.relative_to(ROOT)), "rows": rows, "agree": agree}


class SparseStemConv(torch.nn.Module):
    """The stem's first 3 x 3 convolution computed from the occupied voxels only: for each of
    the 9 kernel offsets, the weight columns of the occupied voxels' height cells added into
    the output cells they reach (``index_add_``), then the bias. Same values as the dense
    convolution on a binary input (up to the order of the additions)."""

    def __init__(self, conv: torch.nn.Conv2d) -> None:
        super().__init__()
        w = conv.weight.detach()  # [C, Z, 3, 3]
        self.register_buffer("w", w.permute(2, 3, 1, 0).contiguous())  # [3, 3, Z, C]
        self.register_buffer("b", conv.bias.detach() if conv.bias is not None else None)

    def forward(self, occ: torch.Tensor) -> torch.Tensor:
        """``occ [N, Z, H, W]`` binary -> ``[N, C, H, W]``."""
        n, _, h, wd = occ.shape
        c = self.w.shape[-1]
        idx = occ.nonzero(as_tuple=True)  # (frame, z, y, x) of the occupied voxels
        out = torch.zeros(n * (h + 2) * (wd + 2), c)
        f, z, y, x = idx
        for dy in range(3):
            for dx in range(3):
                # Voxel (y, x) reaches output (y + 1 - dy, x + 1 - dx); padded by one cell.
                target = (f * (h + 2) + (y + 2 - dy)) * (wd + 2) + (x + 2 - dx)
                out.index_add_(0, target, self.w[dy, dx][z])
        out = out.view(n, h + 2, wd + 2, c)[:, 1:-1, 1:-1].permute(0, 3, 1, 2)
        return out + self.b.view(1, -1, 1, 1) if self.b is not None else out


def measure_sparse(size: int, rounds: int) -> dict:
    from motionnet_pl.deploy.fast import fold_batchnorm

    net = fold_batchnorm(build_net())
    conv = net.backbone.stem[0].conv
    frames = random_bev(1, size)[0]  # [T, Z, H, W]
    sparse = SparseStemConv(conv)
    dense_fast = torch.compile(conv, dynamic=False)
    whole = compile_for_inference(build_net(), **FAST_CFG)
    bev = frames[None]
    with torch.inference_mode():
        want = conv(frames)
        got = sparse(frames)
        dense_fast(frames)
        whole(bev)

    def compiled() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=BF16):
            dense_fast(frames)

    def timed(fn):
        def run() -> None:
            with torch.inference_mode():
                fn()

        return run

    compiled()
    fns = {
        "dense fp32 (oneDNN)": timed(lambda: conv(frames)),
        f"dense {FAST_PRECISION}, compiled": compiled,
        "sparse scatter (occupied voxels)": timed(lambda: sparse(frames)),
        f"whole network, fast {FAST_PRECISION}": lambda: whole(bev),
    }
    times = round_robin(fns, rounds, "cpu")
    return {
        "size": size,
        "occupied": int(frames.sum()),
        "max_diff": float((got - want).abs().max()),
        "ms": {k: median_ms(v) for k, v in times.items()},
    }


def child_streaming(spec: dict) -> dict:
    """In a fresh process: ``StreamingPredictor`` over ``sweeps`` consecutive sweeps of the
    synthetic world's first scene (after 3 warm-up sweeps)."""
    from motionnet_pl.data.nuscenes import NuScenesReader
    from motionnet_pl.deploy.streaming import STAGES, StreamingPredictor
    from motionnet_pl.utils.malloc import keep_freed_memory

    keep_freed_memory()
    int8_refusal(spec.get("force_int8", False))
    reader = NuScenesReader(WORLD)
    scene = reader.scenes[0]
    sds = reader.lidar_sweeps(scene["token"])[: spec["sweeps"] + 3]
    half = spec["half"]
    grid = Grid(x_range=(-half, half), y_range=(-half, half))
    fast = dict(CONFIGS[spec["config"]])
    if fast["precision"] == "int8":
        fast["calibration"] = calibration(grid.H)
    sp = StreamingPredictor(build_net(), grid=grid, fast=fast)
    loads = [(reader.load_points(sd), reader.sensor_to_global(sd)) for sd in sds]
    # A consumer takes each prediction and lets it go: keep the timings only (holding 320
    # predictions of 5 MB each would measure the allocator's page faults instead).
    timings = [sp.push(p, pose).timings for p, pose in loads]
    steady = timings[3:]
    return {
        "scene": scene["name"],
        "sweeps": len(steady),
        "grid": grid.H,
        "points": statistics.median(len(p) for p, _ in loads),
        "stages": {s: percentiles([t[s] for t in steady]) for s in (*STAGES, "total")},
    }


def child_loader(spec: dict) -> dict:
    """In a fresh process: pair batches per second of the train DataLoader (2 workers) over
    ``make train``'s cache."""
    from motionnet_pl.data.datamodule import MotionNetDataModule

    manifest = json.loads((LOADER_CACHE / "manifest.json").read_text())
    grid = Grid(**manifest["config"]["grid"])
    dm = MotionNetDataModule(str(LOADER_CACHE), grid=grid.to_dict(), batch_size=spec["pairs"],
                             num_workers=2, pairs=True, progress=False)  # fmt: skip
    dm.setup("fit")
    n, t0 = 0, time.perf_counter()
    for i, batch in enumerate(dm.train_dataloader()):
        n += batch["bev"].shape[0]
        if i >= 16:
            break
    return {"grid": grid.H, "pairs_per_s": n / (time.perf_counter() - t0)}


def run_child(spec: dict) -> dict:
    proc = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(spec)],
        capture_output=True, text=True, timeout=3000,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"child {spec} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure_streaming(sweeps: int, half: float, skip_int8: bool) -> dict | None:
    if not (WORLD / "splits.json").is_file():
        return None
    out = {}
    for name in (FAST_NAME,) if skip_int8 else (FAST_NAME, FASTEST):
        log(f"streaming: {name}")
        out[name] = run_child({"kind": "streaming", "config": name, "sweeps": sweeps,
                               "half": half, "force_int8": FORCED})  # fmt: skip
    return out


def pair_step(pairs: int, size: int, fast: bool, device: torch.device | None = None):
    """``MotionNetModule.training_step`` on a batch of ``pairs`` pairs (one 2B forward), all
    loss terms, then backward and Adam; ``fast``: ``speed=fast`` (bf16 autocast where the CPU
    has it natively, channels-last, torch.compile, fused Adam), else eager fp32."""
    from motionnet_pl.training.module import MotionNetModule

    grid = Grid(x_range=(-size / 8, size / 8), y_range=(-size / 8, size / 8))
    module = MotionNetModule(
        net=build_net().train(),
        losses=loss_terms("all", grid),
        optimizer=functools.partial(torch.optim.Adam, lr=1.6e-3),
        channels_last=fast,
        compile=fast,
        fused_optimizer=fast,
    ).to(device or "cpu")
    module.train()
    module.log = lambda *args, **kwargs: None  # no trainer here: the step's logging is skipped
    opt = module.configure_optimizers()
    batch = to_device(random_batch(pairs, size, pair=True), device or torch.device("cpu"))
    kind = (device or torch.device("cpu")).type
    bf16 = hardware.auto_training_precision(kind) == "bf16-mixed"  # speed.precision=auto

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        with torch.autocast(kind, dtype=torch.bfloat16, enabled=fast and bf16):
            total = module.training_step(batch, 0)
        total.backward()
        opt.step()

    return step


def child_train_memory(spec: dict) -> dict:
    step = pair_step(spec["pairs"], spec["size"], spec["fast"])
    before = vm_hwm_mib()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return {"peak_mib": vm_hwm_mib(), "before_mib": before, "last_step_s": times[-1]}


FAST_TRAIN = f"speed=fast ({'bf16' if BF16 else 'fp32'} + CL + compile + fused Adam)"


def measure_train(size: int, rounds: int, pairs: int, big_pairs: int) -> dict:
    steps = {
        "eager fp32": pair_step(pairs, size, False),
        FAST_TRAIN: pair_step(pairs, size, True),
    }
    for name, step in steps.items():
        log(f"train: warming up {name}")
        step()
        step()
    times = round_robin(steps, rounds, "cpu")
    memory = {}
    for fast, n in ((False, pairs), (True, pairs), (True, big_pairs)):
        log(f"train: memory, fast={fast}, {n} pairs")
        try:
            memory[f"{'speed=fast' if fast else 'eager fp32'}, {n} pairs"] = run_child(
                {"kind": "train_memory", "pairs": n, "size": size, "fast": fast}
            )
        except RuntimeError as err:
            memory[f"{'speed=fast' if fast else 'eager fp32'}, {n} pairs"] = {
                "error": str(err).splitlines()[-1]
            }
    loader = None
    if (LOADER_CACHE / "manifest.json").is_file():
        # In a fresh process: forking the DataLoader's workers from this one, after the
        # OpenVINO, torchao and inductor sections, ended in a segmentation fault of this
        # process (twice, 2026-12-15; not reproduced by a small script).
        log("train: DataLoader")
        loader = run_child({"kind": "loader", "pairs": pairs})
    return {"size": size, "pairs": pairs, "times": times, "memory": memory, "loader": loader}


# --------------------------------------------------------------------------------- rendering
def render(args, results: dict, started: str, load_start: str, skipped: dict) -> str:
    lines = [
        "## Deployment: int8, sparse stem, streaming, pair-batch training "
        "(scripts/bench_deploy.py)",
        "",
        f"Run {started} on `{platform.machine()}`, {os.cpu_count()} CPUs, torch "
        f"{torch.__version__}, {torch.get_num_threads()} threads, CPU {hardware.cpu_name()} "
        f"(native bf16: {'yes' if BF16 else 'no'}, so the fast path is {FAST_PRECISION}). Load "
        f"average at start {load_start}, at end {load_text()} (ratios are measured round-robin "
        "in one process).",
        "",
    ]
    if results.get("int8_refusal"):
        lines += [f"int8 not measured, the library refuses it here: {results['int8_refusal']}",
                  ""]  # fmt: skip
    if FORCED:
        lines += ["int8 measured with `--force-int8` on a CPU without VNNI / AMX, where the "
                  "library refuses it (`precision=int8` raises `Int8Error`).", ""]  # fmt: skip
    lines += not_measured_lines(skipped)
    r = results.get("int8")
    if r:
        eager = median_ms(r["times"]["eager fp32"])
        rows = []
        for name, t in r["times"].items():
            ms = median_ms(t)
            d = " / ".join(f"{v:.1e}" for v in r["diffs"][name])
            agree = f"{100 * r['agree'][name]:.2f} %"
            rows.append([name, f"{ms:.1f}", f"{eager / ms:.2f}x", d, agree,
                         f"{r['prepare_s'][name]:.1f}"])  # fmt: skip
        lines += [f"### Inference, batch 1, 5 x 13 x {r['size']} x {r['size']}, CPU", "",
                  f"{args.rounds} rounds, each configuration 3 calls in a row per round, "
                  "the 2nd and 3rd timed (the steady state of a process running one network); "
                  "median. Random weights and occupancy. Eager fp32 "
                  "takes the float BEV (as the release's); the other paths take the uint8 "
                  "occupancy the voxeliser gives a deployment (`StreamingPredictor`) and cast "
                  "it inside. int8 is calibrated on 8 random clips. Differences: absolute "
                  "motion, class and state logits against eager fp32.", "",
                  table(["configuration", "median ms", "speed-up vs eager fp32",
                         "max abs diff disp / cls / state", "class argmax = eager (occupied)",
                         "prepare + 2 calls, s"], rows), ""]  # fmt: skip
    r = results.get("accuracy")
    if r:
        keys = ["err_static_mean", "err_slow_mean", "err_slow_median", "err_fast_mean",
                "err_fast_median", "mca", "oa"]  # fmt: skip
        base = r["rows"]["eager fp32 (training forward)"]
        rows = []
        for name, row in r["rows"].items():
            cells = []
            for k in keys:
                v, b = row.get(k, float("nan")), base.get(k, float("nan"))
                rel = 100 * (v - b) / b if b else 0.0
                cells.append(f"{v:.4f} ({rel:+.2f}%)")
            others = [(abs(row[k] - b) / abs(b), k) for k, b in base.items()
                      if k not in keys and k != "s_per_clip" and b and math.isfinite(b)
                      and math.isfinite(row.get(k, math.nan))]  # fmt: skip
            worst = max(others, default=(0.0, "-"))
            rows.append([name, *cells, f"{100 * worst[0]:.2f}% ({worst[1]})",
                         f"{100 * r['agree'][name]:.2f} %"])  # fmt: skip
        lines += ["### Accuracy on the synthetic test split", "",
                  f"`make train`'s checkpoint `{r['ckpt']}`, the Lightning test loop; int8 "
                  f"calibrated on {CALIBRATION_CLIPS} train clips. In brackets the change "
                  "relative to the first "
                  "row (target <= 1 %); last column: the class argmax equal to the first row's "
                  "on the non-empty cells (target >= 99 %); before it the largest change "
                  "of the other metrics (per class, per horizon 0.2-1.0 s).", "",
                  table(["path", *keys, "largest other change", "argmax = fp32"], rows),
                  ""]  # fmt: skip
    r = results.get("sparse")
    if r:
        rows = [[k, f"{v:.2f}"] for k, v in r["ms"].items()]
        lines += [f"### Sparse stem ({r['size']} x {r['size']}, 5 frames)", "",
                  f"The stem's first 3 x 3 convolution (13 -> 32 channels, BatchNorm folded) over "
                  f"the 5 frames of a random clip with {r['occupied']} occupied voxels "
                  f"({100 * OCCUPANCY:.1f} %); the scatter differs from the dense convolution by "
                  f"at most {r['max_diff']:.1e}. Median of {args.rounds} rounds.", "",
                  table(["what", "median ms"], rows), ""]  # fmt: skip
    r = results.get("streaming")
    if r:
        rows = []
        for name, res in r.items():
            for stage in ("model", "total"):
                p = res["stages"][stage]
                rows.append([name, stage, *(f"{p[k]:.1f}" for k in ("median", "p90", "p99",
                                                                    "max"))])  # fmt: skip
        first = next(iter(r.values()))
        lines += [f"### Streaming, {first['grid']} x {first['grid']}, one sweep in, prediction out",
                  "", f"`StreamingPredictor` over {first['sweeps']} consecutive sweeps of "
                  f"`{first['scene']}` (median {first['points']:.0f} points per sweep) after 3 "
                  "warm-up sweeps, each configuration in a fresh process after "
                  "`utils.malloc.keep_freed_memory()`. Target: median <= 35 ms, p99 <= 50 ms "
                  "end to end (`total`); `model` is the network's own stage.", "",
                  table(["path", "stage", "median ms", "p90 ms", "p99 ms", "max ms"], rows),
                  ""]  # fmt: skip
    r = results.get("train")
    if r:
        eager = median_ms(r["times"]["eager fp32"])
        rows = [[name, f"{median_ms(t):.0f}", f"{eager / median_ms(t):.2f}x",
                 f"{2 * r['pairs'] / statistics.median(t):.2f}"]
                for name, t in r["times"].items()]  # fmt: skip
        mem = [[k, f"{v['peak_mib']:.0f}" if "peak_mib" in v else v.get("error", "?"),
                f"{v['last_step_s']:.2f}" if "last_step_s" in v else ""]
               for k, v in r["memory"].items()]  # fmt: skip
        lines += [f"### Training step, pairs as one 2B batch, {r['size']} x {r['size']}, CPU", "",
                  f"`MotionNetModule.training_step` on {r['pairs']} pairs ({2 * r['pairs']} "
                  "clips in one forward), all loss terms (base, spatial, foreground and "
                  "background temporal), backward and Adam; median of "
                  f"{args.train_rounds} rounds.", "",
                  table(["configuration", "median ms/step", "speed-up", "clips/s"], rows), "",
                  "Peak memory (fresh process each, VmHWM, MiB):", "",
                  table(["configuration", "peak MiB", "3rd step, s"], mem), ""]  # fmt: skip
        if r["loader"]:
            lines += [f"The train DataLoader (2 workers, pair batches of {r['pairs']}, the "
                      f"{r['loader']['grid']} x {r['loader']['grid']} cache of `make train`) "
                      f"delivers {r['loader']['pairs_per_s']:.1f} clips/s.", ""]  # fmt: skip
    return "\n".join(lines).rstrip() + "\n"


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sections", default=",".join(SECTIONS))
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke check")
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--train-rounds", type=int, default=5)
    p.add_argument(
        "--force-int8",
        action="store_true",
        help="measure int8 on a CPU without VNNI / AMX, where the library refuses it",
    )
    p.add_argument("--merge", default=None, help="Markdown file whose region to replace")
    p.add_argument("--out", default=None, help="write the Markdown here")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
    if args.child:
        spec = json.loads(args.child)
        children = {"streaming": child_streaming, "train_memory": child_train_memory,
                    "loader": child_loader}  # fmt: skip
        fn = children[spec["kind"]]
        print(json.dumps(fn(spec)))
        return 0
    sections = [s for s in args.sections.split(",") if s]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        print(f"error: --sections: unknown {sorted(unknown)}; expected {SECTIONS}", file=sys.stderr)
        return 2
    size = 32 if args.quick else 256
    if args.quick:
        args.rounds, args.train_rounds = 2, 2
    started = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    load_start = load_text()
    refusal = int8_refusal(args.force_int8)
    skip_int8 = refusal is not None
    if refusal:
        log(f"int8: left out: {refusal}")
    results: dict = {"int8_refusal": refusal}
    needs = {"accuracy": "`make train`'s checkpoint and its cache", "streaming":
             f"the synthetic world {WORLD.relative_to(ROOT)}"}  # fmt: skip
    if "int8" in sections:
        results["int8"] = measure_int8(size, args.rounds, skip_int8)
    if "accuracy" in sections and not args.quick:
        results["accuracy"] = measure_accuracy(latest_checkpoint(), skip_int8)
    if "sparse" in sections:
        results["sparse"] = measure_sparse(size, args.rounds)
    if "streaming" in sections:
        results["streaming"] = measure_streaming(20 if args.quick else 320, size / 8, skip_int8)
    if "train" in sections:
        results["train"] = measure_train(size, args.train_rounds, 1 if args.quick else 2,
                                         2 if args.quick else 8)  # fmt: skip
    text = render(args, results, started, load_start,
                  not_measured(sections, results, needs, args.quick))  # fmt: skip
    if args.out:
        Path(args.out).write_text(text)
    if args.merge:
        from bench_merge import merge_region

        merge_region(args.merge, "bench_deploy.py", text)
    if not args.out and not args.merge:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
