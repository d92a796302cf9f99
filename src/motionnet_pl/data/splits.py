"""Which scenes are train, val and test: the authors' split (a packaged resource), the
devkit's, the root's ``splits.json``, resolved to scene names."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.nuscenes import (
    NuScenesReader,
)
from motionnet_pl.errors import ConfigError

SPLIT_NAMES = ("train", "val", "test")


# data.split: the scene split a cache is built from (README "Paper rows").
#   release: the authors' split, scene indices into v1.0-trainval's scene.json order;
#   devkit:  the package's earlier split, derived from the devkit's official splits by name;
#   root:    <root>/splits.json (the synthetic world writes one);
#   auto:    root/splits.json when present, else release.
SPLIT_CHOICES = ("auto", "release", "devkit", "root")


RELEASE_VERSION = "v1.0-trainval"


def _split_resource(name: str) -> dict:
    text = resources.files("motionnet_pl.data").joinpath(f"resources/{name}.json").read_text()
    return json.loads(text)


def packaged_splits() -> dict[str, list[str]]:
    """The ``devkit`` split of this package (``data/resources/nuscenes.json``): split -> names."""
    doc = _split_resource("nuscenes")
    return {k: list(doc[k]) for k in SPLIT_NAMES}


def release_split_indices() -> dict[str, list[int]]:
    """The authors' split (``data/resources/release.json``): split -> indices into the scene
    records of v1.0-trainval's ``scene.json``, in file order."""
    doc = _split_resource("release")
    return {k: [int(i) for i in doc[k]] for k in SPLIT_NAMES}


def release_splits(reader: NuScenesReader) -> dict[str, list[str]]:
    """The authors' split as scene names of ``reader``'s root (its ``scene.json`` order).

    Raises ``ConfigError`` when the root is not v1.0-trainval or has fewer scenes than the
    split's largest index needs.
    """

    where = reader.root / reader.version / "scene.json"
    if reader.version != RELEASE_VERSION:
        raise ConfigError(
            f"config data.split=release: the authors' split indexes {RELEASE_VERSION}'s "
            f"scene.json, but {reader.root} holds {reader.version}; use data.split=root or devkit"
        )
    scenes = reader.scenes
    indices = release_split_indices()
    top = max(max(v) for v in indices.values())
    if top >= len(scenes):
        raise ConfigError(
            f"config data.split=release: the split's scene indices go up to {top} but {where} "
            f"has {len(scenes)} scenes (expected the 850 annotated scenes of {RELEASE_VERSION})"
        )
    return {k: [scenes[i]["name"] for i in v] for k, v in indices.items()}


def resolve_splits(
    root: str | Path,
    splits: dict | None,
    split: str = "auto",
    reader: NuScenesReader | None = None,
) -> dict[str, list[str]]:
    """Scene names per split: ``splits`` as given, else by the ``split`` name (see
    ``SPLIT_CHOICES``). ``reader`` (of ``root``) resolves ``release``; ``ConfigError`` for an
    unknown name or a root the split does not fit."""

    if splits is None:
        if split not in SPLIT_CHOICES:
            raise ConfigError(
                f"config data.split={split}: unknown split; expected one of "
                f"{', '.join(SPLIT_CHOICES)}"
            )
        path = Path(root) / "splits.json"
        if split == "root" and not path.is_file():
            raise ConfigError(
                f"config data.split=root: {path} does not exist; use data.split=release "
                "(the authors' split of nuScenes) or devkit"
            )
        if split in ("root", "auto") and path.is_file():
            doc = cache.read_json(path)
            if not isinstance(doc, dict):
                raise CacheError(f"{path}: expected an object {{split: [scene names]}}")
            splits = {k: v for k, v in doc.items() if k in SPLIT_NAMES}
        elif split == "devkit":
            splits = packaged_splits()
        else:
            splits = release_splits(reader or NuScenesReader(root))
    out = {}
    for name, scenes in splits.items():
        if not isinstance(scenes, list | tuple) or not all(isinstance(s, str) for s in scenes):
            raise ValueError(f"splits[{name!r}] must be a list of scene names, got {scenes!r}")
        out[str(name)] = list(scenes)
    return out
