"""errors: every user-facing error is a ``UserError``; ``friendly_errors`` makes it one line
``error: ...`` and status 2 for an argparse tool's ``main``; a bug keeps its traceback."""

from __future__ import annotations

import pytest
from hydra_plugins.motionnet_optuna.sweeper import SearchSpaceError

from motionnet_pl.checkpoints.loader import CheckpointError
from motionnet_pl.checkpoints.official import OfficialCheckpointError
from motionnet_pl.config import schema
from motionnet_pl.data.cache import CacheError, CacheWriteError
from motionnet_pl.data.classes import UnknownCategoryError
from motionnet_pl.data.nuscenes import MissingTableError, NuScenesFormatError
from motionnet_pl.errors import (
    ConfigError,
    UserError,
    friendly_errors,
    user_error_types,
)
from motionnet_pl.tracking.store import TrackingError


@friendly_errors
def _main(argv: list[str]) -> int:
    raise ConfigError(f"config {argv[0]}: expected y")


def test_a_user_error_is_one_line_and_status_2(capsys):
    assert _main(["x=1"]) == 2
    assert capsys.readouterr().err == "error: config x=1: expected y\n"


@pytest.mark.parametrize(
    ("cls", "old_base"),
    [
        (ConfigError, ValueError),
        (CacheError, ValueError),
        (CacheWriteError, ValueError),
        (NuScenesFormatError, ValueError),
        (MissingTableError, ValueError),
        (UnknownCategoryError, ValueError),
        (CheckpointError, ValueError),
        (OfficialCheckpointError, ValueError),
        (TrackingError, RuntimeError),
        (SearchSpaceError, ValueError),
    ],
)
def test_every_user_facing_error_is_a_user_error_and_keeps_its_old_base(cls, old_base):
    assert issubclass(cls, UserError) and issubclass(cls, old_base)
    assert isinstance(cls("x"), user_error_types())


def test_config_error_has_one_home_that_the_schema_module_uses():
    assert schema.ConfigError is ConfigError
    assert ConfigError.__module__ == "motionnet_pl.errors"


def test_also_counts_more_types_as_bad_input_and_leaves_the_rest_a_traceback(capsys):
    def raise_it(err: BaseException) -> int:
        raise err

    tool = friendly_errors(also=(KeyError,))(raise_it)
    assert tool(KeyError("clip_7")) == 2
    assert capsys.readouterr().err == "error: 'clip_7'\n"
    with pytest.raises(ZeroDivisionError):  # a bug: its traceback stays
        tool(ZeroDivisionError("division by zero"))
    with pytest.raises(KeyError):  # bare @friendly_errors: a KeyError is a bug
        friendly_errors(raise_it)(KeyError("clip_7"))
    assert capsys.readouterr().err == ""


def test_the_wrapper_keeps_the_entry_points_name_and_return_value():
    @friendly_errors
    def main(argv: list[str] | None = None) -> int:
        """The tool."""
        return len(argv or [])

    assert main(["a", "b", "c"]) == 3
    assert (main.__name__, main.__doc__) == ("main", "The tool.")
