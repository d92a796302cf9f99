"""Running a Hydra app (``motionnet-train``, ``motionnet-eval``): the config is checked before
Hydra opens or writes anything, and bad input is one line ``error: ...``, exit 2.

An app is a task function ``task(cfg)`` and ``main()`` calling ``run_hydra_app(task, name)``;
this is the only wrapper a Hydra app needs (it applies ``hydra.main`` itself).
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig

from motionnet_pl.builders import validate_job_config
from motionnet_pl.config.compose import CONF_DIR
from motionnet_pl.config.resolvers import register_resolvers
from motionnet_pl.errors import (
    ConfigError,
    fail,
    hydra_error_types,
    in_multirun,
    one_line,
    user_error_types,
)
from motionnet_pl.tracking.store import check_tracking_uri
from motionnet_pl.tracking.sweep import fail_open_sweeps, resolved_logger


def check_sweep(config: DictConfig) -> None:
    """Before the parent run is opened (``check_before_start``): the launcher
    and sweeper import, the sweep's config (its values before the swept keys are set)
    passes ``validate_job_config``, and its MLflow store can be reached."""
    from hydra._internal.utils import _locate  # get_class, without its error log

    choices = dict(config.hydra.runtime.choices)
    for group in ("launcher", "sweeper"):
        target = str(config.hydra[group].get("_target_", ""))
        try:
            cls = _locate(target)
        except Exception as err:  # noqa: BLE001 - any import failure: name the plugin
            cause = str(err.__cause__ or err).splitlines()[0]
            raise ConfigError(
                f"hydra/{group}={choices.get(f'hydra/{group}')}: cannot import {target} "
                f"({cause}); install its Hydra plugin"
            ) from None
        if hasattr(cls, "check_config"):  # our Optuna sweeper: its search space
            cls.check_config(config)
    validate_job_config(config, require_values=False)
    logger = resolved_logger(config)
    if logger is not None:
        check_tracking_uri(logger["tracking_uri"])  # the parent run's store answers


def _compose_as_hydra(config_name: str, overrides: list[str]) -> Any:
    """The config Hydra is about to run, composed as the master config of a multirun (sweep
    overrides left for the sweeper; a run's config otherwise), set as the HydraConfig."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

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
    validated as the job would be (``builders.validate_job_config``). A multirun (``-m``, or a
    config setting ``hydra.mode=MULTIRUN``) is checked before its MLflow parent run is opened
    (``check_sweep``: launcher and sweeper import, the config's non-swept
    values); Hydra's callbacks cannot stop a sweep themselves (it turns their errors into
    warnings).
    """
    from hydra._internal.utils import get_args_parser
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    args, _ = get_args_parser().parse_known_args(argv)
    if args.help or args.hydra_help or args.info or args.shell_completion:
        return
    if args.config_path or args.config_dir:
        return  # another config tree: Hydra composes it itself
    cfg = _compose_as_hydra(args.config_name or config_name, list(args.overrides))
    try:
        if args.multirun or cfg.hydra.mode == RunMode.MULTIRUN:
            check_sweep(cfg)
        else:
            validate_job_config(cfg)  # before Hydra creates the job's folder and log
    finally:
        HydraConfig.instance().cfg = None  # Hydra sets the job's own


def job_errors(task: Callable[[DictConfig], Any]) -> Callable[[DictConfig], Any]:
    """``task``, whose user error (``errors.user_error_types``) is one line ``error: ...``.

    In a run it exits 2 from inside the job (a raised error would first get Hydra's own
    ``Error executing job ...`` line). In a multirun job it is printed and raised on: Hydra
    then records that job as failed and goes on with the others (a ``SystemExit`` inside a
    joblib worker would abort the whole batch, killing the jobs still running), and reports
    the failure at the end."""

    @functools.wraps(task)
    def job(cfg: DictConfig) -> Any:
        try:
            return task(cfg)
        except user_error_types() as err:
            if in_multirun():
                print(f"error: {err}", file=sys.stderr)
                raise
            fail(str(err))

    return job


def run_hydra_app(task: Callable[[DictConfig], Any], config_name: str) -> Any:
    """Run ``task`` as the Hydra app of config ``config_name`` on the command line
    (``sys.argv``); returns what Hydra returns.

    A user error (``errors.user_error_types``) is one line ``error: ...`` and exit 2; in a
    multirun job it is printed and raised on (``job_errors``), so the sweep goes on.
    Hydra's errors about the command line or the config (an unknown key, a bad override, an
    unknown config group option) are one line too, exit 2. ``HYDRA_FULL_ERROR=1`` keeps
    Hydra's own reporting (full tracebacks) and skips the check before the start.
    """
    import hydra

    register_resolvers()  # the configs' ${grid_cells:...} and the like, for the check too
    hydra_main = hydra.main(version_base="1.3", config_path=CONF_DIR, config_name=config_name)(
        job_errors(task)
    )
    if os.environ.get("HYDRA_FULL_ERROR") == "1":
        return hydra_main()
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises instead of printing and exiting 1
    try:
        check_before_start(config_name, sys.argv[1:])
        return hydra_main()
    except Exception as err:
        fail_open_sweeps(err)  # a multirun stopped by a launcher or sweeper error
        if isinstance(err, (*hydra_error_types(), *user_error_types())):
            fail(one_line(err))
        raise
    finally:
        os.environ.pop("HYDRA_FULL_ERROR", None)
