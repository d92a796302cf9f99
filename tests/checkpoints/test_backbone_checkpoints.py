"""Every backbone's checkpoint, alone, drives export, predict and vis (checkpoints.load_network):
the network is rebuilt from the config the checkpoint carries, not assumed to be the STPN."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionnet_pl.builders import build_module
from motionnet_pl.checkpoints.loader import checkpoint_config, load_network
from tests.fixtures.mini_nuscenes import write_mini_nuscenes
from tests.helpers import compose_train

CHOICES = [
    "model/backbone=stpn",
    "model/backbone=stpn_tsm",
    "model/backbone=stpn_late",
    "model=lstm",
]
SMALL = ["data.grid.x_range=[-4,4]", "data.grid.y_range=[-4,4]"]


def _checkpoint(tmp_path, choice: str):
    cfg = compose_train(choice, *SMALL)
    torch.manual_seed(0)
    module = build_module(cfg)
    module.run_config = checkpoint_config(cfg)
    checkpoint = {"state_dict": module.state_dict()}
    module.on_save_checkpoint(checkpoint)
    path = tmp_path / "model.ckpt"
    torch.save(checkpoint, path)
    return path, module


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    from motionnet_pl.data.grid import Grid
    from motionnet_pl.data.preprocess import preprocess
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path_factory.mktemp("world")
    generate_dataset(
        root, num_scenes=2, duration_s=3.5, seed=0, progress=False, splits=(0.5, 0.0, 0.5)
    )
    out = root / "cache"
    preprocess(root, out, grid=Grid(x_range=(-4, 4), y_range=(-4, 4)), progress=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("choice", CHOICES)
def test_export_predict_and_vis_from_the_checkpoint_alone(tmp_path, tiny_cache, choice):
    from motionnet_pl.deploy.export import main as export_main
    from motionnet_pl.deploy.predict import main as predict_main
    from motionnet_pl.vis.cli import animate_scene

    path, module = _checkpoint(tmp_path, choice)
    net = load_network(path).net
    assert type(net.backbone) is type(module.net.backbone)
    out = tmp_path / "model.pt"
    assert (
        export_main(
            ["--ckpt", str(path), "--format", "torchscript", "--out", str(out), "--grid", "32"]
        )
        == 0
    )  # its own equality check against eager
    mini = write_mini_nuscenes(tmp_path / "mini").root
    pred = tmp_path / "pred"
    assert (
        predict_main(
            [
                "--root",
                str(mini),
                "--ckpt",
                str(path),
                "--out",
                str(pred),
                "--no-video",
                "--max-sweeps",
                "6",
                "--no-compile",
            ]
        )
        == 0
    )
    with np.load(pred / "predictions.npz", allow_pickle=False) as z:
        assert z["cls"].shape[-2:] == (32, 32)  # the checkpoint's grid, not the default 256
    gif = animate_scene(tiny_cache, tmp_path / "scene.gif", split="test", ckpt=str(path), limit=1)
    assert gif.stat().st_size > 0
