"""The MLflow store: where it is (URI and its source), a reachable check, SQLite with a busy
timeout created once under a file lock, and the process's tracking URI kept as it was."""

from __future__ import annotations

import contextlib
import os
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from motionnet_pl.errors import ConfigError, UserError

SQLITE_TIMEOUT_S = 60


# --------------------------------------------------------------------------------- MLflow
def sqlite_uri_with_timeout(uri: str, timeout_s: int = SQLITE_TIMEOUT_S) -> str:
    """``sqlite:///x.db`` -> ``sqlite:///x.db?timeout=60``: writers wait for a lock held by
    another job instead of failing with 'database is locked'."""
    if not uri.startswith("sqlite:///") or "timeout=" in uri:
        return uri
    return f"{uri}{'&' if '?' in uri else '?'}timeout={timeout_s}"


def sqlite_path(uri: str) -> Path | None:
    if not uri.startswith("sqlite:///"):
        return None
    return Path(uri[len("sqlite:///") :].split("?", 1)[0])


def prepare_tracking_store(
    uri: str, experiment_name: str | None = None, artifact_location: str | None = None
) -> str:
    """Create the store (schema migrations) and the experiment once, under a file lock, so
    jobs starting together do not race; returns the URI to use (SQLite: with a busy timeout)."""
    db = sqlite_path(uri)
    if db is None:
        return uri
    uri = sqlite_uri_with_timeout(uri)
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient
    from sqlalchemy.exc import SQLAlchemyError

    from motionnet_pl.utils.locks import file_lock

    with file_lock(db.with_name(db.name + ".lock"), f"the MLflow store {db}"):
        try:
            client = MlflowClient(tracking_uri=uri)
            if experiment_name and client.get_experiment_by_name(experiment_name) is None:
                client.create_experiment(experiment_name, artifact_location=artifact_location)
        except (SQLAlchemyError, MlflowException) as err:
            cause = (str(getattr(err, "orig", None) or err).splitlines() or [""])[0][:200]
            raise TrackingError(
                f"{db}: not a usable MLflow SQLite store ({cause}); it is left as it is: "
                "move it away or point logger.tracking_uri at another store"
            ) from None
    return uri


class TrackingError(UserError, RuntimeError):
    """The MLflow tracking store cannot be used."""


TRACKING_URI_ENV = "MLFLOW_TRACKING_URI"


@contextlib.contextmanager
def tracking_env_kept() -> Iterator[None]:
    """Restore ``MLFLOW_TRACKING_URI`` as it was on leaving the block: Lightning's MLFlowLogger
    sets it for the whole process (``mlflow.set_tracking_uri``), which would send a later run
    in the same process (a notebook, a test session) and the apps it starts to this store."""
    before = os.environ.get(TRACKING_URI_ENV)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(TRACKING_URI_ENV, None)
        else:
            os.environ[TRACKING_URI_ENV] = before


def resolve_tracking_uri(uri: str | None) -> str:
    """``logger.tracking_uri``, or ``MLFLOW_TRACKING_URI`` when the config gives none."""
    if uri:
        return str(uri)
    if os.environ.get(TRACKING_URI_ENV):
        return os.environ[TRACKING_URI_ENV]
    raise ConfigError(
        f"config logger.tracking_uri=null and {TRACKING_URI_ENV} is not set: give a tracking "
        "URI (e.g. sqlite:///runs/mlflow.db) or drop the MLflow logger (logger=csv, ~logger)"
    )


def _uri_source(uri: str) -> str:
    """How a tracking URI was given, for error messages."""
    if os.environ.get(TRACKING_URI_ENV) == uri:
        return f"{TRACKING_URI_ENV}={uri!r} (environment)"
    return f"logger.tracking_uri={uri!r}"


def check_tracking_uri(uri: str, timeout: float = 5.0) -> None:
    """Fail before any training when the tracking store cannot be reached.

    ``sqlite:///path`` needs a writable folder; ``http(s)://`` needs a server that answers.
    """
    if uri.startswith("sqlite:///"):
        path = Path(uri[len("sqlite:///") :])
        path.parent.mkdir(parents=True, exist_ok=True)
        return
    if uri.startswith(("http://", "https://")):
        try:
            with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout):
                return
        except (urllib.error.URLError, OSError) as err:
            raise TrackingError(
                f"{_uri_source(uri)} cannot be reached ({err}); start the server "
                "(see README 'Experiment tracking') or point logger.tracking_uri elsewhere"
            ) from None
