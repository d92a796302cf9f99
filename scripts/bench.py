"""Benchmarks of motionnet-pl on this machine, written as Markdown (``make bench``).

Sections (``--sections``, all by default):

- ``synth``: wall time of one synthetic scene (``generate_dataset``, one worker, one core).
- ``preprocess``: seconds per clip by phase and per train pair (``ClipBuilder``), the whole
  scene through ``preprocess``, peak memory, cache bytes per clip, and the extrapolation to the
  17,065 train pairs of nuScenes against the authors' figure.
- ``model``: parameter count, eager fp32 CPU inference latency (batch 1) and training
  throughput (forward + base losses + backward + Adam step) on random, realistically sparse
  batches.

``--train-log PATH`` adds the lead's ``make train`` record verbatim; ``--quick`` shrinks every
size for a smoke check (3 s scene, 64 x 64 grid, one repeat).

The data sections run in fresh child processes pinned to one core with one BLAS/OpenMP thread,
so that their time is single-core and their peak RSS (``VmHWM``) is theirs alone. For the same
reason torch is imported only inside the model functions: a child never loads it.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib.metadata
import multiprocessing as mp
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from motionnet_pl.data import cache
from motionnet_pl.data.classes import NUM_CLASSES
from motionnet_pl.data.clips import (
    ClipBuilder,
    ClipSettings,
    clip_id,
    clip_indices,
    scene_instance_ids,
)
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import NuScenesReader
from motionnet_pl.data.preprocess import preprocess
from motionnet_pl.data.synth import generate_dataset
from motionnet_pl.data.synth.writer import scene_name

REPO = Path(__file__).resolve().parents[1]
EXPERIMENT_CONFIG = REPO / "conf" / "experiment" / "default.yaml"
SECTIONS = ("synth", "preprocess", "model")

# Reference figures (SPEC sections 2, 3 and 5; the authors' release for the preprocessing time).
AUTHORS_TRAIN_PAIRS = 17_065
AUTHORS_TRAIN_HOURS = 26.0
PAPER_PARAMETERS = 7_946_895
PAPER_INFERENCE_S = 0.019
HISTORY_TRAIN = 30  # sweeps back, including the current one, that a train clip needs
OFFICIAL_LR = 0.0016  # Adam; its value does not change the timing

# Targets of this platform.
SYNTH_TARGET_S = 60.0
OCC_TARGETS_TARGET_S = 0.1
PAIR_TARGET_S = 0.5

# Random batches: share of occupied voxels in a nuScenes sweep (SPEC section 7) and a rough
# class mix of non-empty cells; only the sizes of the masks matter for the timing.
BEV_OCCUPANCY = 0.008
CLASS_MIX = (0.9, 0.07, 0.02, 0.005, 0.005)
MOVING_SHARE = 0.5
FRAMES = 5
FUTURE_STEPS = 20

PHASES = {
    "read_sweeps": "reading sweeps",
    "boxes": "boxes",
    "occupancy": "occupancy",
    "targets": "targets",
    "write": "writing",
}
_ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


def log(message: str) -> None:
    print(f"bench: {message}", file=sys.stderr, flush=True)


# --- plan ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelCase:
    """One model measurement: a label, the grid (H x W x Z) and the training batch size."""

    label: str
    grid: Grid
    train_batch: int


@dataclass(frozen=True)
class Plan:
    """Sizes of one run: scene length (s), data grid, model cases, timed repeats, warm-ups and
    the number of train pairs timed by phase (None = all of the scene)."""

    quick: bool
    scene_s: float
    data_grid: Grid
    model_cases: tuple[ModelCase, ...]
    repeats: int
    warmup: int
    max_pairs: int | None


def square_grid(half_m: float) -> Grid:
    """The default voxel size on a crop of [-half_m, half_m] in x and y."""
    return Grid(x_range=(-half_m, half_m), y_range=(-half_m, half_m))


def experiment_case() -> ModelCase:
    """Grid and batch size of ``conf/experiment/default.yaml`` (the ``make train`` job)."""
    from omegaconf import OmegaConf

    data = OmegaConf.load(EXPERIMENT_CONFIG).get("data")
    try:
        grid = Grid(x_range=tuple(data.grid.x_range), y_range=tuple(data.grid.y_range))
        batch = int(data.batch_size)
    except (AttributeError, TypeError) as e:
        raise SystemExit(
            f"{EXPERIMENT_CONFIG}: expected data.grid.x_range, data.grid.y_range and "
            f"data.batch_size ({e})"
        ) from None
    return ModelCase(f"default experiment {grid.H}x{grid.W}", grid, batch)


def make_plan(quick: bool, repeats: int | None) -> Plan:
    if quick:
        grid = square_grid(8.0)
        cases = (ModelCase(f"quick {grid.H}x{grid.W}", grid, 2),)
        return Plan(True, 3.0, grid, cases, repeats or 1, 2, 1)
    full = ModelCase("full 256x256", Grid(), 2)
    return Plan(False, 20.0, Grid(), (full, experiment_case()), repeats or 5, 2, None)


# --- machine ------------------------------------------------------------------------------------


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo, else lscpu, else the platform string."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def memory_total_gib() -> float | None:
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 2**20
    return None


def git_commit() -> str:
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        cmd = ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"]
        return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip()
    return "unknown"


def machine_rows(plan: Plan) -> list[list[str]]:
    import torch

    mem = memory_total_gib()
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg())
    return [
        ["date", datetime.datetime.now().astimezone().isoformat(timespec="seconds")],
        ["CPU", cpu_model()],
        ["cores (logical, usable)", f"{os.cpu_count()}, {len(os.sched_getaffinity(0))}"],
        ["memory", "unknown" if mem is None else f"{mem:.1f} GiB"],
        ["load average at start (1 / 5 / 15 min)", load],
        ["Python", platform.python_version()],
        ["numpy", importlib.metadata.version("numpy")],
        ["torch", f"{torch.__version__} ({count(torch.get_num_threads(), 'intra-op thread')})"],
        ["commit", git_commit()],
        ["mode", "quick (smoke sizes)" if plan.quick else "full"],
    ]


# --- single-core child processes ----------------------------------------------------------------


@contextlib.contextmanager
def _environ(values: dict[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _status_mib(field: str) -> float:
    """A ``kB`` field of /proc/self/status (``VmRSS``, ``VmHWM``), MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"/proc/self/status has no field {field!r}")


def _pinned_call(fn: Callable[..., dict], args: tuple) -> dict:
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    base = _status_mib("VmRSS")
    result = fn(*args)
    # VmHWM, the peak RSS of this process's own memory: getrusage's ru_maxrss would also carry
    # the RSS of the parent at the fork that precedes the spawn's exec (Linux keeps it).
    peak = _status_mib("VmHWM")
    return {**result, "cpu": cpu, "rss_base_mib": base, "rss_peak_mib": peak}


def run_pinned(fn: Callable[..., dict], *args) -> dict:
    """``fn(*args)`` in a fresh process on one core with one thread; the result dict gains
    ``cpu``, ``rss_base_mib`` (RSS after imports, before the call) and ``rss_peak_mib`` (peak
    RSS of the process)."""
    with _environ(_ONE_THREAD), ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(_pinned_call, fn, args).result()


# --- data measurements (run in the children) ----------------------------------------------------


def synth_scene(root: str, duration_s: float) -> dict:
    """Generate one scene into ``root``; ``generate_dataset``'s summary (``seconds`` = wall)."""
    return generate_dataset(
        root, num_scenes=1, seed=0, duration_s=duration_s, workers=1, progress=False
    )


def clip_phases(root: str, name: str, grid: Grid, out: str, max_pairs: int | None) -> dict:
    """Build and write the train pairs of scene ``name`` clip by clip; seconds per phase."""
    reader = NuScenesReader(root)
    scene = reader.scene_by_name(name)
    settings = ClipSettings(grid, num_frames=FRAMES, future_steps=FUTURE_STEPS)
    sweeps = reader.lidar_sweeps(scene["token"])
    ids = scene_instance_ids(reader, scene)
    starts = clip_indices(sweeps, HISTORY_TRAIN, settings.future_steps, 1, pair=True)
    starts = starts[:max_pairs]
    if not starts:
        raise SystemExit(f"scene {name}: {len(sweeps)} sweeps, too short for one train pair")
    builder = ClipBuilder(reader, settings)
    write_s, points, occupied, cells = 0.0, [], [], []
    for s in starts:
        for m in (s, s + 1):
            clip = builder.build(sweeps, m, ids)
            t0 = time.perf_counter()
            cache.write_clip(cache.clip_path(out, "train", clip_id(name, m)), clip)
            write_s += time.perf_counter() - t0
            points.append(len(reader.load_points(sweeps[m])))
            occupied.append(clip["occ"].size)
            cells.append(clip["cells"].size)
    return {
        "pairs": len(starts),
        "clips": 2 * len(starts),
        "phase_s": {**builder.timings, "write": write_s},
        "points_per_sweep": statistics.mean(points),
        "occupied_per_clip": statistics.mean(occupied),
        "cells_per_clip": statistics.mean(cells),
    }


def scene_preprocess(root: str, name: str, grid: Grid, out: str) -> dict:
    """``preprocess`` of scene ``name`` as the train split, one worker; wall time, counts and
    bytes of the clip files."""
    t0 = time.perf_counter()
    manifest = preprocess(
        root,
        out,
        grid=grid,
        num_frames=FRAMES,
        future_steps=FUTURE_STEPS,
        splits={"train": [name]},
        workers=1,
        progress=False,
        history_train=HISTORY_TRAIN,
        on_error="raise",
    )
    seconds = time.perf_counter() - t0
    files = list(Path(out).rglob("*.npz"))
    return {
        "seconds": seconds,
        "pairs": manifest["counts"]["train"]["pairs"],
        "clip_files": len(files),
        "cache_bytes": sum(f.stat().st_size for f in files),
    }


def measure_data(plan: Plan, tmp: Path, with_preprocess: bool) -> dict:
    """The synth scene, then (on it, if asked) the per-phase and whole-scene preprocessing."""
    root, name = str(tmp / "world"), scene_name(0)
    log(f"synth: one {plan.scene_s:g} s scene on one core")
    synth = run_pinned(synth_scene, root, plan.scene_s)
    log(f"synth: {synth['seconds']:.1f} s")
    if not with_preprocess:
        return {"synth": synth}
    log("preprocess: clips by phase")
    phases = run_pinned(
        clip_phases, root, name, plan.data_grid, str(tmp / "phases"), plan.max_pairs
    )
    log(f"preprocess: {count(phases['pairs'], 'pair')} timed by phase; whole scene")
    scene = run_pinned(scene_preprocess, root, name, plan.data_grid, str(tmp / "cache"))
    log(f"preprocess: whole scene {scene['seconds']:.1f} s")
    return {"synth": synth, "phases": phases, "scene": scene}


# --- model measurements (this process, all its threads) -----------------------------------------


def time_repeats(fn: Callable[[], object], warmup: int, repeats: int) -> list[float]:
    """Wall seconds of ``repeats`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def build_model(grid: Grid):
    """The paper's MotionNet (STPN + heads), fp32, seeded."""
    import torch

    from motionnet_pl.models.backbones.stpn import STPN
    from motionnet_pl.models.heads import MotionNetHeads
    from motionnet_pl.models.motionnet import MotionNet

    torch.manual_seed(0)
    return MotionNet(
        STPN(in_channels=grid.Z, num_frames=FRAMES), MotionNetHeads(in_channels=32)
    ).float()


def random_bev(batch: int, grid: Grid, gen):
    """Binary ``bev [B, T, Z, H, W]`` float32 with the occupancy of a nuScenes sweep."""
    import torch

    shape = (batch, FRAMES, grid.Z, grid.H, grid.W)
    return (torch.rand(shape, generator=gen) < BEV_OCCUPANCY).float()


def random_batch(batch: int, grid: Grid, gen) -> dict:
    """A batch with the layout of ARCHITECTURE.md "Batches" (single clips): random BEV, one-hot
    classes on the current frame's non-empty cells, constant-velocity motion of moving cells."""
    import torch

    h, w = grid.H, grid.W
    bev = random_bev(batch, grid, gen)
    non_empty = bev[:, -1].amax(dim=1).bool()
    mix = torch.tensor(CLASS_MIX)
    cls = torch.multinomial(mix, batch * h * w, replacement=True, generator=gen)
    cls = cls.view(batch, h, w) * non_empty
    cat = torch.nn.functional.one_hot(cls, NUM_CLASSES).permute(0, 3, 1, 2).float()
    cat = cat * non_empty[:, None]
    moving = (cls > 0) & (torch.rand(batch, h, w, generator=gen) < MOVING_SHARE)
    step = 0.05 * torch.randn(batch, 1, 2, h, w, generator=gen) * moving[:, None, None]
    return {
        "bev": bev,
        "disp": step.expand(-1, FUTURE_STEPS, -1, -1, -1).cumsum(dim=1),
        "valid": non_empty[:, None].expand(-1, FUTURE_STEPS, -1, -1).clone(),
        "cat": cat,
        "non_empty": non_empty,
        "instance": torch.zeros(batch, h, w, dtype=torch.int64),
        "state": moving.long(),
        "sensor_to_global": torch.eye(4, dtype=torch.float64).expand(batch, 4, 4).clone(),
        "clip_id": [f"random_{i:04d}" for i in range(batch)],
    }


def inference_times(model, grid: Grid, plan: Plan) -> list[float]:
    """Seconds per forward pass, batch 1, eval mode, ``torch.inference_mode``."""
    import torch

    bev = random_bev(1, grid, torch.Generator().manual_seed(1))
    model.eval()
    with torch.inference_mode():
        return time_repeats(lambda: model(bev), plan.warmup, plan.repeats)


def train_step_times(model, grid: Grid, batch_size: int, plan: Plan) -> list[float]:
    """Seconds per training step: forward, base losses, backward, Adam step."""
    import torch

    from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss

    batch = random_batch(batch_size, grid, torch.Generator().manual_seed(2))
    terms = (ClassificationLoss(), StateLoss(), MotionLoss())
    optimizer = torch.optim.Adam(model.parameters(), lr=OFFICIAL_LR)
    model.train()

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        outputs = model(batch["bev"])
        loss = sum(term.weight * term(outputs, batch) for term in terms)
        loss.backward()
        optimizer.step()

    return time_repeats(step, plan.warmup, plan.repeats)


def measure_model(plan: Plan) -> dict:
    """Parameter count, then inference and training times of every model case."""
    cases, params = [], 0
    for case in plan.model_cases:
        model = build_model(case.grid)
        params = sum(p.numel() for p in model.parameters())
        log(f"model: {case.label}: inference x{plan.repeats}")
        infer = inference_times(model, case.grid, plan)
        log(f"model: {case.label}: training batch {case.train_batch} x{plan.repeats}")
        train = train_step_times(model, case.grid, case.train_batch, plan)
        cases.append({"case": case, "infer_s": infer, "train_s": train})
    return {"parameters": params, "cases": cases}


# --- Markdown -----------------------------------------------------------------------------------


def num(x: float) -> str:
    """3 significant digits, thousands separators from 1,000 on."""
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def verdict(value: float, limit: float) -> str:
    return "yes" if value <= limit else "no"


def table(headers: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def rss_text(run: dict) -> str:
    peak, base = run["rss_peak_mib"], run["rss_base_mib"]
    return f"{num(peak)} MiB (after imports {num(base)} MiB, +{num(peak - base)} MiB)"


def grid_text(grid: Grid) -> str:
    return f"{grid.H}x{grid.W}x{grid.Z} (crop +-{grid.x_range[1]:g} m)"


def synth_section(data: dict, plan: Plan) -> str:
    s = data["synth"]
    rows = [
        target_row(f"one {plan.scene_s:g} s scene", s["seconds"], SYNTH_TARGET_S),
        ["per sweep", f"{num(s['seconds'] / s['sweeps'])} s", "", ""],
    ]
    return (
        "## Synthetic scene generation\n\n"
        f"`generate_dataset(num_scenes=1, seed=0, duration_s={plan.scene_s:g}, workers=1)`, one "
        f"core (CPU {s['cpu']}): {s['sweeps']} sweeps, {s['samples']} keyframes, "
        f"{s['annotations']} annotations of {s['instances']} instances.\n\n"
        + table(["what", "measured", "target", "verdict"], rows)
        + f"\nPeak RSS: {rss_text(s)}.\n"
    )


def target_row(what: str, seconds: float, limit: float) -> list[str]:
    return [what, f"{num(seconds)} s", f"<= {limit:g} s", verdict(seconds, limit)]


def extrapolation_row(basis: str, seconds_per_pair: float) -> list[str]:
    """Hours for the nuScenes train split at ``seconds_per_pair``, against the authors'."""
    hours = seconds_per_pair * AUTHORS_TRAIN_PAIRS / 3600
    return [
        f"train split, {AUTHORS_TRAIN_PAIRS:,} pairs x {basis} s per pair",
        f"{num(hours)} h",
        f"authors ~{AUTHORS_TRAIN_HOURS:g} h",
        f"speed-up {num(AUTHORS_TRAIN_HOURS / hours)}x",
    ]


def preprocess_section(data: dict, plan: Plan) -> str:
    ph, sc = data["phases"], data["scene"]
    clip_s = {k: v / ph["clips"] for k, v in ph["phase_s"].items()}
    pair_s = {k: v / ph["pairs"] for k, v in ph["phase_s"].items()}
    pair_total = sum(pair_s.values())
    phase_rows = [
        [label, num(clip_s[k]), num(pair_s[k]), f"{100 * pair_s[k] / pair_total:.0f} %"]
        for k, label in PHASES.items()
    ]
    phase_rows.append(["total", num(pair_total / 2), num(pair_total), "100 %"])
    scene_pair_s = sc["seconds"] / max(sc["pairs"], 1)
    scene_what = f"{count(sc['pairs'], 'pair')}, {count(sc['clip_files'], 'clip file')}"
    kib_per_clip = sc["cache_bytes"] / max(sc["clip_files"], 1) / 1024
    rows = [
        target_row(
            "occupancy + targets, per clip",
            clip_s["occupancy"] + clip_s["targets"],
            OCC_TARGETS_TARGET_S,
        ),
        target_row("train pair, reading to writing", pair_total, PAIR_TARGET_S),
        [f"whole scene, `preprocess` ({scene_what})", f"{num(sc['seconds'])} s", "", ""],
        ["whole scene, per train pair", f"{num(scene_pair_s)} s", "", ""],
        extrapolation_row("whole-scene", scene_pair_s),
        extrapolation_row("by-phase", pair_total),
        ["cache bytes per clip", f"{num(kib_per_clip)} KiB", "", ""],
        ["peak RSS, pairs by phase", rss_text(ph), "", ""],
        ["peak RSS, whole scene", rss_text(sc), "", ""],
    ]
    return (
        "## Preprocessing\n\n"
        f"Grid {grid_text(plan.data_grid)}, {FRAMES} frames, {FUTURE_STEPS} future steps, one "
        f"worker on one core, on the scene above. By phase: {count(ph['pairs'], 'train pair')} "
        f"({count(ph['clips'], 'clip')}) built one by one with `ClipBuilder`, "
        f"{num(ph['points_per_sweep'])} points per current sweep, "
        f"{num(ph['occupied_per_clip'])} occupied voxels ({FRAMES} frames) and "
        f"{num(ph['cells_per_clip'])} non-empty cells per clip; the second clip of a pair reuses "
        "20 of its 21 box steps, as in `preprocess`.\n\n"
        + table(["phase", "s per clip", "s per train pair", "share"], phase_rows)
        + "\n"
        + table(["what", "measured", "target / reference", "verdict"], rows)
    )


def model_section(result: dict, plan: Plan) -> str:
    params = result["parameters"]
    infer_rows, train_rows = [], []
    for c in result["cases"]:
        case, infer, train = c["case"], c["infer_s"], c["train_s"]
        med = statistics.median(infer)
        infer_rows.append(
            [case.label, f"1x{FRAMES}x{case.grid.Z}x{case.grid.H}x{case.grid.W}", num(med),
             num(min(infer)), num(1 / med), f"{num(med / PAPER_INFERENCE_S)}x"]
        )  # fmt: skip
        step = statistics.median(train)
        train_rows.append(
            [case.label, str(case.train_batch), num(step), num(min(train)),
             num(case.train_batch / step)]
        )  # fmt: skip
    runs = f"median of {count(plan.repeats, 'run')} after {count(plan.warmup, 'warm-up')}"
    return (
        "## Model\n\n"
        "`MotionNet(STPN(in_channels=13, num_frames=5), MotionNetHeads(in_channels=32))`, eager "
        f"fp32 on the CPU (threads: see Machine): {params:,} parameters (SPEC: "
        f"{PAPER_PARAMETERS:,}, {'match' if params == PAPER_PARAMETERS else 'MISMATCH'}).\n\n"
        f"Inference, batch 1, `model.eval()`, `torch.inference_mode()`, {runs}; the paper's "
        f"{PAPER_INFERENCE_S} s per clip is on a GPU.\n\n"
        + table(["case", "input", "median s", "min s", "clips/s", "time / paper's"], infer_rows)
        + f"\nTraining: forward, `ClassificationLoss + StateLoss + MotionLoss`, backward, Adam "
        f"step, on random batches ({BEV_OCCUPANCY:.1%} of voxels occupied), {runs}.\n\n"
        + table(["case", "batch", "median s per step", "min s", "clips/s"], train_rows)
    )


def fenced(text: str) -> str:
    """``text`` in a code fence longer than any backtick run inside it, so it stays verbatim."""
    longest = max((len(run) for run in re.findall(r"`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}text\n{text.rstrip()}\n{fence}\n"


def train_log_section(path: Path) -> str:
    return f"## make train\n\nFrom `{path}`, verbatim:\n\n" + fenced(path.read_text())


def render(plan: Plan, machine: list[list[str]], parts: list[str]) -> str:
    head = (
        "# Benchmarks\n\n"
        "Written by `scripts/bench.py` (`make bench`). Wall-clock seconds on this machine; other "
        "jobs running at the same time slow them down (see the load average).\n\n"
        "## Machine\n\n" + table(["what", "value"], machine)
    )
    return "\n".join([head, *parts])


# --- CLI ----------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, help="Markdown file to write (default: stdout)")
    p.add_argument(
        "--merge", type=Path, help="Markdown file whose `bench.py` region to replace (make bench)"
    )
    p.add_argument("--quick", action="store_true", help="smoke sizes: 3 s scene, 64x64, 1 repeat")
    p.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)} (default: all)",
    )
    p.add_argument("--repeats", type=int, help="timed model runs (default 5; quick 1)")
    p.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's)")
    p.add_argument("--train-log", type=Path, help="file with the `make train` record to include")
    args = p.parse_args(argv)
    args.sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = sorted(set(args.sections) - set(SECTIONS))
    if unknown or not args.sections:
        p.error(f"--sections: unknown {unknown or 'empty list'}; expected a subset of {SECTIONS}")
    if args.repeats is not None and args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.threads is not None and args.threads < 1:
        p.error(f"--threads must be >= 1, got {args.threads}")
    if args.train_log is not None and not args.train_log.is_file():
        p.error(f"--train-log: no such file {args.train_log}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    plan = make_plan(args.quick, args.repeats)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    machine = machine_rows(plan)
    parts = []
    if {"synth", "preprocess"} & set(args.sections):
        with tempfile.TemporaryDirectory(prefix="motionnet-bench-") as tmp:
            data = measure_data(plan, Path(tmp), "preprocess" in args.sections)
        if "synth" in args.sections:
            parts.append(synth_section(data, plan))
        if "preprocess" in args.sections:
            parts.append(preprocess_section(data, plan))
    if "model" in args.sections:
        parts.append(model_section(measure_model(plan), plan))
    if args.train_log is not None:
        parts.append(train_log_section(args.train_log))
    text = render(plan, machine, parts)
    if args.merge is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_merge import merge_region

        merge_region(args.merge, "bench.py", text)
        log(f"merged into {args.merge}")
    elif args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
        log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
