"""MLflow calls that outlast a locked store: SQLite's ``database is locked`` is retried.

MLflow sets SQLite's busy timeout to 20 s on every session it opens (overriding the
``?timeout=`` of our URI), so a writer holding the lock longer (another job committing, a UI
query, a backup) fails a call with ``database is locked``. ``RetryingClient`` wraps an
``MlflowClient``: every call that fails so is tried again, with growing pauses, for up to
``LOCK_RETRY_S`` in all; the failed attempt rolled back, so a retried write is written once.
Training waits while the store is locked and goes on when it is free: no metric, param, tag or
artifact is lost. Other errors are raised at once.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

LOCK_RETRY_S = 900.0  # how long one call keeps retrying a locked store, in seconds
_PAUSES_S = (0.2, 0.5, 1.0, 2.0, 5.0)  # between attempts (the last one repeats)
_LOCKED = ("database is locked", "database table is locked")


def is_lock_error(err: BaseException) -> bool:
    """True for SQLite's busy/locked error, however MLflow or SQLAlchemy wrap it."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if any(text in str(e) for text in _LOCKED):
            return True
        e = e.__cause__ or e.__context__
    return False


def retry_locked(fn: Callable[..., Any], *args: Any, retry_s: float = LOCK_RETRY_S, **kw: Any):
    """``fn(*args, **kw)``, tried again while it fails because the store is locked, for up to
    ``retry_s`` seconds in all (then the lock error is raised)."""
    start = time.monotonic()
    attempt = 0
    while True:
        try:
            return fn(*args, **kw)
        except Exception as err:
            waited = time.monotonic() - start
            if not is_lock_error(err) or waited >= retry_s:
                raise
            pause = _PAUSES_S[min(attempt, len(_PAUSES_S) - 1)]
            if attempt == 0:
                log.warning(
                    "the MLflow store is locked by another writer (%s); %s waits and retries "
                    "for up to %.0f s",
                    type(err).__name__,
                    getattr(fn, "__name__", "the call"),
                    retry_s,
                )
            attempt += 1
            time.sleep(min(pause, max(0.0, retry_s - waited)))


class RetryingClient:
    """An ``MlflowClient`` whose public methods go through ``retry_locked``; everything else
    (attributes, private helpers) is the client's own."""

    def __init__(self, client: Any, retry_s: float = LOCK_RETRY_S) -> None:
        self._client = client
        self._retry_s = float(retry_s)

    @property
    def wrapped(self) -> Any:
        """The ``MlflowClient`` itself."""
        return self._client

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._client, name)
        if name.startswith("_") or not callable(attr):
            return attr

        @functools.wraps(attr)
        def call(*args: Any, **kwargs: Any) -> Any:
            return retry_locked(attr, *args, retry_s=self._retry_s, **kwargs)

        return call


def retry_logger_calls(logger: Any, retry_s: float = LOCK_RETRY_S) -> Any:
    """Make an ``MLFlowLogger``'s store calls (metrics, params, tags, artifacts, run status,
    through its ``experiment`` client) retry a locked store; returns the logger."""
    client = getattr(logger, "_mlflow_client", None)
    if client is not None and not isinstance(client, RetryingClient):
        logger._mlflow_client = RetryingClient(client, retry_s)
    return logger
