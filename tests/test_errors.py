"""friendly_errors: one line and exit 2 in a run; in a multirun job, raised on so that Hydra
records the job as failed and the other jobs go on."""

from __future__ import annotations

import pytest
from hydra.core.hydra_config import HydraConfig

from motionnet_pl.config.schema import ConfigError
from motionnet_pl.errors import friendly_errors, in_multirun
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
