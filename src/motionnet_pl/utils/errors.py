"""Turn the platform's own errors into one clear line instead of a traceback wall."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any


def user_error_types() -> tuple[type[BaseException], ...]:
    """Errors that mean bad input or config, reported without a traceback."""
    from motionnet_pl.checkpoints import CheckpointError
    from motionnet_pl.schema import ConfigError
    from motionnet_pl.utils.tracking import TrackingError

    types: list[type[BaseException]] = [
        CheckpointError,
        ConfigError,
        TrackingError,
        FileNotFoundError,
    ]
    try:
        from motionnet_pl.data.cache import CacheError

        types.append(CacheError)
    except ImportError:
        pass
    try:
        from motionnet_pl.data.nuscenes import NuScenesFormatError

        types.append(NuScenesFormatError)
    except ImportError:
        pass
    return tuple(types)


def in_multirun() -> bool:
    """Whether this code runs as one job of a Hydra multirun."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - no Hydra context: not a multirun
        return False


def friendly_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator for console entry points: known errors print ``error: ...`` and exit 2.

    In a multirun job the error is printed and raised on instead: Hydra then records that job
    as failed and goes on with the others (a ``SystemExit`` inside a joblib worker would abort
    the whole batch, killing the jobs still running), and reports the failure at the end.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except user_error_types() as err:
            print(f"error: {err}", file=sys.stderr)
            if in_multirun():
                raise
            sys.exit(2)

    return wrapper
