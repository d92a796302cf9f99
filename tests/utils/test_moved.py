"""Old import paths (before the redesign) keep working for one release, with a warning."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from hydra.utils import get_class

# A few names users have in their configs and scripts: old module -> (name, new module).
OLD_PATHS = [
    ("motionnet_pl.fault", "AtomicModelCheckpoint", "motionnet_pl.training.checkpointing"),
    ("motionnet_pl.fault", "NonFiniteLossGuard", "motionnet_pl.training.guards"),
    ("motionnet_pl.fault", "ResumableDataLoader", "motionnet_pl.data.sampler"),
    ("motionnet_pl.callbacks", "BEVFigureLogger", "motionnet_pl.training.callbacks"),
    ("motionnet_pl.callbacks", "MLflowSweepCallback", "motionnet_pl.tracking.sweep"),
    ("motionnet_pl.models.stpn", "STPN", "motionnet_pl.models.backbones.stpn"),
    ("motionnet_pl.models.temporal", "TSMBlock", "motionnet_pl.models.backbones.temporal"),
    ("motionnet_pl.models.lstm", "ConvLSTMEncoderDecoder", "motionnet_pl.models.backbones.lstm"),
    ("motionnet_pl.models.encoders", "PillarEncoder", "motionnet_pl.models.backbones.encoders"),
    ("motionnet_pl.module", "MotionNetModule", "motionnet_pl.training.module"),
    ("motionnet_pl.metrics", "MotionNetMetrics", "motionnet_pl.evaluation.metrics"),
    ("motionnet_pl.metrics", "format_table", "motionnet_pl.evaluation.table"),
    ("motionnet_pl.inference", "StreamingPredictor", "motionnet_pl.deploy.streaming"),
    ("motionnet_pl.checkpoints", "load_network", "motionnet_pl.checkpoints.loader"),
    ("motionnet_pl.train", "build_module", "motionnet_pl.builders"),
    ("motionnet_pl.data.preprocess", "load_cache", "motionnet_pl.data.cache_index"),
    ("motionnet_pl.vis", "draw_bev", "motionnet_pl.vis.bev"),
]


@pytest.mark.parametrize(("old", "name", "new"), OLD_PATHS)
def test_an_old_path_gives_the_moved_object_with_a_warning_naming_its_home(old, name, new):
    with pytest.warns(DeprecationWarning, match=f"{old}.{name} moved to {new}.{name}"):
        got = getattr(importlib.import_module(old), name)
    assert got is getattr(importlib.import_module(new), name)


def test_an_old_target_in_a_users_config_still_instantiates():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cls = get_class("motionnet_pl.fault.AtomicModelCheckpoint")
    from motionnet_pl.training.checkpointing import AtomicModelCheckpoint

    assert cls is AtomicModelCheckpoint
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)


def test_a_name_that_never_lived_there_is_still_an_attribute_error():
    with pytest.raises(AttributeError, match="motionnet_pl.fault.*no_such_name"):
        importlib.import_module("motionnet_pl.fault").no_such_name  # noqa: B018


def test_every_moved_name_is_served_by_its_old_module_from_its_new_home():
    from motionnet_pl.utils.moved import moved_table

    table = moved_table()
    assert len(table) >= 20
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for old, names in table.items():
            module = importlib.import_module(old)
            for name, new in names.items():
                got, want = getattr(module, name), getattr(importlib.import_module(new), name)
                assert got is want or got == want, f"{old}.{name} -> {new}"


def test_a_gone_module_leaves_no_file_and_an_unknown_one_is_still_not_found():
    import motionnet_pl

    package = Path(motionnet_pl.__file__).parent
    assert not (package / "fault.py").exists() and not (package / "models" / "stpn.py").exists()
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("motionnet_pl.no_such_module")


def test_a_fresh_interpreter_imports_an_old_path_with_the_warning():
    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "try:\n    from motionnet_pl.models.stpn import STPN\n"
        "except DeprecationWarning as w:\n    print(w)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "motionnet_pl.models.stpn.STPN moved to motionnet_pl.models.backbones.stpn" in out.stdout
