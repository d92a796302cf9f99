"""The paper's six tables as multiruns: every row (``row=table<N>/<name>``) composes to the
settings it stands for and to the names derived from its table and label, the old row names
compose as the new ones, one row (all consistency terms + MGDA, the heaviest) trains one batch on
the smoke data, and a user's own loss term is added by config alone."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from motionnet_pl.builders import build_module
from motionnet_pl.config.compose import CONF_DIR, compose_config
from motionnet_pl.losses.base import LossTerm
from motionnet_pl.train import train
from tests.helpers import run_app, smoke_world_overrides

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
    "static": ("static.StaticModel", BASE, False, *SINGLE),
    "lstm": ("motionnet.MotionNet", BASE, False, *SINGLE),
    "motionnet": ("motionnet.MotionNet", BASE, False, *SINGLE),
    "spatial": ("motionnet.MotionNet", BASE | {"spatial"}, False, *PAIRS),
    "fg_temporal": ("motionnet.MotionNet", BASE | {"fg_temporal"}, False, *PAIRS),
    "bg_temporal": ("motionnet.MotionNet", BASE | {"bg_temporal"}, False, *PAIRS),
    "all": ("motionnet.MotionNet", ALL, False, *PAIRS),
    "mgda": ("motionnet.MotionNet", BASE, True, 70, 0.002, [20, 40, 50, 65], False),
    "all_mgda": ("motionnet.MotionNet", ALL, True, 70, 0.002, [20, 40, 50, 60], True),
}
# row -> (state head, relative offsets, J.S. with class, J.S. with state, J.S. min norm);
# the paper's Table 6. In the release one switch turns all three J.S. rules on or off.
TABLE6 = {
    "no_state_head": (False, True, True, False, 0.2),
    "direct": (True, False, True, True, 0.2),
    "no_js": (True, True, False, False, None),
    "js_class": (True, True, True, False, 0.2),
    "js_state": (True, True, False, True, 0.2),
    "js_both": (True, True, True, True, 0.2),
}
# Tables 2-5: row -> the settings it changes (flattened key -> value).
TABLE2 = {
    f"frames_{t}": {"data.num_frames": t, "model.backbone.num_frames": t} for t in range(2, 8)
}
TABLE3 = {"none": {"data.sync": "none"}, "icp": {"data.sync": "icp"}, "gt": {"data.sync": "gt"}}
BACKBONES = "motionnet_pl.models.backbones"
TABLE4 = {
    "voxel": {
        "data.representation": "voxel",
        "model.backbone.encoder._target_": f"{BACKBONES}.encoders.VoxelEncoder",
    },
    "pillar": {
        "data.representation": "pillar",
        "model.backbone.encoder._target_": f"{BACKBONES}.encoders.PillarEncoder",
    },
    "bev": {"data.representation": "bev", "model.backbone._target_": f"{BACKBONES}.stpn.STPN"},
    **{
        f"scale_{s.replace('.', 'p').replace(',', '_')}": {
            "data.representation": "bev",
            "data.input_voxel_scale": [float(v) for v in s.split(",")],
            "model.backbone._target_": f"{BACKBONES}.encoders.InputAdapter",
            "model.backbone.encoder": None,
        }
        for s in ("1.0,1.0,0.5", "1.0,1.0,1.5", "0.5,0.5,0.5", "0.5,0.5,1.0", "0.5,0.5,1.5")
    },
}
# Table 5: row -> the model/backbone config it picks.
TABLE5 = {
    "early": "stpn_early",
    "mid": "stpn",
    "late": "stpn_late",
    "c3d": "stpn_c3d",
    "s3d": "stpn_s3d",
    "tsm": "stpn_tsm",
    "cs3d": "stpn_cs3d",
}
TABLES = {1: TABLE1, 2: TABLE2, 3: TABLE3, 4: TABLE4, 5: TABLE5, 6: TABLE6}
# The old row names (README, docs, users' scripts) and the rows they stand for.
OLD_NAMES = {f"t1_{r}": f"table1/{r}" for r in TABLE1} | {
    f"t6_{i}": f"table6/{r}" for i, r in enumerate(TABLE6, 1)
}


def compose_row(experiment: str, row: str | None = None, *extra: str):
    """The train config of ``experiment`` (one of its rows), set as the current HydraConfig."""
    return compose_config(
        "train", f"experiment={experiment}", *([f"row={row}"] if row else []), *extra
    )


def sweep_rows(cfg) -> list[str]:
    return cfg.hydra.sweeper.params["row"].split(",")


def live_terms(cfg) -> set[str]:
    return {k for k, v in cfg.loss.terms.items() if v is not None}


def resolved(cfg, key: str):
    value = OmegaConf.select(cfg, key, throw_on_missing=True)
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


@pytest.mark.parametrize("table", list(TABLES))
def test_each_table_sweeps_its_row_files_in_the_papers_order(table):
    cfg = compose_row(f"paper_table{table}")
    assert sweep_rows(cfg) == [f"table{table}/{r}" for r in TABLES[table]]
    files = sorted(p.stem for p in (Path(CONF_DIR) / "row" / f"table{table}").glob("*.yaml"))
    assert files == sorted(TABLES[table])
    assert cfg.hydra.mode is None  # -m runs the table; without it, one row


@pytest.mark.parametrize(("table", "row"), [(t, r) for t, rows in TABLES.items() for r in rows])
def test_every_row_is_named_from_its_table_and_label_and_follows_the_release(table, row):
    cfg = compose_row(f"paper_table{table}", f"table{table}/{row}")
    assert cfg.table == str(table)
    assert cfg.method_name == cfg.row == cfg.logger.tags.row
    assert cfg.logger.tags.table == str(table)
    assert cfg.logger.run_name == f"table{table}/{row}"
    assert cfg.task_name == f"paper_table{table}"
    assert cfg.logger.experiment_name == f"motionnet-paper-table{table}"
    assert cfg.optim.scheduler.timing == "release" and cfg.test_checkpoint == "last"


@pytest.mark.parametrize("table", list(TABLES))
def test_row_labels_are_distinct_within_a_table(table):
    labels = [compose_row(f"paper_table{table}", f"table{table}/{r}").row for r in TABLES[table]]
    assert len(set(labels)) == len(labels)


@pytest.mark.parametrize(("table", "rows"), [(2, TABLE2), (3, TABLE3), (4, TABLE4)])
def test_tables_2_to_4_rows_set_their_data_and_backbone(table, rows):
    for row, want in rows.items():
        cfg = compose_row(f"paper_table{table}", f"table{table}/{row}")
        assert {key: resolved(cfg, key) for key in want} == want, row
        assert list(cfg.optim.scheduler.milestones) == SINGLE[2] and not cfg.data.pairs


def test_table2_labels_give_the_frame_count():
    assert compose_row("paper_table2", "table2/frames_3").row == "MotionNet (3 frames)"


@pytest.mark.parametrize("row", list(TABLE5))
def test_table5_rows_pick_their_backbone(row):
    cfg = compose_row("paper_table5", f"table5/{row}")
    assert cfg.hydra.runtime.choices["model/backbone"] == TABLE5[row]
    assert cfg.model.backbone._target_ == f"{BACKBONES}.stpn.STPN"


@pytest.mark.parametrize(("old", "new"), list(OLD_NAMES.items()))
def test_the_old_row_names_compose_as_the_new_ones(old, new):
    experiment = f"paper_table{new[5]}"
    a, b = compose_row(experiment, old), compose_row(experiment, new)
    for cfg in (a, b):
        del cfg.logger.run_name  # the row as typed
        del cfg.hydra
    assert OmegaConf.to_container(a, resolve=True) == OmegaConf.to_container(b, resolve=True)


def test_table1_sweeps_every_row():
    cfg = compose_row("paper_table1")
    assert sweep_rows(cfg) == [f"table1/{r}" for r in TABLE1]
    for row in TABLE1:
        assert (Path(CONF_DIR) / "row" / "table1" / f"{row}.yaml").is_file()


@pytest.mark.parametrize("row", list(TABLE1))
def test_table1_row_composes_to_its_settings(row):
    model, terms, mgda, epochs, lr, milestones, pairs = TABLE1[row]
    cfg = compose_row("paper_table1", f"table1/{row}")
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
    if row == "static":
        assert not cfg.train and not cfg.baseline_static
    if row == "lstm":
        assert "lstm" in cfg.model.backbone._target_.lower()


def test_table6_sweeps_every_row():
    assert sweep_rows(compose_row("paper_table6")) == [f"table6/{r}" for r in TABLE6]


@pytest.mark.parametrize("row", list(TABLE6))
def test_table6_row_composes_to_its_settings(row):
    state_head, relative, js_cls, js_state, min_norm = TABLE6[row]
    cfg = compose_row("paper_table6", f"table6/{row}")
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

    cfg = compose_row("paper_table6", "table6/no_js")
    disp = torch.full((1, 20, 2, 4, 4), 0.001)  # 1 s norm 0.028 m: <= 0.2 m, all background
    cls = torch.zeros(1, 5, 4, 4)
    cls[:, 0] = 1.0
    state = torch.zeros(1, 2, 4, 4)
    state[:, 0] = 1.0
    kept = suppress_jitter(disp.cumsum(1), cls, state, **cfg.postprocess)
    torch.testing.assert_close(kept, disp.cumsum(1))
    on = compose_row("paper_table6", "table6/js_both")
    assert not suppress_jitter(disp.cumsum(1), cls, state, **on.postprocess).any()


def test_direct_regression_row_builds_a_head_that_is_not_cumulated():
    cfg = compose_row(
        "paper_table6",
        "table6/direct",
        "data.grid.x_range=[-2.0,2.0]",
        "data.grid.y_range=[-2.0,2.0]",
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
        "table1/all_mgda",
        "+loss.terms.mine._target_=tests.config.test_tables.ScaledMotion",
        "+loss.terms.mine.weight=0.5",
        "+loss.terms.mine.task=motion",
    )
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


@pytest.mark.parametrize("row", ["all", "all_mgda"])
def test_rows_with_all_terms_train_from_their_config(row):
    """The config-built module of the row takes optimiser steps on train pairs (no data app)."""
    import lightning as L

    cfg = compose_row(
        "paper_table1",
        f"table1/{row}",
        "data.grid.x_range=[-2.0,2.0]",
        "data.grid.y_range=[-2.0,2.0]",
        "metrics.border=2",  # the default 8 leaves no cell of 16 x 16
    )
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
        accumulate_grad_batches=2 if row == "all_mgda" else 1,
        gradient_clip_val=1.0,
    )
    before = [p.detach().clone() for p in module.parameters()]
    loader = torch.utils.data.DataLoader(pair_batches(4), batch_size=None)
    trainer.fit(module, train_dataloaders=loader)
    logged = trainer.callback_metrics
    for name in ("spatial", "fg_temporal", "bg_temporal"):
        assert torch.isfinite(logged[f"train/loss_{name}"])
    if row == "all_mgda":
        total = sum(logged[f"train/mgda_scale_{t}"].item() for t in ("cls", "state", "motion"))
        assert total == pytest.approx(1.0, abs=1e-5)
    assert any(
        not torch.equal(a, b.detach()) for a, b in zip(before, module.parameters(), strict=True)
    )


@pytest.mark.slow  # one batch of every term with MGDA through the train task
def test_all_terms_with_mgda_train_one_batch_on_the_smoke_data(home, tmp_path):
    overrides = [
        *smoke_world_overrides(home),
        "data.batch_size=1",
        "trainer.fast_dev_run=1",
        "trainer.accelerator=cpu",
        "trainer.enable_progress_bar=false",
        "~logger",
        f"paths.root_dir={home}",
        f"paths.output_dir={tmp_path}",
        "callbacks.model_checkpoint.dirpath=null",
    ]
    cfg = compose_row("paper_table1", "table1/all_mgda", *overrides)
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
def test_table1_multirun_gives_one_tagged_mlflow_run_per_row(home):
    from tests.helpers import mlflow_runs

    proc = run_app(
        "motionnet-train",
        home,
        "-m",
        "experiment=paper_table1",
        *smoke_world_overrides(home),
        "data.batch_size=1",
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
