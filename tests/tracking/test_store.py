"""The MLflow store: SQLite with a busy timeout, and a damaged store refused as it is."""

from __future__ import annotations

import pytest

from motionnet_pl.tracking.store import (
    TrackingError,
    prepare_tracking_store,
    sqlite_path,
    sqlite_uri_with_timeout,
)
from tests.helpers import run_main


def test_a_sqlite_uri_gets_a_busy_timeout_and_names_its_file(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    assert sqlite_path(uri) == tmp_path / "mlflow.db"
    assert sqlite_uri_with_timeout(uri, 7) == uri + "?timeout=7"
    assert sqlite_path("http://127.0.0.1:5000") is None


def test_a_file_that_is_not_a_database_is_named_and_left_as_it_is(tmp_path):
    db = tmp_path / "mlflow.db"
    db.write_bytes(b"not a database, but someone's runs")
    with pytest.raises(TrackingError, match=r"mlflow.db: not a usable MLflow SQLite store"):
        prepare_tracking_store(f"sqlite:///{db}", "motionnet")
    assert db.read_bytes() == b"not a database, but someone's runs"


def test_the_train_app_refuses_a_damaged_store_in_one_line(monkeypatch, capsys, tmp_path):
    from motionnet_pl import train

    db = tmp_path / "runs" / "mlflow.db"
    db.parent.mkdir()
    db.write_bytes(b"\x00" * 64)
    argv = ["motionnet-train", "experiment=smoke"]
    code, _, err = run_main(monkeypatch, capsys, train.main, argv, home=tmp_path)
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert "mlflow.db: not a usable MLflow SQLite store" in err
    assert db.read_bytes() == b"\x00" * 64
    assert not (tmp_path / "data_cache").exists()  # refused before any data was written
