"""``motionnet-predict``: stream a nuScenes-format scene through ``StreamingPredictor``.

Every LiDAR sweep of the scene, in time order, is pushed with its pose; the prediction for each
sweep is written to ``<out>/predictions.npz`` (loadable with ``allow_pickle=False``) and every
``--every``-th one drawn into ``<out>/predictions.gif``. Per-stage timings are printed.

    motionnet-predict --root data_cache/synthetic/world --ckpt model.pth --out runs/predict
    motionnet-predict --root data_cache/synthetic/world --random-init --max-sweeps 40 --out /tmp/p

``predictions.npz`` keys (N sweeps, grid H x W):

| key | dtype, shape | meaning |
|---|---|---|
| ``token`` | str [N] | sample_data token of the sweep |
| ``timestamp`` | int64 [N] | microseconds |
| ``cls`` | uint8 [N, H, W] | predicted class (0 background .. 4 others) |
| ``state`` | uint8 [N, H, W] | predicted state (0 static, 1 moving) |
| ``occupied`` | bool [N, H, W] | cells with a point of that sweep |
| ``disp_1s`` | float32 [N, 2, H, W] | jitter-suppressed displacement at 1 s, metres (x, y) |
| ``disp`` | float16 [N, 20, 2, H, W] | all 20 steps, only with ``--all-steps`` |
| ``history_complete`` | bool [N] | False while the ring buffer is filling |
| ``timings`` | float64 [N, S] | seconds per stage, columns named by ``stages`` |
| ``stages`` | str [S] | stage names (``inference.STAGES`` and ``total``) |
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from motionnet_pl.data.grid import Grid
from motionnet_pl.deploy.streaming import STAGES, StreamingPrediction, StreamingPredictor
from motionnet_pl.errors import ArgumentParser, friendly_errors
from motionnet_pl.utils import hardware
from motionnet_pl.utils.malloc import keep_freed_memory


def render_gif(
    frames: list[StreamingPrediction], grid: Grid, path: str | Path, fps: float = 5.0
) -> Path:
    """Draw each prediction (class colours, 1 s motion arrows) as one frame of a GIF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter

    from motionnet_pl.vis.bev import draw_bev

    path = Path(path)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi=80):
        for i, pred in enumerate(frames):
            ax.clear()
            classes = np.where(pred.occupied, pred.cls, -1)
            title = f"sweep {i}  {pred.timings['total'] * 1000:.0f} ms"
            draw_bev(ax, classes, grid, disp=pred.disp[-1], title=title)
            writer.grab_frame()
    plt.close(fig)
    return path


def run_scene(
    predictor: StreamingPredictor,
    reader,
    scene_name: str | None = None,
    max_sweeps: int | None = None,
) -> tuple[list[str], list[StreamingPrediction]]:
    """Push every sweep of the scene (the first scene when ``scene_name`` is None) in time
    order; returns the sample_data tokens and the predictions."""
    scene = reader.scene_by_name(scene_name) if scene_name else reader.scenes[0]
    sweeps = reader.lidar_sweeps(scene["token"])[:max_sweeps]
    predictor.reset()
    tokens, preds = [], []
    for sd in sweeps:
        preds.append(
            predictor.push(reader.load_points(sd), reader.sensor_to_global(sd), sd["timestamp"])
        )
        tokens.append(sd["token"])
    return tokens, preds


def save_predictions(
    path: str | Path, tokens: list[str], preds: list[StreamingPrediction], all_steps: bool = False
) -> Path:
    """Write ``predictions.npz`` (module docstring), compressed."""
    stages = (*STAGES, "total")
    arrays = {
        "token": np.array(tokens, dtype=str),
        "timestamp": np.array([p.timestamp for p in preds], dtype=np.int64),
        "cls": np.stack([p.cls for p in preds]).astype(np.uint8),
        "state": np.stack([p.state for p in preds]).astype(np.uint8),
        "occupied": np.stack([p.occupied for p in preds]),
        "disp_1s": np.stack([p.disp[-1] for p in preds]).astype(np.float32),
        "history_complete": np.array([p.history_complete for p in preds], dtype=bool),
        "timings": np.array([[p.timings[s] for s in stages] for p in preds], dtype=np.float64),
        "stages": np.array(stages, dtype=str),
    }
    if all_steps:
        arrays["disp"] = np.stack([p.disp for p in preds]).astype(np.float16)
    path = Path(path)
    np.savez_compressed(path, **arrays)
    return path


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="motionnet-predict", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="nuScenes-format dataset root")
    p.add_argument("--version", default=None, help="v1.0-* folder (default: auto)")
    p.add_argument("--scene", default=None, help="scene name (default: the first scene)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ckpt", help="checkpoint: the authors' .pth or our Lightning .ckpt")
    src.add_argument("--random-init", action="store_true", help="random weights (a smoke test)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--max-sweeps", type=int, default=None)
    p.add_argument(
        "--half-extent",
        type=float,
        default=None,
        help="crop half side, metres (default: the checkpoint's grid, else ClipSettings')",
    )
    p.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16", "int8"),
        default="auto",
        help="auto (default): bf16 where the CPU or GPU has native bf16, else fp32",
    )
    p.add_argument(
        "--calibration-cache",
        default=None,
        help="int8: a preprocessed cache of the model's grid whose train clips calibrate it",
    )
    p.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    p.add_argument("--every", type=int, default=1, help="draw every n-th sweep into the GIF")
    p.add_argument("--fps", type=float, default=5.0)
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--all-steps", action="store_true", help="also save all 20 steps (float16)")
    p.add_argument(
        "--release-memory",
        action="store_true",
        help="leave glibc malloc as it is (default: keep freed memory, utils.malloc)",
    )
    return p


def calibration_settings(cache_dir: str | None, settings) -> dict:
    """``compile_for_inference`` arguments of ``--precision int8``: clips spread over the train
    split of ``cache_dir`` and the input shape they must have (the model's grid and frames)."""
    from motionnet_pl.data.dataset import calibration_clips
    from motionnet_pl.deploy.quantize import CALIBRATION_CLIPS, Int8Error

    if not cache_dir:
        raise Int8Error(
            "--precision int8 needs --calibration-cache DIR: a preprocessed cache of the "
            "model's grid whose train clips calibrate it (or use --precision auto)"
        )
    grid = settings.grid
    return {
        "calibration": calibration_clips(cache_dir, CALIBRATION_CLIPS),
        "input_shape": (settings.num_frames, grid.Z, grid.H, grid.W),
    }


@friendly_errors
def main(argv: list[str] | None = None) -> int:
    from motionnet_pl.checkpoints.loader import CheckpointError, load_network
    from motionnet_pl.data.nuscenes import NuScenesReader

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.every < 1:
        parser.error(f"--every must be >= 1, got {args.every}")
    loaded = load_network(None if args.random_init else args.ckpt)
    net = loaded.net
    # The frame settings and jitter suppression the network was trained with (its checkpoint's
    # config; an older checkpoint without one: the defaults, and the backbone's frame count).
    overrides = {} if (loaded.config or {}).get("data") else {"num_frames": net.backbone.num_frames}
    if args.half_extent is not None:
        half = float(args.half_extent)
        carried = loaded.clip_settings().grid
        if (loaded.config or {}).get("data") and (carried.x_range, carried.y_range) != (
            (-half, half),
            (-half, half),
        ):
            raise CheckpointError(
                f"--half-extent {half:g}: the checkpoint {args.ckpt} was trained on the crop "
                f"x {list(carried.x_range)} y {list(carried.y_range)} m; leave it out to "
                "predict on its grid"
            )
        overrides["grid"] = dataclasses.replace(
            carried, x_range=(-half, half), y_range=(-half, half)
        )
    settings = loaded.clip_settings(**overrides)
    grid = settings.grid
    if not args.release_memory:
        # The same buffers every sweep: keep them instead of page-faulting them in again.
        keep_freed_memory()
    fast = {"precision": args.precision, "compile": not args.no_compile}
    if args.precision == "int8":
        fast.update(calibration_settings(args.calibration_cache, settings))
    predictor = StreamingPredictor(net, settings, postprocess=loaded.jitter(), fast=fast)
    chosen = getattr(getattr(predictor.predict, "settings", None), "precision", args.precision)
    why = f" (auto on {hardware.cpu_name()})" if args.precision == "auto" else ""
    print(f"inference: precision {chosen}{why}, {'eager' if args.no_compile else 'compiled'}")
    reader = NuScenesReader(args.root, args.version)
    tokens, preds = run_scene(predictor, reader, args.scene, args.max_sweeps)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    npz = save_predictions(out / "predictions.npz", tokens, preds, args.all_steps)
    print(f"wrote {npz} ({len(preds)} sweeps)")
    if not args.no_video:
        gif = render_gif(preds[:: args.every], grid, out / "predictions.gif", args.fps)
        print(f"wrote {gif}")
    # The first sweeps include compilation; the median over the rest is the steady state.
    steady = preds[min(3, len(preds) - 1) :]
    medians = {s: float(np.median([p.timings[s] for p in steady])) for s in (*STAGES, "total")}
    print("median ms per sweep: " + ", ".join(f"{k} {v * 1000:.1f}" for k, v in medians.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
