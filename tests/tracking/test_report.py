"""`motionnet-report` on a hand-built MLflow sweep: rows, paper rows, files, logged artifacts."""

from __future__ import annotations

import csv
import math

import pytest

from motionnet_pl.evaluation.paper import paper_row_for, paper_rows
from motionnet_pl.tracking.report import main, report_sweep

ERRORS = {
    "err_static_mean": 0.01,
    "err_static_median": 0.0,
    "err_slow_mean": 0.5,
    "err_slow_median": 0.25,
    "err_fast_mean": 2.0,
    "err_fast_median": 1.5,
}
ACCS = {
    "acc_background": 0.9,
    "acc_vehicle": 0.8,
    "acc_pedestrian": 0.7,
    "acc_others": 0.5,
    "mca": 0.725,
    "oa": 0.95,
}  # acc_bicycle not logged: the class was absent (NaN is never logged)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A SQLite store: one parent, two children (rows 'lr=1' MotionNet, 'lr=2' Other)."""
    from mlflow.tracking import MlflowClient

    tmp = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{tmp}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("sweepy", artifact_location=str(tmp / "artifacts"))
    parent = client.create_run(exp, tags={"sweep": "parent"}).info.run_id
    for row, method, scale in (("lr=1", "MotionNet", 1.0), ("lr=2", "Other", 2.0)):
        run = client.create_run(
            exp, tags={"mlflow.parentRunId": parent, "row": row, "method_name": method}
        ).info.run_id
        for key, value in {**ERRORS, **ACCS}.items():
            client.log_metric(run, f"test/{key}", value * scale)
        client.log_metric(run, "test/seconds_per_clip", 0.05)
        client.set_terminated(run)
    client.create_run(exp, tags={"row": "not in the sweep"})
    return client, uri, parent, tmp


def test_paper_rows_match_by_name_case_insensitively():
    assert paper_row_for(None, "motionnet") == "MotionNet"
    assert paper_row_for("seed=1", "MotionNet + MGDA") == "MotionNet + MGDA"
    assert paper_row_for("seed=1", "Other") is None
    assert paper_row_for("MotionNet + L_s + L_ft + L_bt") == "MotionNet + Ls + Lft + Lbt"
    assert paper_row_for("MotionNet + {L} + MGDA") == "MotionNet + {L} + MGDA"
    # The numbers of SPEC section 5 for the full model.
    full = paper_rows()["MotionNet + {L} + MGDA"]
    assert (full["err_static_mean"], full["err_fast_median"], full["mca"], full["oa"]) == (
        0.0201,
        0.6180,
        0.703,
        0.958,
    )


def test_report_has_one_row_per_child_plus_the_matching_paper_row(store, tmp_path):
    client, _, parent, _ = store
    result = report_sweep(client, parent, tmp_path / "out")
    assert list(result["rows"]) == ["lr=1", "lr=2", "MotionNet (paper)"]
    ours = result["rows"]["lr=2"]
    assert ours["err_fast_mean"] == pytest.approx(4.0)
    assert math.isnan(ours["acc_bicycle"])
    lines = result["table"].splitlines()
    assert lines[0].startswith("| Method | Static mean |")
    # lr=1: slow mean 0.5 m, MCA 72.5 %, bicycle absent -> '-', 0.05 s/clip.
    assert lines[2] == (
        "| lr=1 | 0.0100 | 0.0000 | 0.5000 | 0.2500 | 2.0000 | 1.5000 | 90.0 | 80.0 | 70.0 | - "
        "| 50.0 | 72.5 | 95.0 | 0.050 |"
    )
    assert lines[4].startswith("| MotionNet (paper) | 0.0256 | 0.0000 | 0.2565 | 0.0962 |")
    with result["paths"]["csv"].open() as fh:
        records = list(csv.DictReader(fh))
    assert [r["source"] for r in records] == ["ours", "ours", "paper"]
    assert float(records[1]["err_slow_median"]) == pytest.approx(0.5)
    assert records[0]["acc_bicycle"] == ""
    assert result["paths"]["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    logged = {a.path for a in client.list_artifacts(parent, "report")}
    assert logged == {"report/report.md", "report/report.csv", "report/report.png"}


def test_cli_finds_the_newest_sweep_of_an_experiment(store, tmp_path, capsys):
    _, uri, _, _ = store
    rc = main(["--tracking-uri", uri, "--experiment", "sweepy", "--out", str(tmp_path), "--no-log"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "| lr=1 |" in out and "| lr=2 |" in out and "not in the sweep" not in out
    assert (tmp_path / "report.md").is_file()


def test_cli_names_a_missing_experiment_and_store(store, tmp_path, capsys):
    _, uri, _, tmp = store
    assert main(["--tracking-uri", uri, "--experiment", "nope", "--out", str(tmp_path)]) == 2
    assert "'nope'" in capsys.readouterr().err
    missing = f"sqlite:///{tmp}/missing.db"
    assert main(["--tracking-uri", missing, "--experiment", "x", "--out", str(tmp_path)]) == 2
    assert "missing.db" in capsys.readouterr().err


def test_with_networks_each_runs_model_is_loaded_by_the_one_loader(store, tmp_path):
    """``--networks``: report.csv names each run's backbone and parameter count, from the
    network ``checkpoints.load_network`` rebuilds from the run's checkpoint; blank without."""
    import torch

    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import CONFIG_KEY, checkpoint_config
    from motionnet_pl.tracking.report import child_runs
    from tests.helpers import compose_train

    client, uri, parent, _ = store
    (first,) = [r for r in child_runs(client, parent) if r.data.tags["row"] == "lr=1"]
    cfg = compose_train("model=lstm", "data.grid.x_range=[-4,4]", "data.grid.y_range=[-4,4]")
    net = build_module(cfg).net
    path = tmp_path / "epoch000.ckpt"
    state = {f"net.{k}": v for k, v in net.state_dict().items()}
    torch.save({"state_dict": state, CONFIG_KEY: checkpoint_config(cfg)}, path)
    client.log_artifact(first.info.run_id, str(path), "checkpoints")
    out = tmp_path / "out"
    assert (
        main(
            ["--tracking-uri", uri, "--parent", parent, "--out", str(out), "--no-log", "--networks"]
        )
        == 0
    )
    with (out / "report.csv").open() as fh:
        records = list(csv.DictReader(fh))
    assert [(r["method"], r["backbone"]) for r in records] == [
        ("lr=1", type(net.backbone).__name__),
        ("lr=2", ""),  # no model, no checkpoint
        ("MotionNet (paper)", ""),
    ]
    assert int(records[0]["parameters"]) == sum(p.numel() for p in net.parameters())
