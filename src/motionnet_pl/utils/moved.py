"""Old import paths of moved names: they keep working for one release with a warning.

A module that moved leaves a stub whose ``__getattr__`` is ``moved_names(__name__)``; the
table of old module -> {name: new module} is the resource ``utils/resources/moved.json``.
``from motionnet_pl.fault import AtomicModelCheckpoint`` (or a ``_target_`` of a user's config
naming the old path) gets the object from its new home and a ``DeprecationWarning`` naming it.
"""

from __future__ import annotations

import functools
import importlib
import json
import warnings
from collections.abc import Callable
from importlib import resources
from typing import Any


@functools.cache
def moved_table() -> dict[str, dict[str, str]]:
    """Old module -> {name: the module it lives in now}."""
    text = resources.files("motionnet_pl.utils").joinpath("resources/moved.json").read_text()
    return json.loads(text)


def moved_names(old_module: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` that serves the names ``old_module`` had from their new
    modules, with a warning."""

    def __getattr__(name: str) -> Any:
        names = moved_table().get(old_module, {})
        new_module = names.get(name)
        if new_module is None:
            raise AttributeError(f"module {old_module!r} has no attribute {name!r}")
        warnings.warn(
            f"{old_module}.{name} moved to {new_module}.{name}; the old path will be removed "
            "in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(new_module), name)

    return __getattr__
