"""errors: every user-facing error is a ``UserError``; ``friendly_errors`` makes it one line and
exit 2 in a run, and in a multirun job raises it on so that Hydra records the job as failed and
the other jobs go on."""

from __future__ import annotations

import pytest
from hydra.core.hydra_config import HydraConfig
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
    in_multirun,
    user_error_types,
)
from motionnet_pl.tracking.store import TrackingError
from tests.helpers import compose_train


@friendly_errors
def _job() -> None:
    raise ConfigError("config x=1: expected y")


def test_exit_2_in_a_run_and_raise_in_a_multirun_job(capsys):
    compose_train()
    assert not in_multirun()
    with pytest.raises(SystemExit) as err:
        _job()
    assert err.value.code == 2
    compose_train("hydra.mode=MULTIRUN")
    assert in_multirun()
    with pytest.raises(ConfigError, match="expected y"):
        _job()
    assert capsys.readouterr().err.count("error: config x=1: expected y") == 2
    HydraConfig.instance().cfg = None  # leave no Hydra context to other tests
    assert not in_multirun()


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
    with pytest.raises(SystemExit) as exc:
        tool(KeyError("clip_7"))
    assert exc.value.code == 2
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

    assert main(["a", "b"]) == 2
    assert (main.__name__, main.__doc__) == ("main", "The tool.")
