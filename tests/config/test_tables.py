"""The paper's Tables 1 and 6 as multiruns: every row composes to the settings it stands for,
one row (all consistency terms + MGDA, the heaviest) trains one batch on the smoke data, and a
user's own loss term is added by config alone."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate

from motionnet_pl.builders import build_module
from motionnet_pl.config.compose import CONF_DIR
from motionnet_pl.losses.base import LossTerm
from motionnet_pl.train import train
from tests.helpers import run_app

BASE = {"cls", "state", "motion"}
ALL = BASE | {"spatial", "fg_temporal", "bg_temporal"}
CONSISTENCY = {
    "spatial": "motionnet_pl.losses.consistency.SpatialConsistencyLoss",
    "fg_temporal": "motionnet_pl.losses.consistency.ForegroundTemporalLoss",
    "bg_temporal": "motionnet_pl.losses.consistency.BackgroundTemporalLoss",
}
WEIGHTS = {"spatial": 15.0, "fg_temporal": 2.5, "bg_temporal": 0.1}

# row -> (model target suffix, loss terms, MGDA on, max_epochs, lr, milestones, pairs):
# the release's four schedules (SPEC section 4).
SINGLE = (45, 0.002, [10, 20, 30, 40], False)
PAIRS = (45, 0.0016, [10, 20, 30, 40], True)
TABLE1 = {
    "t1_static": ("static.StaticModel", BASE, False, *SINGLE),
    "t1_lstm": ("motionnet.MotionNet", BASE, False, *SINGLE),
    "t1_motionnet": ("motionnet.MotionNet", BASE, False, *SINGLE),
    "t1_spatial": ("motionnet.MotionNet", BASE | {"spatial"}, False, *PAIRS),
    "t1_fg_temporal": ("motionnet.MotionNet", BASE | {"fg_temporal"}, False, *PAIRS),
    "t1_bg_temporal": ("motionnet.MotionNet", BASE | {"bg_temporal"}, False, *PAIRS),
    "t1_all": ("motionnet.MotionNet", ALL, False, *PAIRS),
    "t1_mgda": ("motionnet.MotionNet", BASE, True, 70, 0.002, [20, 40, 50, 65], False),
    "t1_all_mgda": ("motionnet.MotionNet", ALL, True, 70, 0.002, [20, 40, 50, 60], True),
}
# row -> (state head, relative offsets, J.S. with class, J.S. with state, J.S. min norm);
# the paper's Table 6. In the release one switch turns all three J.S. rules on or off.
TABLE6 = {
    "t6_1": (False, True, True, False, 0.2),
    "t6_2": (True, False, True, True, 0.2),
    "t6_3": (True, True, False, False, None),
    "t6_4": (True, True, True, False, 0.2),
    "t6_5": (True, True, False, True, 0.2),
    "t6_6": (True, True, True, True, 0.2),
}


def compose_row(experiment: str, row: str | None = None, *extra: str):
    GlobalHydra.instance().clear()
    overrides = [f"experiment={experiment}", *([f"row={row}"] if row else []), *extra]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True)


def sweep_rows(cfg) -> list[str]:
    return cfg.hydra.sweeper.params["row"].split(",")


def live_terms(cfg) -> set[str]:
    return {k for k, v in cfg.loss.terms.items() if v is not None}


def test_table1_sweeps_every_row():
    cfg = compose_row("paper_table1")
    assert sweep_rows(cfg) == list(TABLE1)
    for row in TABLE1:
        assert (Path(CONF_DIR) / "row" / f"{row}.yaml").is_file()


@pytest.mark.parametrize("row", list(TABLE1))
def test_table1_row_composes_to_its_settings(row):
    model, terms, mgda, epochs, lr, milestones, pairs = TABLE1[row]
    cfg = compose_row("paper_table1", row)
    assert list(cfg.optim.scheduler.milestones) == milestones
    assert cfg.data.pairs == pairs
    assert cfg.test_checkpoint == "last"  # the release tests the last epoch's model
    # The resolved optimizer and scheduler: the release's sequence, each decay one epoch early.
    opt = instantiate(cfg.optim.optimizer)(params=[torch.nn.Parameter(torch.zeros(1))])
    sched = instantiate(cfg.optim.scheduler)(optimizer=opt)
    rates = []
    for _ in range(epochs):
        rates.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    want = [lr * 0.5 ** sum(m <= k + 1 for m in milestones) for k in range(epochs)]
    assert rates == pytest.approx(want, rel=1e-12)
    assert rates[milestones[0] - 2] == lr and rates[milestones[0] - 1] == pytest.approx(lr / 2)
    assert cfg.model._target_ == f"motionnet_pl.models.{model}"
    assert live_terms(cfg) == terms
    for name in terms - BASE:
        assert cfg.loss.terms[name]._target_ == CONSISTENCY[name]
        assert cfg.loss.terms[name].weight == WEIGHTS[name]
    assert ("mgda" in cfg.optim) == mgda
    if mgda:
        assert cfg.optim.mgda.task_weights.cls == 2.0
    assert cfg.trainer.max_epochs == epochs
    assert cfg.optim.optimizer.lr == lr
    assert cfg.logger.tags.table == "1" and cfg.logger.tags.row == cfg.method_name
    assert cfg.table == "1" and cfg.row == cfg.method_name
    if row == "t1_static":
        assert not cfg.train and not cfg.baseline_static
    if row == "t1_lstm":
        assert "lstm" in cfg.model.backbone._target_.lower()


def test_table6_sweeps_every_row():
    assert sweep_rows(compose_row("paper_table6")) == list(TABLE6)


@pytest.mark.parametrize("row", list(TABLE6))
def test_table6_row_composes_to_its_settings(row):
    state_head, relative, js_cls, js_state, min_norm = TABLE6[row]
    cfg = compose_row("paper_table6", row)
    assert cfg.postprocess.min_norm == min_norm
    assert list(cfg.optim.scheduler.milestones) == SINGLE[2] and not cfg.data.pairs
    assert cfg.optim.optimizer.lr == SINGLE[1] and cfg.trainer.max_epochs == SINGLE[0]
    assert cfg.optim.scheduler.timing == "release" and cfg.test_checkpoint == "last"
    assert cfg.model.heads.get("use_state", True) == state_head
    assert ("state" in live_terms(cfg)) == state_head
    assert cfg.model.heads.get("relative", True) == relative
    assert cfg.postprocess.use_class == js_cls
    assert cfg.postprocess.use_state == js_state
    assert cfg.logger.tags.table == "6" and cfg.logger.tags.row == cfg.method_name
    assert cfg.table == "6" and cfg.row == cfg.method_name
    assert "mgda" not in cfg.optim


def test_the_row_without_jitter_suppression_zeroes_nothing():
    from motionnet_pl.models.postprocess import suppress_jitter

    cfg = compose_row("paper_table6", "t6_3")
    disp = torch.full((1, 20, 2, 4, 4), 0.001)  # 1 s norm 0.028 m: <= 0.2 m, all background
    cls = torch.zeros(1, 5, 4, 4)
    cls[:, 0] = 1.0
    state = torch.zeros(1, 2, 4, 4)
    state[:, 0] = 1.0
    kept = suppress_jitter(disp.cumsum(1), cls, state, **cfg.postprocess)
    torch.testing.assert_close(kept, disp.cumsum(1))
    on = compose_row("paper_table6", "t6_6")
    assert not suppress_jitter(disp.cumsum(1), cls, state, **on.postprocess).any()


def test_direct_regression_row_builds_a_head_that_is_not_cumulated():
    cfg = compose_row(
        "paper_table6", "t6_2", "data.grid.x_range=[-2.0,2.0]", "data.grid.y_range=[-2.0,2.0]"
    )
    net = instantiate(cfg.model).eval()
    out = net(torch.zeros(1, 5, 13, 16, 16))
    assert out.relative is False
    assert torch.equal(out.absolute_disp(), out.disp)


class ScaledMotion(LossTerm):
    """A user's own term: mean |predicted offset|, for the add-a-term-by-config check."""

    def __init__(self, weight: float = 1.0, name: str = "mine", task: str | None = None):
        super().__init__(name, weight, task)

    def forward(self, outputs, batch):
        return outputs.disp.abs().mean()


def test_a_users_own_term_is_added_by_config_without_touching_the_module():
    cfg = compose_row(
        "paper_table1",
        "t1_all_mgda",
        "+loss.terms.mine._target_=tests.config.test_tables.ScaledMotion",
        "+loss.terms.mine.weight=0.5",
        "+loss.terms.mine.task=motion",
    )
    HydraConfig.instance().set_config(cfg)
    module = build_module(cfg)
    names = {t.name: t for t in module.loss_terms}
    assert isinstance(names["mine"], ScaledMotion) and names["mine"].weight == 0.5
    assert names["mine"].task == "motion"
    assert module.needs_pair  # the temporal terms ask for train pairs


def pair_batches(n: int = 2) -> list[dict]:
    """In-memory train pairs on a 16 x 16 grid, the second clip 0.25 m further along x."""
    from tests.helpers import tiny_batch

    out = []
    for k in range(n):
        batch = tiny_batch()
        batch["instance"][:, 4:8, 4:8] = 3 + k
        batch["sensor_to_global"] = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
        pair = tiny_batch()
        pair["instance"] = batch["instance"].clone()
        pair["sensor_to_global"] = batch["sensor_to_global"].clone()
        pair["sensor_to_global"][:, 0, 3] = 0.25
        batch["pair"] = pair
        out.append(batch)
    return out


@pytest.mark.parametrize("row", ["t1_all", "t1_all_mgda"])
def test_rows_with_all_terms_train_from_their_config(row):
    """The config-built module of the row takes optimiser steps on train pairs (no data app)."""
    import lightning as L

    cfg = compose_row(
        "paper_table1",
        row,
        "data.grid.x_range=[-2.0,2.0]",
        "data.grid.y_range=[-2.0,2.0]",
        "metrics.border=2",  # the default 8 leaves no cell of 16 x 16
    )
    HydraConfig.instance().set_config(cfg)
    module = build_module(cfg)
    assert module.needs_pair
    trainer = L.Trainer(
        max_steps=2,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        limit_val_batches=0,
        accumulate_grad_batches=2 if row == "t1_all_mgda" else 1,
        gradient_clip_val=1.0,
    )
    before = [p.detach().clone() for p in module.parameters()]
    loader = torch.utils.data.DataLoader(pair_batches(4), batch_size=None)
    trainer.fit(module, train_dataloaders=loader)
    logged = trainer.callback_metrics
    for name in ("spatial", "fg_temporal", "bg_temporal"):
        assert torch.isfinite(logged[f"train/loss_{name}"])
    if row == "t1_all_mgda":
        total = sum(logged[f"train/mgda_scale_{t}"].item() for t in ("cls", "state", "motion"))
        assert total == pytest.approx(1.0, abs=1e-5)
    assert any(
        not torch.equal(a, b.detach()) for a, b in zip(before, module.parameters(), strict=True)
    )


# Slow: importing the session fixture `home` into this module builds the smoke home a second
# time in a full run (pytest keeps one fixture cache per defining module).
@pytest.mark.slow
def test_all_terms_with_mgda_train_one_batch_on_the_smoke_data(home, tmp_path):  # noqa: F811
    overrides = [
        f"data.root={home}/data_cache/synthetic/world_v2_s0_n3",
        "data.synthetic.num_scenes=3",
        "data.synthetic.duration_s=3.5",
        "data.grid.x_range=[-8.0,8.0]",
        "data.grid.y_range=[-8.0,8.0]",
        "data.batch_size=1",
        "metrics.border=2",
        "trainer.fast_dev_run=1",
        "trainer.accelerator=cpu",
        "trainer.enable_progress_bar=false",
        "~logger",
        f"paths.root_dir={home}",
        f"paths.output_dir={tmp_path}",
        "callbacks.model_checkpoint.dirpath=null",
    ]
    cfg = compose_row("paper_table1", "t1_all_mgda", *overrides)
    HydraConfig.instance().set_config(cfg)
    results = train(cfg)
    assert "table" in results
    for key in (
        "train/mgda_scale_cls",
        "train/mgda_scale_state",
        "train/mgda_scale_motion",
        "train/loss_spatial",
        "train/loss_fg_temporal",
        "train/loss_bg_temporal",
    ):
        assert key in results, f"{key} not logged; have {sorted(results)}"
    total = sum(results[f"train/mgda_scale_{t}"] for t in ("cls", "state", "motion"))
    assert total == pytest.approx(1.0, abs=1e-5)


@pytest.mark.slow
def test_table1_multirun_gives_one_tagged_mlflow_run_per_row(home):  # noqa: F811
    from tests.helpers import mlflow_runs

    proc = run_app(
        "motionnet-train",
        home,
        "-m",
        "experiment=paper_table1",
        f"data.root={home}/data_cache/synthetic/world_v2_s0_n3",
        "data.synthetic.num_scenes=3",
        "data.synthetic.duration_s=3.5",
        "data.grid.x_range=[-8.0,8.0]",
        "data.grid.y_range=[-8.0,8.0]",
        "data.batch_size=1",
        "metrics.border=2",
        "trainer=cpu",
        "trainer.max_epochs=1",
        "+trainer.limit_train_batches=1",
        "+trainer.limit_val_batches=1",
        "+trainer.limit_test_batches=2",
        "trainer.enable_progress_bar=false",
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    _, runs = mlflow_runs(home, "motionnet-paper-table1")
    # The sweep's parent run (tag sweep=parent) groups the rows; it is no row itself.
    parents = [r for r in runs if r.data.tags.get("sweep") == "parent"]
    children = [r for r in runs if r.data.tags.get("sweep") != "parent"]
    assert len(parents) == 1
    assert {r.data.tags.get("mlflow.parentRunId") for r in children} == {parents[0].info.run_id}
    rows = {r.data.tags.get("row") for r in children if r.data.tags.get("table") == "1"}
    assert len(rows) == len(children) == len(TABLE1)
