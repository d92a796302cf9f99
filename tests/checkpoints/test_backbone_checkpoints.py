"""Every backbone's checkpoint, alone, drives eval, predict, export and vis
(checkpoints.load_network): the network is rebuilt from the config the checkpoint carries, not
assumed to be the STPN; a checkpoint of another grid is refused by them in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from motionnet_pl.builders import build_module
from motionnet_pl.checkpoints.loader import checkpoint_config, load_network
from tests.helpers import compose_train, run_main, tiny_batch

EXAMPLE = Path(__file__).resolve().parents[2] / "plugins" / "example_backbone"
EXAMPLE_YAML = EXAMPLE / "motionnet_example_backbone" / "conf" / "model" / "backbone"
PLUGIN = "plugin:example_tiny"  # the example external backbone (plugins/example_backbone)
CHOICES = [
    "model/backbone=stpn",
    "model/backbone=stpn_tsm",
    "model/backbone=stpn_late",
    "model=lstm",
    PLUGIN,
]
SMALL = ["data.grid.x_range=[-4,4]", "data.grid.y_range=[-4,4]"]  # 32 x 32 cells


@pytest.fixture
def example_backbone(monkeypatch):
    """The example plugin importable (as ``pip install -e plugins/example_backbone`` would)."""
    monkeypatch.syspath_prepend(str(EXAMPLE))


def backbone_config(choice: str, *overrides: str):
    """The composed ``train`` config of ``choice`` (a ``CHOICES`` entry)."""
    if choice != PLUGIN:
        return compose_train(choice, *overrides)
    cfg = compose_train(*overrides)
    cfg.model.backbone = OmegaConf.load(EXAMPLE_YAML / "example_tiny.yaml")
    return cfg


def trained_checkpoint(tmp_path: Path, cfg) -> tuple[Path, torch.nn.Module]:
    """One training step of ``cfg``'s module on a 32 x 32 batch, saved as Lightning does (the
    state dict, and the run's config through ``on_save_checkpoint``)."""
    torch.manual_seed(0)
    module = build_module(cfg)
    module.run_config = checkpoint_config(cfg)
    optimizer = torch.optim.Adam(module.parameters(), lr=1e-2)
    batch = tiny_batch(b=2, h=32, w=32)
    module.train()
    total, _ = module.compute_losses(module(batch["bev"]), batch)
    optimizer.zero_grad()
    total.backward()
    optimizer.step()
    module.eval()
    checkpoint = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(checkpoint)
    path = tmp_path / "model.ckpt"
    torch.save(checkpoint, path)
    return path, module


def from_the_checkpoint_alone(tmp_path, monkeypatch, capsys, path: Path, world: Path) -> Path:
    """Eval (building its own cache of ``world``), predict, export and vis from ``path`` and
    machine paths only; returns the cache the eval built."""
    from motionnet_pl import eval as eval_app
    from motionnet_pl.deploy.export import main as export_main
    from motionnet_pl.deploy.predict import main as predict_main
    from motionnet_pl.vis.cli import animate_scene

    cache = tmp_path / "cache"
    argv = [
        "motionnet-eval",
        f"ckpt_path={path}",
        f"data.root={world}",
        f"data.cache_dir={cache}",
        "data.workers=1",
        "~logger",
        "baseline_static=false",
        "++figures=0",
        "print_config=false",
        "trainer.limit_test_batches=2",
    ]
    code, out, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=tmp_path / "home")
    assert code == 0, err[-3000:]
    assert "| MotionNet |" in out
    exported = tmp_path / "model.pt"
    argv = ["--ckpt", str(path), "--format", "torchscript", "--out", str(exported)]
    assert export_main(argv) == 0  # its own equality check against eager, at the carried grid
    assert torch.jit.load(str(exported))(torch.zeros(1, 5, 13, 32, 32))[1].shape == (1, 5, 32, 32)
    pred = tmp_path / "pred"
    argv = ["--root", str(world), "--ckpt", str(path), "--out", str(pred), "--no-video"]
    assert predict_main([*argv, "--max-sweeps", "6", "--no-compile"]) == 0
    with np.load(pred / "predictions.npz", allow_pickle=False) as z:
        assert z["cls"].shape == (6, 32, 32)  # the checkpoint's grid, not the default 256
    gif = animate_scene(cache, tmp_path / "scene.gif", split="test", ckpt=str(path), limit=1)
    assert gif.stat().st_size > 0
    return cache


@pytest.mark.usefixtures("example_backbone")
def test_the_plugin_backbone_from_its_checkpoint_alone(tmp_path, monkeypatch, capsys, smoke_data):
    """The default case: the example plugin backbone at a 32 x 32 grid on the smoke world; a
    grid that is not the checkpoint's is refused by export, predict and vis by name."""
    from motionnet_pl.deploy.export import main as export_main
    from motionnet_pl.deploy.predict import main as predict_main
    from motionnet_pl.vis.cli import main as vis_main

    cfg = backbone_config(PLUGIN, "experiment=smoke", *SMALL)
    path, module = trained_checkpoint(tmp_path, cfg)
    loaded = load_network(path)
    assert type(loaded.net.backbone).__name__ == "TinyBEVNet"
    world = next((smoke_data / "synthetic").glob("world_*_n3"))
    from_the_checkpoint_alone(tmp_path, monkeypatch, capsys, path, world)

    refusals = [
        (
            export_main,
            ["motionnet-export", "--ckpt", str(path), "--out", str(tmp_path / "x.pt")],
            ["--grid", "64"],
            "was trained on a 32 x 32 grid; leave --grid out",
        ),
        (
            predict_main,
            ["motionnet-predict", "--root", str(world), "--ckpt", str(path)],
            ["--out", str(tmp_path / "p"), "--half-extent", "8"],
            "was trained on the crop x [-4.0, 4.0] y [-4.0, 4.0] m; leave it out",
        ),
    ]
    for main, argv, bad, message in refusals:
        code, _, err = run_main(monkeypatch, capsys, main, argv + bad)
        assert code == 2 and err.count("\n") == 1 and message in err, err
        assert f"{bad[-2]} {bad[-1]}: the checkpoint {path}" in err
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "p").exists()
    smoke_cache = next((smoke_data / "synthetic").glob("world_*_cache/f5_g8.0"))
    out = tmp_path / "other.gif"
    code, _, err = run_main(
        monkeypatch,
        capsys,
        vis_main,
        ["motionnet-vis", "--cache", str(smoke_cache), "--out", str(out), "--ckpt", str(path)],
    )
    assert code == 2 and err.count("\n") == 1 and not out.exists()
    assert f"the cache {smoke_cache} is on the grid x [-8.0, 8.0]" in err
    assert "was trained on x [-4.0, 4.0]" in err


@pytest.mark.slow
@pytest.mark.usefixtures("example_backbone")
@pytest.mark.parametrize("choice", CHOICES)
def test_every_backbone_from_its_checkpoint_alone(
    tmp_path, monkeypatch, capsys, smoke_data, choice
):
    cfg = backbone_config(choice, "experiment=smoke", *SMALL)
    path, module = trained_checkpoint(tmp_path, cfg)
    net = load_network(path).net
    assert type(net.backbone) is type(module.net.backbone)
    world = next((smoke_data / "synthetic").glob("world_*_n3"))
    from_the_checkpoint_alone(tmp_path, monkeypatch, capsys, path, world)
