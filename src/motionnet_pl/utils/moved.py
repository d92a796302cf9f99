"""Old import paths of moved names: they keep working for one release with a warning.

The table of old module -> {name: new module} is the resource ``utils/resources/moved.json``.
A module that is gone (``motionnet_pl.fault``) leaves no file: ``install()``, run when the
package is imported, adds a finder after the normal ones that makes such a module on import,
with a ``__getattr__`` serving its old names. A module that still exists but lost names
(``motionnet_pl.train``) sets ``__getattr__ = moved_names(__name__)`` itself. So
``from motionnet_pl.fault import AtomicModelCheckpoint`` (or a ``_target_`` of a user's config
naming the old path) gets the object from its new home and a ``DeprecationWarning`` naming it.
"""

from __future__ import annotations

import functools
import importlib
import importlib.abc
import importlib.util
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from importlib import resources
from types import ModuleType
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


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the modules of the moved table that no file provides any more (asked only after
    the normal finders found nothing)."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if not fullname.startswith("motionnet_pl.") or fullname not in moved_table():
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return None  # the default module object

    def exec_module(self, module: ModuleType) -> None:
        module.__doc__ = "Moved in the redesign: its names live elsewhere (utils/moved.py)."
        module.__getattr__ = moved_names(module.__name__)  # type: ignore[method-assign]


def install() -> None:
    """Serve the gone modules' old names (once per process)."""
    if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
        sys.meta_path.append(_MovedModules())
