"""Point encoders, the input-grid adapter, the Table 3 / 4 experiment files."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate

from motionnet_pl.config.resolvers import register_resolvers
from motionnet_pl.data.grid import Grid
from motionnet_pl.models.backbones.encoders import InputAdapter, PillarEncoder, VoxelEncoder
from motionnet_pl.models.backbones.stpn import STPN

CONF = str(Path(__file__).resolve().parents[3] / "conf")
GRID = Grid(x_range=(-2.0, 2.0), y_range=(-2.0, 2.0))  # 16 x 16 x 13
register_resolvers()


def _points(rows, t=1, p=4):
    """[1, t, p, 5]: the given (frame, x, y, z, intensity) rows, zero padding elsewhere."""
    out = torch.zeros(1, t, p, 5)
    slot = [0] * t
    for f, *v in rows:
        out[0, f, slot[f]] = torch.tensor([*v, 1.0])
        slot[f] += 1
    return out


@pytest.mark.parametrize("cls", [VoxelEncoder, PillarEncoder])
def test_point_encoders_write_only_occupied_cells(cls):
    torch.manual_seed(0)
    enc = cls(GRID)
    # x = 0.1 -> H floor(0.4) - floor(-8) = 8; y = -0.3 -> W floor(-1.2) + 8 = 6;
    # z = 0.1 and 0.3 -> Z floor(0.25 or 0.75) - floor(-7.5) = 8.
    pts = _points([(0, 0.1, -0.3, 0.1, 1.0), (0, 0.2, -0.26, 0.3, 2.0)], t=2)
    out = enc(pts)
    c = enc.out_channels
    assert out.shape == (1, 2, c, 16, 16)
    nz = out[0].abs().sum(1).nonzero().tolist()
    assert all(cell == [0, 8, 6] for cell in nz) and nz  # frame 0, cell (8, 6) only
    if cls is VoxelEncoder:
        # Channels z * C .. z * C + C - 1 of height bin 8 carry the features.
        per = out[0, 0, :, 8, 6].view(13, enc.channels).abs().sum(1)
        assert per.nonzero().flatten().tolist() == [8]
    # Padding rows (valid = 0) and out-of-crop points change nothing.
    noisy = pts.clone()
    noisy[0, 0, 2] = torch.tensor([0.5, 0.5, 0.5, 9.0, 0.0])
    noisy[0, 1, 0] = torch.tensor([5.0, 0.0, 0.0, 1.0, 1.0])
    assert torch.equal(enc(noisy), out)


def test_space_to_depth_adapter_by_hand():
    net = InputAdapter(torch.nn.Identity(), GRID, (0.5, 0.5, 1.0))
    assert net.in_channels == 13 * 4 and net.input_grid.H == 32
    x = torch.zeros(1, 1, 13, 32, 32)
    x[0, 0, 5, 3, 7] = 1.0  # fine cell (3, 7) -> coarse (1, 3); sub-position (1, 1) -> 5*4 + 3
    y = net.to_target_grid(x)
    assert y.shape == (1, 1, 52, 16, 16) and y.nonzero().tolist() == [[0, 0, 23, 1, 3]]
    up = InputAdapter(torch.nn.Identity(), GRID, (2.0, 2.0, 1.0))
    z = up.to_target_grid(torch.ones(1, 1, 13, 8, 8))
    assert z.shape == (1, 1, 13, 16, 16)


def test_adapter_refuses_the_wrong_representation():
    net = InputAdapter(functools.partial(STPN, num_frames=2), GRID)
    with pytest.raises(ValueError, match="BEV occupancy"):
        net(torch.zeros(1, 2, 10, 5))
    with pytest.raises(ValueError, match="data.representation=voxel or pillar"):
        VoxelEncoder(GRID)(torch.zeros(1, 2, 13, 16, 16))


SMOKE = ["data.synthetic.num_scenes=3", "data.synthetic.duration_s=3.5", "data.batch_size=1"]
TINY = ["data.grid.x_range=[-2,2]", "data.grid.y_range=[-2,2]"]


def _compose(table: int, row: str):
    """The train config of one row of a table experiment, as its multirun job would see it."""
    overrides = [f"experiment=paper_table{table}", f"row=table{table}/{row}", *SMOKE, *TINY]
    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose("train", overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg


def _experiment_rows(table: int) -> list[str]:
    """The rows the table's multirun sweeps (``hydra.sweeper.params.row``), without the folder."""
    text = (Path(CONF) / "experiment" / f"paper_table{table}.yaml").read_text()
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("row: table"))
    return [r.strip().split("/", 1)[1] for r in line.split(":", 1)[1].split(",")]


def _row_label(table: int, row: str) -> str:
    """The paper's label of a row, written once in its file (``row: ...``)."""
    text = (Path(CONF) / "row" / f"table{table}" / f"{row}.yaml").read_text()
    return yaml.safe_load(text)["row"]


TABLE4 = _experiment_rows(4)


@pytest.mark.parametrize("row", TABLE4)
def test_table4_rows_compose_and_train_one_step(row):
    cfg = _compose(4, row)
    assert cfg.logger.tags.table == "4" and cfg.logger.tags.row == _row_label(4, row)
    net = instantiate(cfg.model)
    rep = cfg.data.representation
    t = cfg.data.num_frames
    if rep == "bev":
        g = Grid(**{k: v for k, v in cfg.data.grid.items() if k != "_target_"})
        adapter = getattr(net.backbone, "input_grid", g)
        bev = (torch.rand(2, t, adapter.Z, adapter.H, adapter.W) > 0.9).float()
    else:
        bev = torch.rand(2, t, 50, 5) * torch.tensor([4.0, 4.0, 5.0, 1.0, 1.0])
        bev = bev - torch.tensor([2.0, 2.0, 3.0, 0.0, 0.0])
        bev[..., 4] = (torch.rand(2, t, 50) > 0.2).float()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    out = net(bev)
    assert out.disp.shape == (2, 20, 2, 16, 16) and out.cls.shape == (2, 5, 16, 16)
    loss = out.disp.square().mean() + out.cls.square().mean()
    loss.backward()
    opt.step()
    if row == "bev":  # the paper's input: exactly the release network
        from motionnet_pl.checkpoints.official import build_official_architecture

        release = build_official_architecture()
        assert sum(p.numel() for p in net.parameters()) == sum(
            p.numel() for p in release.parameters()
        )


@pytest.mark.parametrize("row", _experiment_rows(3))
def test_table3_rows_compose(row):
    cfg = _compose(3, row)
    dm = instantiate(cfg.data)
    assert dm.sync == row and cfg.logger.tags.table == "3"
    assert cfg.logger.tags.row == _row_label(3, row)
    assert dm.cache_dir.endswith("" if row == "gt" else f"_sync-{row}")


@pytest.fixture(autouse=True)
def _clear_hydra_config():
    yield
    HydraConfig.instance().cfg = None  # no composed config leaks into other test modules
