"""Turn the platform's own errors into one clear line instead of a traceback wall.

Every console script goes through here: ``friendly_errors`` (the task or ``main`` function),
``ArgumentParser`` (argparse tools: defaults in ``--help``, a bad argument as one line) and
``run_hydra_app`` (the Hydra apps: Hydra's own composition errors as one line too). Each prints
``error: ...`` on stderr and exits with status 2. Errors that are not bad input (bugs) keep
their traceback.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from typing import Any, NoReturn

EXIT_BAD_INPUT = 2


def user_error_types() -> tuple[type[BaseException], ...]:
    """Errors that mean bad input or config, reported without a traceback."""
    from motionnet_pl.checkpoints.loader import CheckpointError
    from motionnet_pl.config.schema import ConfigError
    from motionnet_pl.tracking.store import TrackingError

    types: list[type[BaseException]] = [
        CheckpointError,
        ConfigError,
        TrackingError,
        FileNotFoundError,
        NotADirectoryError,
        PermissionError,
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


def hydra_error_types() -> tuple[type[BaseException], ...]:
    """Hydra's and OmegaConf's errors about a command line or a config (not bugs)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:  # the Optuna sweeper plugin's bad search space, where the plugin is installed
        from hydra_plugins.motionnet_optuna.sweeper import SearchSpaceError
    except ImportError:
        return (HydraException, OmegaConfBaseException)
    return (HydraException, OmegaConfBaseException, SearchSpaceError)


def one_line(err: BaseException) -> str:
    """The error's message on one line (Hydra's and OmegaConf's span several)."""
    skip = ("full_key:", "object_type", "reference_type", "Set the environment variable")
    lines = [ln.strip() for ln in str(err).split("Config search path:")[0].splitlines()]
    kept = [ln for ln in lines if ln and not ln.startswith(skip)]
    return "; ".join(kept) or type(err).__name__


def fail(message: str) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(EXIT_BAD_INPUT)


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
            if in_multirun():
                print(f"error: {err}", file=sys.stderr)
                raise
            fail(str(err))

    return wrapper


class ArgumentParser(argparse.ArgumentParser):
    """argparse for our tools: ``--help`` shows every default; a bad or missing argument is one
    line ``error: ...`` (naming the tool's ``--help``) and exit 2."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def _add_action(self, action: argparse.Action) -> argparse.Action:
        # An option without help text still shows its default.
        if action.help is None and action.option_strings and action.default is not None:
            action.help = "(default: %(default)s)"
        return super()._add_action(action)

    def error(self, message: str) -> NoReturn:
        fail(f"{self.prog}: {message} (see {self.prog} --help)")


def _compose_as_hydra(config_name: str, overrides: list[str]) -> Any:
    """The config Hydra is about to run, composed as the master config of a multirun (sweep
    overrides left for the sweeper; a run's config otherwise), set as the HydraConfig."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from motionnet_pl.config.compose import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = GlobalHydra.instance().hydra.compose_config(
            config_name, overrides, run_mode=RunMode.MULTIRUN, with_log_configuration=False
        )
    HydraConfig.instance().set_config(cfg)
    return cfg


def check_before_start(config_name: str, argv: list[str]) -> None:
    """What Hydra gives no hook for: refuse a bad config before anything is opened or written
    (Hydra writes the job's folder, ``.hydra/`` and log before the task function starts).

    A run, and ``--cfg``/``-c`` (which prints the config without running the job), are
    validated as the job would be (``train.validate_job_config``). A multirun (``-m``, or a
    config setting ``hydra.mode=MULTIRUN``) is checked before its MLflow parent run is opened
    (``callbacks.check_sweep``: launcher and sweeper import, the config's non-swept values);
    Hydra's callbacks cannot stop a sweep themselves (it turns their errors into warnings).
    """
    from hydra._internal.utils import get_args_parser
    from hydra.types import RunMode

    args, _ = get_args_parser().parse_known_args(argv)
    if args.help or args.hydra_help or args.info or args.shell_completion:
        return
    if args.config_path or args.config_dir:
        return  # another config tree: Hydra composes it itself
    from hydra.core.hydra_config import HydraConfig

    from motionnet_pl.builders import validate_job_config

    cfg = _compose_as_hydra(args.config_name or config_name, list(args.overrides))
    try:
        if args.multirun or cfg.hydra.mode == RunMode.MULTIRUN:
            from motionnet_pl.tracking.sweep import check_sweep

            check_sweep(cfg)
        else:
            validate_job_config(cfg)  # before Hydra creates the job's folder and log
    finally:
        HydraConfig.instance().cfg = None  # Hydra sets the job's own


def run_hydra_app(hydra_main: Callable[[], Any], config_name: str) -> Any:
    """Run a ``@hydra.main`` function; Hydra's errors about the command line or the config
    (an unknown key, a bad override, an unknown config group option) become one line, exit 2.
    ``HYDRA_FULL_ERROR=1`` keeps Hydra's own reporting (full tracebacks)."""
    if os.environ.get("HYDRA_FULL_ERROR") == "1":
        return hydra_main()
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises instead of printing and exiting 1
    try:
        check_before_start(config_name, sys.argv[1:])
        return hydra_main()
    except Exception as err:
        from motionnet_pl.tracking.sweep import fail_open_sweeps

        fail_open_sweeps(err)  # a multirun stopped by a launcher or sweeper error
        if isinstance(err, (*hydra_error_types(), *user_error_types())):
            fail(one_line(err))
        raise
    finally:
        os.environ.pop("HYDRA_FULL_ERROR", None)
