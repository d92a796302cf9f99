"""Put motionnet-pl's configs on the search path of every Hydra app.

Hydra imports every module below the ``hydra_plugins`` namespace package and calls the
``SearchPathPlugin`` subclasses it finds before composing a config. This one appends the folder
of motionnet-pl's configs (``conf/`` next to ``src/`` of a source checkout, or a
``motionnet_pl/conf`` package if the configs ship inside the package), so that
``compose("train", overrides=["model/backbone=stpn_late"])`` works from any working directory
and from other Hydra apps. Appended, not prepended: an app's own configs keep precedence.

``MOTIONNET_CONF_DIR`` names another folder instead. Without motionnet-pl installed the plugin
adds nothing.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

PROVIDER = "motionnet-pl"
ENV_CONF_DIR = "MOTIONNET_CONF_DIR"


def motionnet_conf_path() -> str | None:
    """The search-path entry of motionnet-pl's configs (``file://...`` or ``pkg://...``), or
    ``None`` where motionnet-pl is not importable. Finds the package without importing it."""
    if os.environ.get(ENV_CONF_DIR):
        return f"file://{Path(os.environ[ENV_CONF_DIR]).resolve()}"
    spec = importlib.util.find_spec("motionnet_pl")
    if spec is None or not spec.submodule_search_locations:
        return None
    package_dir = Path(next(iter(spec.submodule_search_locations))).resolve()
    if (package_dir / "conf" / "train.yaml").is_file():
        return "pkg://motionnet_pl.conf"
    source_conf = package_dir.parents[1] / "conf"  # <checkout>/src/motionnet_pl -> <checkout>/conf
    if (source_conf / "train.yaml").is_file():
        return f"file://{source_conf}"
    return None


class MotionNetSearchPathPlugin(SearchPathPlugin):
    """Appends motionnet-pl's config folder to the search path (provider ``motionnet-pl``)."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        path = motionnet_conf_path()
        if path is not None:
            search_path.append(provider=PROVIDER, path=path)
