"""`motionnet-vis`: BEV pictures and GIFs of a scene, from a cache and optionally a checkpoint."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import matplotlib.pyplot as plt  # noqa: E402

from motionnet_pl.data.grid import Grid  # noqa: E402
from motionnet_pl.errors import ArgumentParser, friendly_errors  # noqa: E402
from motionnet_pl.vis.bev import batch_panels, class_map, draw_bev


# --------------------------------------------------------------------------- scene animations
def _load_net(ckpt: str | None, grid: Grid, num_frames: int, cache_dir: str | Path):
    """``bev -> (cls logits, jitter-suppressed absolute displacement)`` with the network of
    ``ckpt`` and the jitter suppression it carries (``checkpoints.load_network``), or None.
    A checkpoint of another grid or frame count than the cache's is refused in one line."""
    if ckpt is None:
        return None
    import torch

    from motionnet_pl.checkpoints.loader import load_network
    from motionnet_pl.models.postprocess import suppress_jitter

    loaded = load_network(ckpt)
    loaded.check_input(grid, num_frames, f"the cache {cache_dir}")
    jitter = loaded.jitter().as_kwargs()

    def predict(bev: torch.Tensor):
        with torch.no_grad():
            out = loaded.net(bev)
        return out.cls, suppress_jitter(out.absolute_disp(), out.cls, out.state, **jitter)

    return predict


def animate_scene(
    cache_dir: str | Path,
    out: str | Path,
    split: str = "test",
    scene: str | None = None,
    ckpt: str | None = None,
    fps: float = 2.0,
    limit: int | None = None,
    dpi: int = 80,
) -> Path:
    """A GIF (``.gif``) or MP4 (``.mp4``, needs ffmpeg) over the clips of one cached scene.

    Frames are ``bev_pair_figure`` pictures (ground truth, and the prediction of ``ckpt`` when
    given) in clip order. ``scene`` None: the first scene of the split.
    """
    from matplotlib import animation

    from motionnet_pl.data.cache_index import load_cache
    from motionnet_pl.data.dataset import ClipDataset, collate

    out = Path(out)
    if out.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--out {out}: expected a .gif or .mp4 file name")
    if out.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise RuntimeError(f"--out {out}: MP4 needs ffmpeg on PATH; write a .gif instead")
    manifest = load_cache(cache_dir)
    grid = Grid(**manifest["config"]["grid"])
    if split not in manifest["splits"]:
        raise ValueError(f"{cache_dir}: no split {split!r}; have {sorted(manifest['splits'])}")
    dataset = ClipDataset(cache_dir, split, manifest=manifest)
    clips = list(manifest["splits"][split]["clips"])
    scenes = sorted({c.rsplit("_", 1)[0] for c in clips})
    scene = scene or (scenes[0] if scenes else None)
    indices = [i for i, c in enumerate(clips) if c.rsplit("_", 1)[0] == scene]
    if not indices:
        raise ValueError(f"{cache_dir}: no clips of scene {scene!r} in {split}; have {scenes}")
    indices = indices[:limit] if limit else indices
    predict = _load_net(ckpt, grid, int(manifest["config"]["num_frames"]), cache_dir)

    fig = plt.figure(figsize=(8.0 if predict else 4.0, 4.0), dpi=dpi)
    writer = (
        animation.PillowWriter(fps=fps) if out.suffix == ".gif" else animation.FFMpegWriter(fps=fps)
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    with writer.saving(fig, str(out), dpi):
        for i in indices:
            batch = collate([dataset[i]])
            pred_cls = pred_disp = None
            if predict is not None:
                pred_cls, pred_disp = predict(batch["bev"])
            gt, pred = batch_panels(batch, 0, pred_cls, pred_disp)
            fig.clear()
            panels = 1 if pred is None else 2
            axes = [fig.add_axes([k / panels, 0.0, 1.0 / panels, 0.9]) for k in range(panels)]
            draw_bev(axes[0], class_map(gt["cat"], gt["non_empty"]), grid, gt["disp"], "truth")
            if pred is not None:
                classes = class_map(pred["cls"], gt["non_empty"])
                draw_bev(axes[1], classes, grid, pred["disp"], "prediction")
            fig.suptitle(batch["clip_id"][0], fontsize=9)
            writer.grab_frame()
    plt.close(fig)
    return out


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="motionnet-vis", description=main.__doc__)
    p.add_argument("--cache", required=True, help="a clip cache folder (motionnet-data preprocess)")
    p.add_argument("--out", required=True, help="output .gif (or .mp4 when ffmpeg exists)")
    p.add_argument("--split", default="test")
    p.add_argument("--scene", default=None, help="scene name (default: the split's first)")
    p.add_argument("--ckpt", default=None, help="a Lightning or official checkpoint to predict")
    p.add_argument("--fps", type=float, default=2.0)
    p.add_argument("--limit", type=int, default=None, help="at most this many clips")
    return p


# animate_scene refuses a bad --out, --split or --scene (or a missing ffmpeg) with these.
@friendly_errors(also=(ValueError, RuntimeError))
def main(argv: list[str] | None = None) -> int:
    """`motionnet-vis`: animate one cached scene (ground truth, and a model's predictions)."""
    args = build_parser().parse_args(argv)
    path = animate_scene(
        args.cache, args.out, args.split, args.scene, args.ckpt, args.fps, args.limit
    )
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
