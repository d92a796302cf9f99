"""Old import paths of moved names: they keep working for one release with a warning.

A module that moved leaves a stub whose ``__getattr__`` is ``moved_names(__name__, {name: new
module})``: ``from motionnet_pl.fault import AtomicModelCheckpoint`` (or a ``_target_`` of a
user's config naming the old path) gets the object from its new home and a
``DeprecationWarning`` naming that home.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping
from typing import Any


def moved_names(old_module: str, names: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that serves ``names`` from their new modules, with a warning."""

    def __getattr__(name: str) -> Any:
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
