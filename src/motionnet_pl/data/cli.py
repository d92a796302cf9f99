"""``motionnet-data``: generate a synthetic world, build the clip cache, show a cache."""

from __future__ import annotations

import argparse
import json
import sys

from motionnet_pl.data.clips import DEFAULT_CLIP
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.representation import REPRESENTATIONS
from motionnet_pl.data.splits import SPLIT_CHOICES
from motionnet_pl.data.sync import SYNC_MODES
from motionnet_pl.errors import ArgumentParser, friendly_errors


def _parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="motionnet-data", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="write a synthetic world in nuScenes format")
    s.add_argument("--out", required=True, help="dataset root to write")
    s.add_argument("--scenes", type=int, default=10, help="number of scenes")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration", type=float, default=20.0, help="scene length, seconds")
    s.add_argument("--workers", type=int, default=1)

    c = sub.add_parser("preprocess", help="build (or complete) the clip cache of a dataset")
    c.add_argument("--root", required=True, help="nuScenes-format dataset root")
    c.add_argument("--out", required=True, help="cache directory")
    c.add_argument("--version", default=None, help="v1.0-* folder (default: picked)")
    c.add_argument("--workers", type=int, default=1)
    # The defaults are ClipSettings' (its one home); the help says which field each sets.
    d = DEFAULT_CLIP
    c.add_argument("--frames", type=int, default=d.num_frames, help="input frames (num_frames)")
    c.add_argument(
        "--spacing", type=int, default=d.frame_spacing, help="sweeps between input frames"
    )
    c.add_argument("--future", type=int, default=d.future_steps, help="future steps (sweeps)")
    c.add_argument(
        "--no-ego-compensation", action="store_true", help="same as --sync none (older flag)"
    )
    c.add_argument(
        "--sync",
        choices=SYNC_MODES,
        default=None,
        help="sweep synchronisation: ground-truth poses (default), none, or ICP (small_gicp)",
    )
    c.add_argument(
        "--representation",
        choices=REPRESENTATIONS,
        default=d.representation,
        help="input: BEV occupancy (default), or points for the voxel / pillar encoders",
    )
    c.add_argument(
        "--input-voxel-scale",
        type=float,
        nargs=3,
        default=d.input_voxel_scale,
        metavar=("SX", "SY", "SZ"),
        help="input voxel = --voxel x these factors (the target grid stays --voxel)",
    )
    c.add_argument(
        "--max-points",
        type=int,
        default=d.max_points,
        help="points kept per frame (voxel/pillar; 0 = all)",
    )
    c.add_argument(
        "--grid-crop", type=float, default=d.grid.x_range[1], help="half width of the x/y crop, m"
    )
    c.add_argument(
        "--voxel", type=float, nargs=3, default=d.grid.voxel_size, metavar=("X", "Y", "Z")
    )
    c.add_argument(
        "--split",
        choices=SPLIT_CHOICES,
        default="auto",
        help="scene split: the root's splits.json if present else the authors' (auto), the "
        "authors' (release), the earlier split by name (devkit), or root/splits.json (root)",
    )
    c.add_argument("--on-error", choices=("skip", "raise"), default="skip")
    c.add_argument(
        "--no-strict-categories",
        action="store_true",
        help="map category names outside the official nuScenes list to 'others' (default: "
        "drop the clips that show them)",
    )
    c.add_argument("--no-progress", action="store_true")

    i = sub.add_parser("info", help="print the counts and skipped items of a cache")
    i.add_argument("--cache", required=True, help="cache directory")

    st = sub.add_parser("stats", help="print the realism statistics of a nuScenes-format root")
    st.add_argument("root", help="nuScenes-format dataset root")
    st.add_argument("--version", default=None, help="v1.0-* folder (default: picked)")
    st.add_argument(
        "--reference", default=None, help="a .pcd.bin sweep measured alongside (the real one)"
    )
    st.add_argument("--max-sweeps", type=int, default=200, help="keyframe sweeps read, spread")
    st.add_argument("--no-static-model", action="store_true", help="skip the test clips")
    st.add_argument("--cache", default=None, help="cache folder for the test clips (kept)")
    st.add_argument("--max-test-scenes", type=int, default=None)
    st.add_argument("--workers", type=int, default=1)
    st.add_argument("--json", default=None, help="also write the figures to this JSON file")
    return p


def _synth(args) -> None:
    from motionnet_pl.data.synth import generate_dataset

    generate_dataset(
        args.out,
        num_scenes=args.scenes,
        seed=args.seed,
        duration_s=args.duration,
        workers=args.workers,
    )
    print(f"wrote {args.scenes} synthetic scenes to {args.out}")


def _preprocess(args) -> None:
    from motionnet_pl.data.preprocess import preprocess

    crop = (-args.grid_crop, args.grid_crop)
    settings = DEFAULT_CLIP.replace(
        grid=Grid(x_range=crop, y_range=crop, voxel_size=tuple(args.voxel)),
        num_frames=args.frames,
        frame_spacing=args.spacing,
        future_steps=args.future,
        ego_compensation=not args.no_ego_compensation,
        sync=args.sync,
        representation=args.representation,
        input_voxel_scale=tuple(args.input_voxel_scale),
        max_points=args.max_points,
        strict_categories=not args.no_strict_categories,
    )
    manifest = preprocess(
        args.root,
        args.out,
        settings,
        workers=args.workers,
        progress=not args.no_progress,
        on_error=args.on_error,
        version=args.version,
        split=args.split,
    )
    _print_counts(manifest)


def _print_counts(manifest: dict) -> None:
    for split, c in manifest["counts"].items():
        if isinstance(c, dict):
            print(f"{split}: {c['scenes']} scenes, {c['clips']} clips, {c['pairs']} pairs")
    kinds = ", ".join(f"{n} {k}" for k, n in manifest.get("skipped_kinds", {}).items())
    print(f"skipped: {len(manifest['skipped'])}" + (f" ({kinds})" if kinds else ""))


def _info(args) -> None:
    from motionnet_pl.data.cache_index import load_cache

    manifest = load_cache(args.cache)
    cfg = manifest["config"]
    print(
        f"cache {args.cache} ({cfg['source_root']}, {cfg['version']}), fingerprint "
        f"{manifest['fingerprint'][:12]}"
    )
    print("config: " + json.dumps({k: v for k, v in cfg.items() if k != "source_root"}))
    _print_counts(manifest)
    for s in manifest["skipped"]:
        print(f"  {s['item']}: {s['reason']}")


def _stats(args) -> None:
    from motionnet_pl.data import cache
    from motionnet_pl.data.stats import dataset_stats, format_stats, reference_sweep_stats

    stats = dataset_stats(
        args.root,
        version=args.version,
        max_sweeps=args.max_sweeps,
        static_model=not args.no_static_model,
        cache_dir=args.cache,
        max_test_scenes=args.max_test_scenes,
        workers=args.workers,
    )
    reference = reference_sweep_stats(args.reference) if args.reference else None
    print(format_stats(stats, reference))
    if args.json:
        cache.write_json(args.json, {"stats": stats, "reference": reference})


# A dataset or cache the tools cannot use surfaces as these from the readers: bad input.
@friendly_errors(also=(ValueError, OSError, KeyError))
def main(argv: list[str] | None = None) -> int:
    """Entry point: returns 0, or exits 2 with a one-line message on bad input."""
    args = _parser().parse_args(argv)
    {"synth": _synth, "preprocess": _preprocess, "info": _info, "stats": _stats}[args.command](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
