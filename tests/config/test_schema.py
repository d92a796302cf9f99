"""Config validation at start: each bad value is refused with its key path and what is expected."""

from __future__ import annotations

import pytest

from motionnet_pl.config.schema import validate_config
from motionnet_pl.errors import ConfigError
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
        # The smoke grid is 64 x 64 cells: a border of 32 on each side leaves none.
        ("metrics.border=32", "config metrics.border=32: expected a value in 0..31: 32 cells"),
        ("metrics.border=-1", "config metrics.border=-1: expected a value in 0..31"),
        ("data.strict_categories=maybe", "data.strict_categories='maybe': expected bool"),
        ("speed.precision=bf16-mix", "speed.precision='bf16-mix': expected one of auto, 64-true"),
        ("test_checkpoint=first", "config test_checkpoint='first': expected one of last, best"),
    ],
)
def test_bad_values_are_refused_with_the_key_path(override, expected):
    with pytest.raises(ConfigError) as err:
        validate_config(compose_train("experiment=smoke", override))
    assert expected in str(err.value)


def test_the_train_app_refuses_at_start(monkeypatch, capsys, tmp_path):
    from motionnet_pl import train
    from tests.helpers import run_main

    argv = ["motionnet-train", "experiment=smoke", "data.num_frames=9", "~logger"]
    code, _, err = run_main(monkeypatch, capsys, train.main, argv, home=tmp_path)
    assert code == 2
    assert "data.num_frames=9: expected a value in 2..7" in err
    assert not (tmp_path / "data_cache").exists()  # refused before any data was written


def test_memory_estimate_by_hand():
    from motionnet_pl.config.schema import estimate_memory_bytes

    # Per cell and clip: input 4 * T * Z = 260, targets 9 * 20 + 37 = 217, features
    # 4 * (128 * 5 + 431) = 4284: 4761 bytes; 64 x 64 cells, 2 clips.
    assert estimate_memory_bytes(64 * 64, 13, 5, 20, 2) == 4761 * 4096 * 2
    # One frame less: 52 bytes of input and 512 of features less.
    assert estimate_memory_bytes(1, 13, 4, 20, 1) == 4761 - 52 - 512


def test_a_grid_that_does_not_fit_the_machine_is_refused_with_the_estimate(monkeypatch):
    import motionnet_pl.config.schema as schema

    # Smoke: 64 x 64 x 13 cells, 5 frames, batch 1 -> 4096 * 4761 = 19,501,056 bytes.
    monkeypatch.setattr(schema, "machine_memory_bytes", lambda: 19_501_056)
    validate_config(compose_train("experiment=smoke"))  # exactly fits
    monkeypatch.setattr(schema, "machine_memory_bytes", lambda: 16_000_000)
    with pytest.raises(ConfigError) as err:
        validate_config(compose_train("experiment=smoke"))
    assert str(err.value) == (
        "config data.grid.voxel_size=[0.25,0.25,0.4]: expected a grid that fits in memory: "
        "64 x 64 x 13 cells, 5 frames and 1 clips per batch (estimate: input, targets and "
        "the network's full-resolution features): about 19.5 MB of memory, more than this "
        "machine's 16.0 MB; use a coarser data.grid.voxel_size, a smaller crop or a smaller "
        "data.batch_size"
    )
    # Pairs double the clips of a training batch.
    monkeypatch.setattr(schema, "machine_memory_bytes", lambda: 30_000_000)
    validate_config(compose_train("experiment=smoke"))
    pairs = r"2 clips per batch \(estimate: .*\): about 39.0 MB of memory"
    with pytest.raises(ConfigError, match=pairs):
        validate_config(compose_train("experiment=smoke", "data.pairs=true"))


def test_a_millimetre_voxel_is_refused_at_start_in_one_line(monkeypatch, capsys, tmp_path):
    from motionnet_pl import train
    from tests.helpers import run_main

    argv = ["motionnet-train", "experiment=smoke", "data.grid.voxel_size=[0.001,0.001,0.4]"]
    code, _, err = run_main(monkeypatch, capsys, train.main, [*argv, "~logger"], home=tmp_path)
    assert code == 2, err[-2000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("error: config data.grid.voxel_size=[0.001,0.001,0.4]: expected a")
    assert "16000 x 16000 x 13 cells" in lines[0] and "TB" in lines[0]
    assert not (tmp_path / "data_cache").exists()  # refused before any data was written


def test_the_precisions_are_lightnings():
    import typing

    from lightning.fabric.connector import _PRECISION_INPUT

    from motionnet_pl.config.schema import PRECISIONS

    def values(tp):
        args = typing.get_args(tp)
        return {v for a in args for v in values(a)} if typing.get_origin(tp) else {tp}

    assert set(PRECISIONS) == values(_PRECISION_INPUT)


def test_the_schemas_hold_no_defaults():
    """The YAML holds the defaults; a schema field has none (every nested schema too)."""
    import dataclasses
    import typing

    from motionnet_pl.config.schema import GROUP_SCHEMAS

    seen, todo = set(), list(GROUP_SCHEMAS.values())
    while todo:
        schema = todo.pop()
        seen.add(schema.__name__)
        for f in dataclasses.fields(schema):
            assert f.default is dataclasses.MISSING, f"{schema.__name__}.{f.name}"
            assert f.default_factory is dataclasses.MISSING, f"{schema.__name__}.{f.name}"
        types = list(typing.get_type_hints(schema).values())
        while types:  # the schemas inside unions, lists and mappings too
            tp = types.pop()
            types += typing.get_args(tp)
            todo += [tp] if dataclasses.is_dataclass(tp) and tp.__name__ not in seen else []
    assert seen == {
        *("DataSchema", "GridSchema", "SyntheticSchema", "ModelSchema", "BackboneSchema"),
        *("HeadsSchema", "LossSchema", "LossTermSchema", "OptimSchema", "OptimizerSchema"),
        *("SchedulerSchema", "SpeedSchema", "InferenceSchema"),
    }


def test_a_key_the_config_leaves_out_is_checked_at_its_constructor_default(monkeypatch):
    import motionnet_pl.config.schema as schema

    # Smoke: 4096 cells x 4761 bytes per clip; without data.batch_size the data module's
    # default 8 clips: 155,975,680 bytes, more than 100 MB.
    monkeypatch.setattr(schema, "machine_memory_bytes", lambda: 100_000_000)
    validate_config(compose_train("experiment=smoke"))
    with pytest.raises(ConfigError, match=r"8 clips per batch .*: about 156.0 MB of memory"):
        validate_config(compose_train("experiment=smoke", "~data.batch_size"))
