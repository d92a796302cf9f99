"""Performance benchmarks of the fast inference and training paths, written as Markdown.

``make bench`` replaces this script's region of BENCHMARKS.md (``--merge BENCHMARKS.md``);
``make bench-perf`` writes it alone (``--out BENCHMARKS_perf.md``). Sections (``--sections``,
all by default):

- ``inference``: full 1 x 5 x 13 x 256 x 256 input, batch 1: median latency of eager fp32, of
  each optimisation of ``motionnet_pl.deploy.fast.compile_for_inference`` alone (BatchNorm
  folding, channels-last, torch.compile, bf16 autocast) and of all together, as ratios to eager
  fp32 measured in this one process, round-robin (one call of each configuration per round, so
  that a change of machine load hits all alike); the largest difference to eager on each output.
- ``accuracy``: ``make train``'s checkpoint on the synthetic test split through the Lightning
  test loop, training forward against the deployment path (``speed.inference``).
- ``memory``: peak resident memory (``VmHWM`` of ``/proc/self/status``) of each inference
  configuration and of the training steps, each in a fresh child process (compilation included).
- ``train``: one training step (forward, loss terms, backward, Adam) at batch 2, base loss
  terms and all loss terms (with the consistency terms, on train pairs): eager fp32 against
  bf16 autocast, + channels-last, + torch.compile (the fast path), round-robin.
- ``loader``: samples/s of the DataLoader alone (cached clips of the synthetic world) against the
  samples/s the training step consumes at the same grid.
- ``streaming``: ``StreamingPredictor`` over a synthetic nuScenes-format scene at full
  resolution: latency per sweep split into its stages, in fresh processes with and without
  ``utils.malloc.keep_freed_memory()``.
- ``scaling``: latency (eager fp32 and the fast path) against grid size and frame count.
- ``gpu``: the same inference and training comparison on CUDA when a GPU is present.

``--quick`` shrinks every size for a smoke check of the script itself.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from motionnet_pl.data.grid import Grid  # noqa: E402
from motionnet_pl.deploy.fast import compile_for_inference  # noqa: E402
from motionnet_pl.deploy.streaming import STAGES, StreamingPredictor  # noqa: E402
from motionnet_pl.models.backbones.stpn import STPN  # noqa: E402
from motionnet_pl.models.heads import MotionNetHeads  # noqa: E402
from motionnet_pl.models.motionnet import MotionNet  # noqa: E402
from motionnet_pl.training.module import MotionNetModule  # noqa: E402
from motionnet_pl.utils import hardware  # noqa: E402
from motionnet_pl.utils.malloc import keep_freed_memory  # noqa: E402

# The inductor compile-worker pool keeps CPUs busy after a compile returns, which skews the
# timings that follow on a 2-core machine: compile in-process instead.
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
# Every configuration compiles a new copy of the same classes: without a higher limit dynamo
# would silently fall back to eager after 8 of them.
torch._dynamo.config.recompile_limit = 256
torch._dynamo.config.accumulated_recompile_limit = 4096

SECTIONS = ("inference", "accuracy", "memory", "train", "loader", "streaming", "scaling", "gpu")
OCCUPANCY = 0.008  # share of occupied voxels of a nuScenes sweep (SPEC section 7)
WORLD = ROOT / "data_cache" / "synthetic" / "world_v3_s0_n8"
LOADER_CACHE = ROOT / "data_cache" / "synthetic" / "world_v3_s0_n8_cache" / "f5_g16.0"

EAGER: dict = dict(fold_bn=False, channels_last=False, compile=False, precision="fp32",
                   frame_by_frame=False)  # fmt: skip
"""``compile_for_inference`` arguments of plain eager fp32; each row below names its changes."""
ALL: dict = {**EAGER, "fold_bn": True, "channels_last": True, "compile": True, "precision": "bf16"}
INFER_CONFIGS: dict[str, dict] = {
    "eager fp32": EAGER,
    "BN fold": {**EAGER, "fold_bn": True},
    "channels-last": {**EAGER, "channels_last": True},
    "frame by frame": {**EAGER, "frame_by_frame": True},
    "torch.compile": {**EAGER, "compile": True},
    "bf16 autocast": {**EAGER, "precision": "bf16"},
    "compile + bf16": {**EAGER, "compile": True, "precision": "bf16"},
    "all (fold + CL + compile + bf16)": ALL,
    "all + frame by frame": {**ALL, "frame_by_frame": True},
    "all, fp32": {**ALL, "precision": "fp32"},
    "fold + CL + bf16, no compile": {**ALL, "compile": False},
}
NO_COMPILE = "fold + CL + bf16, no compile"
FAST = "all (fold + CL + compile + bf16)"
TRAIN_CONFIGS: dict[str, dict] = {
    "eager fp32": dict(bf16=False, channels_last=False, compile=False),
    "bf16 autocast": dict(bf16=True, channels_last=False, compile=False),
    "channels-last": dict(bf16=False, channels_last=True, compile=False),
    "torch.compile": dict(bf16=False, channels_last=False, compile=True),
    "bf16 + channels-last": dict(bf16=True, channels_last=True, compile=False),
    "bf16 + CL + compile (speed=fast)": dict(bf16=True, channels_last=True, compile=True),
}
# Compiling a training graph costs about a minute here: the base terms time these only.
TRAIN_BASE = ("eager fp32", "bf16 autocast", "bf16 + channels-last",
              "bf16 + CL + compile (speed=fast)")  # fmt: skip
TRAIN_CL = "bf16 + channels-last"  # the training row of the memory and loader sections
ACCURACY_CONFIGS: dict[str, dict | None] = {
    "eager fp32 (training forward)": None,
    "fast fp32 (fold + CL + compile)": {"precision": "fp32"},
    "fast bf16 (fold + CL + compile + bf16)": {"precision": "bf16"},
}
# A CPU without native bf16 emulates it 16-80x slower than fp32 (utils.hardware): its bf16
# rows would measure the emulation for hours, so they are left out there and the fast path is
# what speed=fast and precision="auto" pick on it, fp32.
BF16_LEFT_OUT = not hardware.native_bf16("cpu")
if BF16_LEFT_OUT:
    INFER_CONFIGS = {k: v for k, v in INFER_CONFIGS.items() if v["precision"] != "bf16"}
    INFER_CONFIGS["fold + CL, no compile"] = {**ALL, "precision": "fp32", "compile": False}
    NO_COMPILE, FAST = "fold + CL, no compile", "all, fp32"
    TRAIN_CONFIGS = {k: v for k, v in TRAIN_CONFIGS.items() if not v["bf16"]}
    TRAIN_CONFIGS["CL + compile (speed=fast, fp32)"] = dict(bf16=False, channels_last=True,
                                                            compile=True)  # fmt: skip
    TRAIN_BASE = ("eager fp32", "channels-last", "CL + compile (speed=fast, fp32)")
    TRAIN_CL = "channels-last"
    ACCURACY_CONFIGS = {
        k: v for k, v in ACCURACY_CONFIGS.items() if not (v and v["precision"] == "bf16")
    }


def log(msg: str) -> None:
    print(f"[bench_perf {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def not_measured(sections, results: dict, needs: dict[str, str], quick: bool) -> dict[str, str]:
    """The sections asked for that found nothing to measure (result None), each with what it
    ``needs``, logged; ``accuracy`` under ``--quick`` is left out on purpose, not missing."""
    missing = {k: needs[k] for k in sections if k in needs and results.get(k) is None
               and not (k == "accuracy" and quick)}  # fmt: skip
    for name, what in missing.items():
        log(f"{name}: skipped, it needs {what} (run `make train` first)")
    return missing


def not_measured_lines(missing: dict[str, str]) -> list[str]:
    """The Markdown lines naming each section ``not_measured`` returned."""
    lines = []
    for name, what in missing.items():
        lines += [f"Section `{name}` not measured: it needs {what} (run `make train` first).", ""]
    return lines


def load_text() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f}"


def vm_hwm_mib() -> float:
    """Peak resident set size of this process, MiB (``VmHWM``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def sync(device: torch.device | str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


# ------------------------------------------------------------------------------ model and data
def build_net(frames: int = 5, seed: int = 0) -> nn.Module:
    """MotionNet (STPN with the temporal kernels it derives for ``frames``, + heads; 7,946,895
    parameters at 5 frames) with random weights and non-trivial BatchNorm statistics, eval."""
    torch.manual_seed(seed)
    net = MotionNet(STPN(num_frames=frames), MotionNetHeads())
    for m in net.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
    return net.eval()


def random_bev(batch: int, size: int, frames: int = 5, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(batch, frames, 13, size, size, generator=gen) < OCCUPANCY).float()


def random_batch(batch: int, size: int, seed: int = 0, pair: bool = True) -> dict:
    """A batch laid out as ARCHITECTURE.md "Batches": random sparse BEV, one-hot classes and
    4 x 4-cell instances on the current frame's non-empty cells, constant-velocity motion;
    with ``pair`` a second clip (another random BEV, same targets, a 0.5 m ego move)."""
    gen = torch.Generator().manual_seed(seed)
    bev = random_bev(batch, size, seed=seed)
    non_empty = bev[:, -1].amax(dim=1).bool()
    cls = torch.multinomial(torch.tensor([0.85, 0.1, 0.03, 0.01, 0.01]), batch * size * size,
                            replacement=True, generator=gen).view(batch, size, size)  # fmt: skip
    cls = cls * non_empty
    cat = nn.functional.one_hot(cls, 5).permute(0, 3, 1, 2).float() * non_empty[:, None]
    hh, ww = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    instance = ((hh // 4) * (size // 4) + ww // 4 + 1).expand(batch, -1, -1) * (cls > 0)
    moving = (cls > 0) & (torch.rand(batch, size, size, generator=gen) < 0.5)
    step = 0.05 * torch.randn(batch, 1, 2, size, size, generator=gen) * moving[:, None, None]
    out = {
        "bev": bev,
        "disp": step.expand(-1, 20, -1, -1, -1).cumsum(dim=1).contiguous(),
        "valid": non_empty[:, None].expand(-1, 20, -1, -1).clone(),
        "cat": cat,
        "non_empty": non_empty,
        "instance": instance.long(),
        "state": moving.long(),
        "sensor_to_global": torch.eye(4, dtype=torch.float64).expand(batch, 4, 4).clone(),
    }
    if pair:
        second = {k: v.clone() for k, v in out.items()}
        second["bev"] = random_bev(batch, size, seed=seed + 1)
        second["sensor_to_global"][:, 0, 3] = 0.5
        out["pair"] = second
    return out


def loss_terms(kind: str, grid: Grid) -> list:
    """The base terms (SPEC section 4), and with ``kind == "all"`` the consistency terms with
    the official weights (None when ``motionnet_pl.losses.consistency`` is absent)."""
    from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss

    terms = [ClassificationLoss(), StateLoss(), MotionLoss()]
    if kind == "all":
        try:
            from motionnet_pl.losses import consistency as c
        except ImportError:
            return None
        terms += [
            c.SpatialConsistencyLoss(weight=15.0, pairs=True),
            c.ForegroundTemporalLoss(weight=2.5),
            c.BackgroundTemporalLoss(weight=0.1, grid=grid),
        ]
    return terms


def to_device(batch: dict, device: torch.device) -> dict:
    return {
        k: (to_device(v, device) if isinstance(v, dict) else v.to(device)) for k, v in batch.items()
    }


def make_train_step(
    terms: list, device: torch.device, bf16: bool, channels_last: bool, compile: bool
) -> Callable[[dict], torch.Tensor]:
    """A training step of ``MotionNetModule`` with the given speed switches (``speed.*`` of the
    config) on a fresh network: forward of both clips when a term needs pairs, the weighted
    loss sum (``compute_losses``), under bf16 autocast as Lightning's ``bf16-mixed`` runs
    ``training_step``; then backward and Adam, as Lightning's automatic optimisation."""
    module = MotionNetModule(
        net=build_net().train(),
        losses=terms,
        optimizer=functools.partial(torch.optim.Adam, lr=1.6e-3),
        channels_last=channels_last,
        compile=compile,
    ).to(device)
    module.train()
    opt = module.configure_optimizers()

    def step(batch: dict) -> torch.Tensor:
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            out = module(batch["bev"])
            if module.needs_pair:
                batch["pair"]["outputs"] = module(batch["pair"]["bev"])
            total, _ = module.compute_losses(out, batch)
        total.backward()
        opt.step()
        return total.detach()

    return step


def round_robin(
    fns: dict[str, Callable[[], object]], rounds: int, device, repeat: int = 1
) -> dict[str, list]:
    """Seconds per call of each function, one call of each per round; with ``repeat`` > 1,
    ``repeat`` calls of each in a row per round and the first of them left untimed (the steady
    state of a process that runs one network, not the first call after another network has
    filled the caches)."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            for call in range(repeat):
                sync(device)
                t0 = time.perf_counter()
                fn()
                sync(device)
                if repeat == 1 or call > 0:
                    times[name].append(time.perf_counter() - t0)
    return times


def median_ms(values: list[float]) -> float:
    return 1000.0 * statistics.median(values)


# --------------------------------------------------------------------------------- sections
def measure_inference(size: int, rounds: int, device: torch.device) -> dict:
    net = build_net().to(device)
    bev = random_bev(1, size).to(device)
    with torch.inference_mode():
        ref = net(bev)
    fns, compile_s, diffs = {}, {}, {}
    for name, cfg in INFER_CONFIGS.items():
        log(f"inference: preparing {name}")
        t0 = time.perf_counter()
        fast = compile_for_inference(net, device=device, **cfg)
        out = fast(bev)
        fast(bev)
        compile_s[name] = time.perf_counter() - t0
        diffs[name] = {k: float((getattr(out, k) - getattr(ref, k)).abs().max()) for k in
                       ("disp", "cls", "state")}  # fmt: skip
        fns[name] = lambda fast=fast: fast(bev)
    log("inference: timing")
    times = round_robin(fns, rounds, device)
    return {"times": times, "compile_s": compile_s, "diffs": diffs, "size": size}


def measure_train(size: int, rounds: int, device: torch.device) -> dict:
    grid = Grid(x_range=(-size / 8, size / 8), y_range=(-size / 8, size / 8))
    result = {}
    for kind in ("base", "all"):
        terms = loss_terms(kind, grid)
        if terms is None:
            result[kind] = None
            continue
        batch = to_device(random_batch(2, size, pair=kind == "all"), device)
        fns, first = {}, {}
        for name, cfg in TRAIN_CONFIGS.items():
            if kind != "all" and name not in TRAIN_BASE:
                continue
            log(f"train ({kind}): preparing {name}")
            step = make_train_step(terms, device, **cfg)
            t0 = time.perf_counter()
            step(batch)
            step(batch)
            first[name] = time.perf_counter() - t0
            fns[name] = lambda step=step, batch=batch: step(batch)
        log(f"train ({kind}): timing")
        result[kind] = {"times": round_robin(fns, rounds, device), "first_s": first}
    return result


def child_run(spec: dict) -> dict:
    """Run in a fresh process: one streaming measurement, or the peak RSS of one inference
    or training configuration (``child_memory``)."""
    if spec["kind"] == "streaming":
        if spec["keep_freed_memory"] and not keep_freed_memory():
            raise RuntimeError("keep_freed_memory: not applied (no glibc mallopt)")
        return measure_streaming(spec["sweeps"], spec["half"])
    return child_memory(spec)


def child_memory(spec: dict) -> dict:
    """Peak RSS of one inference or training configuration (in a fresh process)."""
    device = torch.device("cpu")
    base = vm_hwm_mib()
    if spec["kind"] == "infer":
        net = build_net()
        bev = random_bev(1, spec["size"])
        fast = compile_for_inference(net, **INFER_CONFIGS[spec["config"]])
        before = vm_hwm_mib()
        for _ in range(3):
            fast(bev)
    else:
        size = spec["size"]
        grid = Grid(x_range=(-size / 8, size / 8), y_range=(-size / 8, size / 8))
        terms = loss_terms(spec["terms"], grid)
        batch = random_batch(2, size, pair=spec["terms"] == "all")
        step = make_train_step(terms, device, **TRAIN_CONFIGS[spec["config"]])
        before = vm_hwm_mib()
        for _ in range(3):
            step(batch)
    return {"after_import_mib": base, "before_run_mib": before, "peak_mib": vm_hwm_mib()}


def measure_memory(size: int) -> list[dict]:
    specs = [
        {"kind": "infer", "config": c, "size": size}
        for c in dict.fromkeys(("eager fp32", "bf16 autocast", NO_COMPILE, FAST))
        if c in INFER_CONFIGS
    ]
    specs += [
        {"kind": "train", "config": c, "terms": "all", "size": size}
        for c in ("eager fp32", TRAIN_CL)
    ]
    rows = []
    for spec in specs:
        log(f"memory: {spec}")
        try:
            rows.append({**spec, **run_child(spec)})
        except ChildFailed as err:
            rows.append({**spec, "error": err.stderr.strip().splitlines()[-1:]})
    return rows


class ChildFailed(RuntimeError):
    """A ``--child`` run exited non-zero; ``stderr`` is its error output."""

    def __init__(self, spec: dict, stderr: str):
        super().__init__(f"child {spec} failed:\n{stderr[-3000:]}")
        self.stderr = stderr


def run_child(spec: dict) -> dict:
    """``child_run(spec)`` in a fresh process (this script with ``--child``): its JSON result."""
    proc = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(spec)],
        capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    if proc.returncode != 0:
        raise ChildFailed(spec, proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure_streaming_both(sweeps: int, half: float) -> dict | None:
    """``measure_streaming`` in two fresh processes: glibc's malloc as it is, and after
    ``utils.malloc.keep_freed_memory()`` (what ``motionnet-predict`` does)."""
    if not (WORLD / "splits.json").is_file():
        return None
    out = {}
    for name, keep in (("keep_freed_memory", True), ("glibc default", False)):
        log(f"streaming: {name}")
        spec = {"kind": "streaming", "sweeps": sweeps, "half": half, "keep_freed_memory": keep}
        out[name] = run_child(spec)
    return out


def measure_loader(train_size: int, rounds: int) -> dict | None:
    """Samples/s of the train DataLoader over the cached synthetic clips (the grid of that
    cache) against the training steps at that grid."""
    if not (LOADER_CACHE / "manifest.json").is_file():
        return None
    from motionnet_pl.data.datamodule import MotionNetDataModule

    manifest = json.loads((LOADER_CACHE / "manifest.json").read_text())
    grid = Grid(**manifest["config"]["grid"])
    out = {"grid": grid.H, "loader": {}, "train": {}}
    for workers, pairs in ((0, False), (0, True), (2, True)):
        dm = MotionNetDataModule(
            str(LOADER_CACHE), grid=grid.to_dict(), batch_size=2, num_workers=workers,
            pairs=pairs, progress=False,
        )  # fmt: skip
        dm.setup("fit")
        loader = dm.train_dataloader()
        n, t0 = 0, time.perf_counter()
        for i, batch in enumerate(loader):
            n += batch["bev"].shape[0]
            if i >= 24:
                break
        out["loader"][f"workers={workers}, pairs={pairs}"] = n / (time.perf_counter() - t0)
    batch = random_batch(2, grid.H, pair=True)
    for kind in ("base", "all"):
        terms = loss_terms(kind, grid)
        if terms is None:
            continue
        for name in ("eager fp32", TRAIN_CL):
            step = make_train_step(terms, torch.device("cpu"), **TRAIN_CONFIGS[name])
            step(batch)
            step(batch)
            times = round_robin({name: lambda s=step, b=batch: s(b)}, rounds, "cpu")[name]
            out["train"][f"{name}, {kind} terms"] = 2 / statistics.median(times)
    return out


def latest_checkpoint() -> Path | None:
    """The newest best-by-val checkpoint of a ``make train`` run under ``runs/train``."""
    found = sorted((ROOT / "runs" / "train").glob("*/checkpoints/epoch*.ckpt"),
                   key=lambda p: p.stat().st_mtime)  # fmt: skip
    return found[-1] if found else None


def measure_accuracy(ckpt: Path | None) -> dict | None:
    """The test split of the embedded default (``make train``'s synthetic world, 128 x 128) with
    its trained checkpoint, through the Lightning test loop: the training forward against the
    deployment path (``speed.inference``), metrics and s/clip of each."""
    if ckpt is None or not (LOADER_CACHE / "manifest.json").is_file():
        return None
    import lightning as L
    from hydra.utils import instantiate
    from omegaconf import OmegaConf, open_dict

    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import load_weights
    from motionnet_pl.config.compose import compose_config

    cfg = compose_config("eval", "experiment=default", f"ckpt_path={ckpt}")
    rows = {}
    for name, inference in ACCURACY_CONFIGS.items():
        log(f"accuracy: {name}")
        with open_dict(cfg):
            cfg.speed.inference = OmegaConf.create(inference) if inference else None
        module = build_module(cfg)
        load_weights(module, ckpt)
        trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)  # fmt: skip
        trainer.test(module, datamodule=instantiate(cfg.data), verbose=False)
        rows[name] = dict(module.test_results)
    return {"ckpt": str(ckpt.relative_to(ROOT)), "rows": rows}


def measure_streaming(sweeps: int, half: float) -> dict | None:
    if not (WORLD / "splits.json").is_file():
        return None
    from motionnet_pl.data.nuscenes import NuScenesReader

    reader = NuScenesReader(WORLD)
    scene = reader.scenes[0]
    sds = reader.lidar_sweeps(scene["token"])[: sweeps + 3]
    grid = Grid(x_range=(-half, half), y_range=(-half, half))
    sp = StreamingPredictor(build_net(), grid=grid, fast=INFER_CONFIGS[FAST])
    loads = [(reader.load_points(sd), reader.sensor_to_global(sd)) for sd in sds]
    # Each push followed by one call of the plain fast network on a clip of the same size: the
    # network's own latency at the same moment (this shared host's speed drifts by up to 1.5x).
    bev = random_bev(1, grid.H)
    results, plain, faults = [], [], []
    for p, pose in loads:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        results.append(sp.push(p, pose))
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        t0 = time.perf_counter()
        sp.predict(bev)
        plain.append(time.perf_counter() - t0)
    steady = results[3:]
    stages = (*STAGES, "total")
    return {
        "faults_median": statistics.median(faults[3:]),
        "faults_max": max(faults[3:]),
        "plain_ms": median_ms(plain[3:]),
        "scene": scene["name"],
        "sweeps": len(steady),
        "points": statistics.median(len(p) for p, _ in loads),
        "grid": grid.H,
        "median_ms": {s: median_ms([r.timings[s] for r in steady]) for s in stages},
        "p90_ms": {
            s: 1000 * sorted(r.timings[s] for r in steady)[int(0.9 * (len(steady) - 1))]
            for s in stages
        },
    }


def measure_scaling(sizes, frames, rounds: int, fast_config: str = FAST) -> list[dict]:
    rows = []
    cases = [(s, 5) for s in sizes] + [(sizes[len(sizes) // 2], t) for t in frames if t != 5]
    for size, t in cases:
        log(f"scaling: grid {size}, frames {t}")
        try:
            net = build_net(frames=t)
        except ValueError as err:
            rows.append({"size": size, "frames": t, "error": str(err)})
            continue
        kernels = net.backbone.temporal_kernels
        bev = random_bev(1, size, frames=t)
        eager = compile_for_inference(net, **INFER_CONFIGS["eager fp32"])
        fast = compile_for_inference(net, **INFER_CONFIGS[fast_config])
        eager(bev)
        fast(bev)
        fast(bev)
        fns = {"eager": lambda e=eager, b=bev: e(b), "fast": lambda f=fast, b=bev: f(b)}
        times = round_robin(fns, rounds, "cpu")
        rows.append({
            "size": size, "frames": t, "kernels": kernels,
            "eager_ms": median_ms(times["eager"]), "fast_ms": median_ms(times["fast"]),
            "fast_config": fast_config,
        })  # fmt: skip
    return rows


def measure_gpu(size: int, rounds: int) -> dict | None:
    if not torch.cuda.is_available():
        return None
    device = torch.device("cuda")
    return {
        "name": torch.cuda.get_device_name(0),
        "inference": measure_inference(size, rounds, device),
        "train": measure_train(size, max(rounds // 2, 3), device),
    }


# --------------------------------------------------------------------------------- rendering
def table(headers: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def inference_table(res: dict) -> str:
    ref = median_ms(res["times"]["eager fp32"])
    rows = []
    for name, times in res["times"].items():
        ms = median_ms(times)
        d = res["diffs"][name]
        rows.append([
            name, f"{ms:.1f}", f"{ref / ms:.2f}x", f"{1000 / ms:.1f}",
            f"{d['disp']:.1e} / {d['cls']:.1e} / {d['state']:.1e}", f"{res['compile_s'][name]:.1f}",
        ])  # fmt: skip
    return table(
        ["configuration", "median ms", "speed-up vs eager fp32", "clips/s",
         "max abs diff disp / cls / state", "prepare + 2 calls, s"],
        rows,
    )  # fmt: skip


def train_table(res: dict) -> str:
    parts = []
    for kind, r in res.items():
        if r is None:
            parts.append(f"{kind} terms: motionnet_pl.losses.consistency absent, skipped.")
            continue
        ref = median_ms(r["times"]["eager fp32"])
        rows = [
            [n, f"{median_ms(t):.0f}", f"{ref / median_ms(t):.2f}x",
             f"{2000 / median_ms(t):.2f}", f"{r['first_s'][n]:.1f}"]
            for n, t in r["times"].items()
        ]  # fmt: skip
        parts.append(
            f"Loss terms: **{kind}**\n\n"
            + table(
                ["configuration", "median ms/step", "speed-up", "samples/s", "first 2 steps, s"],
                rows,
            )  # fmt: skip
        )
    return "\n\n".join(parts)


def render(args, results: dict, started: str, load_start: str, skipped: dict) -> str:
    lines = [
        "## Performance: fast inference, training, streaming (scripts/bench_perf.py)",
        "",
        f"Run {started} on `{platform.processor() or platform.machine()}`, "
        f"{os.cpu_count()} CPUs, torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"bf16 native: {torch.ops.mkldnn._is_mkldnn_bf16_supported()}. "
        f"Load average (1/5/15 min) at start {load_start}, at end {load_text()} "
        "(other jobs share this CPU: absolute times are noisy, the ratios are measured "
        "round-robin in one process).",
        "",
    ]
    lines += not_measured_lines(skipped)
    if BF16_LEFT_OUT:
        lines += [f"bf16 rows left out: this CPU ({hardware.cpu_name()}) has no native bf16, "
                  "so the fast path here is fp32 (precision auto, `speed=fast`).", ""]  # fmt: skip
    if "inference" in results:
        r = results["inference"]
        lines += [
            f"### Inference, batch 1, 5 x 13 x {r['size']} x {r['size']}, CPU",
            "",
            f"Median of {len(r['times']['eager fp32'])} rounds. Random weights, random "
            f"occupancy ({OCCUPANCY:.1%} of voxels).",
            "",
            inference_table(r),
            "",
        ]
    if results.get("accuracy"):
        r = results["accuracy"]
        keys = ["err_static_mean", "err_slow_mean", "err_slow_median", "err_fast_mean",
                "err_fast_median", "mca", "oa"]  # fmt: skip
        ref = r["rows"][next(iter(r["rows"]))]
        rows = []
        for name, res in r["rows"].items():
            cells = []
            for k in keys:
                v, v0 = res.get(k, float("nan")), ref.get(k, float("nan"))
                rel = (v - v0) / abs(v0) if v0 else 0.0
                cells.append(f"{v:.4f} ({rel:+.2%})")
            rows.append([name, *cells, f"{1000 * res.get('s_per_clip', float('nan')):.1f}"])
        lines += [
            "### Accuracy of the fast path on the synthetic test split",
            "",
            f"`make train`'s checkpoint `{r['ckpt']}` (128 x 128 grid), the Lightning test "
            "loop over the held-out synthetic scenes with `speed.inference` unset (the "
            "training forward) and set (`compile_for_inference`); in brackets the change "
            "relative to the first row (target for bf16: <= 1 %). Errors in metres, MCA and OA "
            "as fractions.",
            "",
            table(["path", *keys, "ms/clip (B=1)"], rows),
            "",
        ]
    if "memory" in results:
        rows = []
        for m in results["memory"]:
            what = m["config"] + (f" (train, {m['terms']} terms, B=2)" if m["kind"] == "train"
                                  else " (inference, B=1)")  # fmt: skip
            if "error" in m:
                rows.append([what, "error: " + " ".join(m["error"]), "", ""])
            else:
                rows.append([what, f"{m['after_import_mib']:.0f}", f"{m['before_run_mib']:.0f}",
                             f"{m['peak_mib']:.0f}"])  # fmt: skip
        lines += [
            "### Peak memory (fresh process each, VmHWM, MiB; compilation included)",
            "",
            table(["configuration", "after imports", "model built", "peak"], rows),
            "",
        ]
    if "train" in results:
        lines += [
            f"### Training step, batch 2, {args.size} x {args.size}, CPU",
            "",
            "`MotionNetModule` with its speed switches: forward (both clips of a pair when a "
            "term needs it), loss terms, backward, Adam. bf16 autocast = Lightning's "
            "`precision=bf16-mixed` (`speed=bf16`); channels-last and torch.compile = "
            "`speed.channels_last`, `speed.compile`; all three = `speed=fast`.",
            "",
            train_table(results["train"]),
            "",
        ]
    if results.get("loader"):
        r = results["loader"]
        rows = [[k, f"{v:.1f}"] for k, v in r["loader"].items()]
        rows += [[f"training step: {k}", f"{v:.2f}"] for k, v in r["train"].items()]
        lines += [
            f"### DataLoader against the training step, {r['grid']} x {r['grid']} grid, B=2",
            "",
            table(["what", "samples/s"], rows),
            "",
        ]
    if results.get("streaming"):
        both = results["streaming"]
        r = both["keep_freed_memory"]
        rows = [[s, f"{r['median_ms'][s]:.1f}", f"{r['p90_ms'][s]:.1f}"] for s in r["median_ms"]]
        compare_headers = ["malloc", "total median ms", "total p90 ms", "network alone ms",
                           "minor page faults per sweep, median / max"]  # fmt: skip
        compare = [
            [name, f"{v['median_ms']['total']:.1f}", f"{v['p90_ms']['total']:.1f}",
             f"{v['plain_ms']:.1f}", f"{v['faults_median']:.0f} / {v['faults_max']:.0f}"]
            for name, v in both.items()
        ]  # fmt: skip
        lines += [
            f"### Streaming, one sweep in, prediction out ({r['grid']} x {r['grid']}, fast path)",
            "",
            f"`StreamingPredictor` over {r['sweeps']} sweeps of `{r['scene']}` (synthetic world, "
            f"median {r['points']:.0f} points per sweep), after 3 warm-up sweeps, in a fresh "
            "process after `utils.malloc.keep_freed_memory()` (as `motionnet-predict`). Target "
            "50 ms. Stage `model` is the network, jitter suppression and argmax in one compiled "
            "graph (`FastPredictor.postprocessed`); `compensate` only builds the rigid "
            "transforms, `occupancy` moves the points, drops the ego square and voxelises. "
            f"After each push the plain fast network alone took {r['plain_ms']:.1f} ms "
            "(median, same run).",
            "",
            table(["stage", "median ms", "p90 ms"], rows),
            "",
            "The same in a second fresh process with glibc's malloc left as it is (one after "
            "the other, so the host's drift enters the comparison):",
            "",
            table(compare_headers, compare),
            "",
        ]
    if "scaling" in results:
        rows = []
        for r in results["scaling"]:
            if "error" in r:
                rows.append([str(r["size"]), str(r["frames"]), "-", r["error"], "", ""])
                continue
            rows.append([
                str(r["size"]), str(r["frames"]), str(tuple(r["kernels"])),
                f"{r['eager_ms']:.0f}", f"{r['fast_ms']:.0f}",
                f"{r['eager_ms'] / r['fast_ms']:.2f}x",
            ])  # fmt: skip
        lines += [
            "### Scaling, batch 1, CPU",
            "",
            "Temporal kernels: those `STPN(num_frames=n)` derives for n frames. "
            '"fast" here is '
            f"`{results['scaling'][0].get('fast_config', '')}`, compiled for each case.",
            "",
            table(
                ["grid", "frames", "temporal kernels", "eager fp32 ms", "fast ms", "speed-up"], rows
            ),  # fmt: skip
            "",
        ]
    if "gpu" in results:
        r = results["gpu"]
        if r is None:
            lines += ["### GPU", "", "No CUDA device in this run: GPU figures not measured.", ""]
        else:
            lines += [
                f"### GPU: {r['name']}",
                "",
                inference_table(r["inference"]),
                "",
                train_table(r["train"]),
                "",
            ]
    return "\n".join(lines)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="BENCHMARKS_perf.md")
    p.add_argument("--merge", default=None, help="Markdown file whose region to replace")
    p.add_argument("--sections", default=",".join(SECTIONS))
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke check")
    p.add_argument("--rounds", type=int, default=None)
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.size = 32 if args.quick else 256
    args.rounds = args.rounds or (2 if args.quick else 15)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.child:
        print(json.dumps(child_run(json.loads(args.child))))
        return 0
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        raise SystemExit(f"--sections: unknown {sorted(unknown)}, expected some of {SECTIONS}")
    started = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    load_start = load_text()
    cpu = torch.device("cpu")
    results: dict = {}
    if "inference" in sections:
        results["inference"] = measure_inference(args.size, args.rounds, cpu)
    if "accuracy" in sections:
        results["accuracy"] = measure_accuracy(None if args.quick else latest_checkpoint())
    if "train" in sections:
        results["train"] = measure_train(args.size, max(args.rounds // 3, 2), cpu)
    if "loader" in sections:
        results["loader"] = measure_loader(args.size, max(args.rounds // 3, 2))
    if "streaming" in sections:
        sweeps, half = (8, 4.0) if args.quick else (40, 32.0)
        results["streaming"] = measure_streaming_both(sweeps, half)
    if "scaling" in sections:
        sizes = (16, 32, 64) if args.quick else (128, 256, 512)
        results["scaling"] = measure_scaling(sizes, range(2, 8), max(args.rounds // 3, 2))
    if "memory" in sections:
        results["memory"] = measure_memory(args.size)
    if "gpu" in sections:
        results["gpu"] = measure_gpu(args.size, args.rounds * 3)
    needs = {"accuracy": "`make train`'s checkpoint and its cache",
             "loader": f"`make train`'s cache {LOADER_CACHE.relative_to(ROOT)}",
             "streaming": f"the synthetic world {WORLD.relative_to(ROOT)}"}  # fmt: skip
    text = render(args, results, started, load_start,
                  not_measured(sections, results, needs, args.quick))  # fmt: skip
    if args.merge:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_merge import merge_region

        merge_region(args.merge, "bench_perf.py", text)
    else:
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
