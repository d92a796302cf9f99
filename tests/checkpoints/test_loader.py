"""load_weights: our Lightning checkpoints and the authors' files, detected by their layout."""

from __future__ import annotations

import functools

import pytest
import torch

from motionnet_pl.checkpoints.loader import CheckpointError, load_weights
from motionnet_pl.checkpoints.official import (
    build_official_architecture,
    save_official_checkpoint,
)
from motionnet_pl.data.clips import ClipSettings
from motionnet_pl.losses.terms import MotionLoss
from motionnet_pl.models.postprocess import JitterSettings
from motionnet_pl.training.module import MotionNetModule
from tests.helpers import random_bev


def _module(seed: int) -> MotionNetModule:
    torch.manual_seed(seed)
    return MotionNetModule(
        net=build_official_architecture(),
        losses=[MotionLoss()],
        optimizer=functools.partial(torch.optim.Adam, lr=1e-3),
    )


@pytest.mark.parametrize("mgda", [False, True], ids=["model_state_dict", "mgda-two-part"])
def test_the_authors_files_are_detected_and_loaded(tmp_path, mgda):
    source = _module(0)
    path = tmp_path / "release.pth"
    save_official_checkpoint(source.net, path, mgda=mgda)
    target = _module(1)
    assert load_weights(target, path) == "official"
    for (name, a), b in zip(source.state_dict().items(), target.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    with pytest.raises(CheckpointError, match="not an official checkpoint"):
        torch.save({"state_dict": source.state_dict()}, tmp_path / "ours.ckpt")
        load_weights(target, tmp_path / "ours.ckpt", "official")


SMALL = ["data.grid.x_range=[-4,4]", "data.grid.y_range=[-4,4]"]


@pytest.mark.parametrize(
    "choice",
    ["model/backbone=stpn", "model/backbone=stpn_tsm", "model/backbone=stpn_late", "model=lstm"],
)
def test_a_checkpoint_carries_its_config_and_rebuilds_its_network(tmp_path, choice):
    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import CONFIG_KEY, checkpoint_config, load_network
    from tests.helpers import compose_train

    cfg = compose_train(choice, *SMALL)
    torch.manual_seed(0)
    module = build_module(cfg)
    module.run_config = checkpoint_config(cfg)
    checkpoint = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(checkpoint)  # what Lightning calls when it writes a checkpoint
    path = tmp_path / "run.ckpt"
    torch.save(checkpoint, path)

    loaded = load_network(path)
    assert loaded.fmt == "lightning" and type(loaded.net) is type(module.net)
    assert type(loaded.net.backbone) is type(module.net.backbone)
    carried = torch.load(path, weights_only=True)[CONFIG_KEY]  # plain data: no pickle
    assert carried == loaded.config
    assert carried["data"]["grid"]["x_range"] == [-4, 4] and carried["data"]["num_frames"] == 5
    assert carried["postprocess"]["min_norm"] == 0.2 and carried["code_version"]["package"]
    # The frame settings and jitter suppression the tools take from it.
    settings = loaded.clip_settings()
    assert settings.grid.x_range == (-4.0, 4.0) and settings.shape == (5, 13, 32, 32)
    assert loaded.clip_settings(num_frames=3).num_frames == 3
    assert loaded.jitter().as_kwargs() == carried["postprocess"]
    bev = random_bev(density=0.1)
    module.eval()
    with torch.no_grad():
        a, b = module.net(bev), loaded.net(bev)
    for field in ("disp", "cls", "state"):  # same weights; summation order may differ
        torch.testing.assert_close(getattr(a, field), getattr(b, field), rtol=1e-5, atol=1e-6)


def test_an_older_checkpoint_without_config_says_so(tmp_path):
    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import load_network
    from tests.helpers import compose_train

    module = build_module(compose_train("model=lstm", *SMALL))
    path = tmp_path / "old.ckpt"
    torch.save({"state_dict": module.state_dict()}, path)
    with pytest.raises(CheckpointError, match="holds no config, an older checkpoint"):
        load_network(path)
    cfg = compose_train("model=lstm", *SMALL)
    loaded = load_network(path, cfg.model)
    assert type(loaded.net) is type(module.net)
    # Nothing carried: the tools fall back to the defaults' homes.
    assert loaded.clip_settings() == ClipSettings() and loaded.jitter() == JitterSettings()


def test_load_weights_and_load_network_name_a_foreign_file_alike(tmp_path):
    from motionnet_pl.checkpoints.loader import load_network

    path = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(1)}, path)
    message = "foreign checkpoint: expected a Lightning checkpoint with 'state_dict'"
    with pytest.raises(CheckpointError, match=message):
        load_network(path)
    with pytest.raises(CheckpointError, match=message):
        load_weights(torch.nn.Linear(1, 1), path)
    with pytest.raises(CheckpointError, match="not an official checkpoint"):
        load_weights(torch.nn.Linear(1, 1), path, fmt="official")


def test_eval_rebuilds_model_grid_and_world_from_the_checkpoint(tmp_path):
    from motionnet_pl.checkpoints.loader import (
        CONFIG_KEY,
        apply_checkpoint_config,
        checkpoint_config,
    )
    from motionnet_pl.config.compose import compose_config
    from motionnet_pl.errors import ConfigError

    trained = compose_config("train", "experiment=smoke", "model=lstm", "postprocess.min_norm=0.3")
    path = tmp_path / "run.ckpt"
    torch.save({"state_dict": {}, CONFIG_KEY: checkpoint_config(trained)}, path)

    cfg = compose_config("eval", f"ckpt_path={path}")
    assert apply_checkpoint_config(cfg, path, [f"ckpt_path={path}"])
    assert list(cfg.data.grid.x_range) == [-8.0, 8.0] and cfg.data.synthetic.num_scenes == 3
    assert cfg.data.cache_dir.endswith("world_v3_s0_n3_cache/f5_g8.0")  # follows the world
    assert "lstm" in cfg.model.backbone._target_.lower() and cfg.postprocess.min_norm == 0.3
    assert cfg.metrics.border == 2

    # The command line wins where it can; another grid cannot work and is refused by name.
    cfg = compose_config("eval", f"ckpt_path={path}", "postprocess.min_norm=0.1")
    apply_checkpoint_config(cfg, path, ["postprocess.min_norm=0.1"])
    assert cfg.postprocess.min_norm == 0.1
    cfg = compose_config("eval", f"ckpt_path={path}", "data.grid.x_range=[-16,16]")
    with pytest.raises(ConfigError, match=r"data.grid=.*trained with data.grid="):
        apply_checkpoint_config(cfg, path, ["data.grid.x_range=[-16,16]"])
    # A file without a config (the authors' format, an older checkpoint) changes nothing.
    torch.save({"state_dict": {}}, path)
    assert not apply_checkpoint_config(compose_config("eval", f"ckpt_path={path}"), path, [])


def test_an_empty_checkpoint_file_is_one_line_in_the_loader_and_the_eval_app(
    monkeypatch, capsys, tmp_path
):
    from motionnet_pl import eval as eval_app
    from motionnet_pl.checkpoints.loader import CheckpointError, load_network
    from tests.helpers import run_main

    empty = tmp_path / "empty.ckpt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"empty.ckpt: an empty file \(0 bytes\)"):
        load_network(empty)
    argv = ["motionnet-eval", "experiment=smoke", f"ckpt_path={empty}", "~logger"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=tmp_path / "home")
    assert code == 2 and "an empty file (0 bytes)" in err and "Traceback" not in err


def test_a_checkpoint_of_another_architecture_is_named_before_anything_is_built(
    tmp_path, monkeypatch, capsys
):
    from motionnet_pl import eval as eval_app
    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import CONFIG_KEY, check_fits, checkpoint_config
    from tests.helpers import compose_train, run_main

    lstm = compose_train("model=lstm", *SMALL)
    state = build_module(lstm).state_dict()
    path = tmp_path / "lstm.ckpt"
    torch.save({"state_dict": state, CONFIG_KEY: checkpoint_config(lstm)}, path)
    check_fits(path, lstm.model)  # its own architecture: nothing to say
    stpn = compose_train(*SMALL)
    with pytest.raises(CheckpointError) as info:
        check_fits(path, stpn.model)
    message = str(info.value)
    assert message.startswith(
        f"{path}: a checkpoint of another architecture: it holds "
        "motionnet_pl.models.motionnet.MotionNet with backbone "
        "motionnet_pl.models.backbones.lstm."
    )
    assert "trained on x [-4, 4] y [-4, 4] m; the config asks for" in message
    assert "backbone motionnet_pl.models.backbones.stpn.STPN (model.backbone._target_=" in message
    assert "missing" in message and "\n" not in message
    old = tmp_path / "old.ckpt"
    torch.save({"state_dict": state}, old)
    with pytest.raises(
        CheckpointError,
        match=r"old.ckpt: a checkpoint of another .* holds no config \(an older checkpoint\)",
    ):
        check_fits(old, stpn.model)

    # The eval app: one line, exit 2, before any run or data (no MLflow store, no cache).
    home = tmp_path / "home"
    argv = ["motionnet-eval", f"ckpt_path={path}", "model=motionnet", "print_config=false"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=home)
    assert code == 2 and err.count("\n") == 1 and f"error: {path}: a checkpoint of another" in err
    assert not list(home.rglob("mlflow.db")) and not (home / "data_cache").exists()


def test_a_backbone_that_cannot_be_imported_is_named(tmp_path):
    from motionnet_pl.checkpoints.loader import CONFIG_KEY, load_network

    model = {
        "_target_": "motionnet_pl.models.motionnet.MotionNet",
        "backbone": {"_target_": "no_such_plugin.Backbone"},
    }
    path = tmp_path / "plugin.ckpt"
    torch.save({"state_dict": {}, CONFIG_KEY: {"model": model}}, path)
    with pytest.raises(CheckpointError) as info:
        load_network(path)
    assert str(info.value).startswith(
        f"{path}: its network motionnet_pl.models.motionnet.MotionNet with backbone "
        "no_such_plugin.Backbone cannot be built here ("
    )
    assert str(info.value).endswith("install the package that provides it")
