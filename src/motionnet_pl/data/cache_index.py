"""A preprocessed cache as a whole: its config and manifest, written and checked, and
``load_cache`` reading them back against the settings a run expects."""

from __future__ import annotations

from pathlib import Path

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.clips import ClipSettings

CACHE_FORMAT = 1


def _input_shape(settings: ClipSettings) -> tuple[int, ...] | None:
    return None if settings.input_voxel_scale == (1.0, 1.0, 1.0) else settings.input_shape


def _required_keys(settings: ClipSettings) -> tuple[str, ...]:
    keys = ("input_shape",) if _input_shape(settings) else ()
    return keys + (cache.POINT_KEYS if settings.points else ())


def build_config(
    root: str | Path,
    version: str,
    settings: ClipSettings,
    split: str,
    splits: dict[str, list[str]],
    train_pairs: bool,
    train_keyframe_stride: int,
    eval_keyframe_stride: int,
    history_train: int,
    history_eval: int,
) -> dict:
    """The cache config (JSON-able): everything that changes what the clip files hold."""
    return {
        "format": CACHE_FORMAT,
        "source_root": str(Path(root).resolve()),
        "version": version,
        **settings.cache_fields(),
        "train_pairs": train_pairs,
        "train_keyframe_stride": train_keyframe_stride,
        "eval_keyframe_stride": eval_keyframe_stride,
        "history_train": history_train,
        "history_eval": history_eval,
        "splits_sha256": cache.fingerprint(splits),
        # A named split is recorded; "auto" and given names add no key (older caches keep
        # their fingerprint; the names' hash above covers them all).
        **({"split": split} if split in ("release", "devkit", "root") else {}),
    }


def _mismatch_message(out: Path, have: dict, want: dict) -> str:
    diffs = cache.config_differences(have, want)
    return (
        f"cache at {out} was built with {'; '.join(diffs)}; use another --out or delete it"
        if diffs
        else f"cache at {out} has a config with another fingerprint; use another --out or delete it"
    )


def _check_or_write_config(out: Path, config: dict) -> None:
    path = out / cache.CONFIG_NAME
    want = {"config": config, "fingerprint": cache.fingerprint(config)}
    if path.exists():
        have = cache.read_json(path)
        if not isinstance(have, dict) or have.get("fingerprint") != want["fingerprint"]:
            raise CacheError(_mismatch_message(out, dict(have.get("config", {})), config))
        return
    cache.write_json(path, want)


def load_cache(out: str | Path, expected_config: dict | None = None) -> dict:
    """The manifest of the cache at ``out``, checked against ``expected_config`` (the fields
    given there must match; a full config means the same fingerprint). ``out`` may be an
    fsspec URI (``file://``, ``s3://``...): such a cache is read in place, never written."""
    if cache.is_uri(out):
        return _check_expected(out, cache.read_manifest(out, verify=True), expected_config)
    out = Path(out)
    if not (out / cache.MANIFEST_NAME).is_file():
        root = "ROOT"
        cfg_path = out / cache.CONFIG_NAME
        if cfg_path.is_file():
            try:
                root = cache.read_json(cfg_path)["config"]["source_root"]
            except (CacheError, KeyError, TypeError):
                pass
        raise CacheError(
            f"no cache at {out}: run `motionnet-data preprocess --root {root} --out {out}`"
        )
    return _check_expected(out, cache.read_manifest(out, verify=True), expected_config)


def _check_expected(out: str | Path, manifest: dict, expected_config: dict | None) -> dict:
    """Refuse a cache whose config differs from ``expected_config`` in a field given there."""
    if expected_config is not None:
        have = manifest["config"]
        diffs = cache.config_differences(
            {k: have.get(k, "<unset>") for k in expected_config}, expected_config
        )
        if diffs:
            raise CacheError(
                f"cache at {out} was built with {'; '.join(diffs)}; use another --out or delete it"
            )
    return manifest
