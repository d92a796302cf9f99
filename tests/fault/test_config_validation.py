"""Config validation at start: each bad value is refused with its key path and what is expected."""

from __future__ import annotations

import pytest

from motionnet_pl.schema import ConfigError, validate_config
from tests.helpers import compose_train


@pytest.mark.parametrize(
    "overrides",
    [[], ["experiment=smoke"], ["experiment=default"], ["model=static"], ["data=nuscenes"]],
)
def test_shipped_configs_pass(overrides):
    validate_config(compose_train(*overrides))


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("+data.batchsize=4", "config data.batchsize: unknown key; expected one of"),
        ("+loss.terms.cls.wieght=2", "config loss.terms.cls.wieght: unknown key"),
        ("+model.backbone.chanels=8", "config model.backbone.chanels: unknown key"),
        ("+optim.foo=1", "config optim.foo: unknown key; expected one of mgda, optimizer"),
        ("data.batch_size=abc", "config data.batch_size='abc': expected int, got str"),
        ("data.pairs=3", "config data.pairs=3: expected bool, got int"),
        ("optim.optimizer.lr=fast", "config optim.optimizer.lr='fast': expected float"),
        # 16.1 m / 0.25 m = 64.4 cells: not a whole number of voxels.
        ("data.grid.x_range=[-8,8.1]", "config data.grid.x_range=[-8,8.1]: expected a crop whose"),
        ("data.grid.voxel_size=[0.3,0.25,0.4]", "multiple of data.grid.voxel_size[0]=0.3"),
        ("data.num_frames=8", "config data.num_frames=8: expected a value in 2..7"),
        ("data.num_frames=1", "config data.num_frames=1: expected a value in 2..7"),
        (
            "loss.terms.motion.weight=-0.5",
            "config loss.terms.motion.weight=-0.5: expected a value >= 0",
        ),
        ("loss.terms.cls.class_weights=[1,1,1]", "class_weights=[1,1,1]: expected a list of 5"),
        ("optim.optimizer.lr=0", "config optim.optimizer.lr=0: expected a value > 0"),
        ("optim.scheduler.milestones=[20,10]", "milestones=[20,10]: expected strictly increasing"),
        (
            "data.on_bad_clip=ignore",
            "config data.on_bad_clip='ignore': expected one of skip, raise",
        ),
        # 18 m / 0.25 m = 72 cells: whole, but not a multiple of 16 for the STPN.
        (
            "data.grid.x_range=[-9,9]",
            "a multiple of 16 cells for the STPN's 4 down-samplings, got 72",
        ),
        (
            "model.heads.future_steps=10",
            "model.heads.future_steps=10: expected data.future_steps=20",
        ),
    ],
)
def test_bad_values_are_refused_with_the_key_path(override, expected):
    with pytest.raises(ConfigError) as err:
        validate_config(compose_train("experiment=smoke", override))
    assert expected in str(err.value)


def test_the_train_app_refuses_at_start(tmp_path):
    from tests.fault.conftest import run_app

    proc = run_app("motionnet-train", tmp_path, "experiment=smoke", "data.num_frames=9", "~logger")
    assert proc.returncode != 0
    assert "data.num_frames=9: expected a value in 2..7" in proc.stderr
    assert not (tmp_path / "data_cache").exists()  # refused before any data was written
