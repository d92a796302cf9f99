"""``OptunaSweeper``: each batch asks Optuna for trials, launches them as Hydra jobs (through
the configured launcher, so the jobs are ordinary multirun jobs: ``hydra.job.num`` = trial
number), and tells Optuna the value each job returned.

Search space: ``hydra.sweeper.params`` (and sweep overrides on the command line) in Hydra's
override grammar: ``choice(2, 4, 8)`` and ``range(1, 4)`` are categorical, ``interval(a, b)``
is a float (``tag(int, interval(a, b))`` an int; Hydra reads interval ends as floats),
``tag(log, interval(...))`` samples on a log scale. Every key must exist in the config
(``+key`` adds one) or name a config group; a missing key is refused before the first trial.

When the study ends, ``<sweep dir>/optimization_results.yaml`` holds the best trial (number,
value, parameters) and every trial's value.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, Override, RangeSweep
from hydra.plugins.sweeper import Sweeper
from omegaconf import DictConfig, OmegaConf

try:  # motionnet-pl's apps report a UserError as one line, exit 2
    from motionnet_pl.errors import UserError
except ImportError:  # the plugin installed without motionnet-pl: no such reporting

    class UserError(Exception):  # type: ignore[no-redef]
        """Stand-in base of ``SearchSpaceError`` where motionnet-pl is not installed."""


log = logging.getLogger(__name__)

RESULTS_FILE = "optimization_results.yaml"


class SearchSpaceError(UserError, ValueError):
    """The search space or the sweeper's settings cannot be used."""


@dataclass
class OptunaSweeperConf:
    """``hydra.sweeper`` of ``hydra/sweeper=optuna``."""

    _target_: str = "hydra_plugins.motionnet_optuna.sweeper.OptunaSweeper"
    direction: str = "minimize"  # minimize | maximize
    n_trials: int = 20
    n_jobs: int = 1  # trials launched together (parallel with a parallel launcher)
    study_name: str | None = None
    storage: str | None = None  # an Optuna storage URL (sqlite:///...) to keep or resume a study
    # An Optuna sampler, e.g. {_target_: optuna.samplers.TPESampler, seed: 1}; null: TPE.
    sampler: Any = None
    params: dict[str, str] = field(default_factory=dict)


def register() -> None:
    ConfigStore.instance().store(
        group="hydra/sweeper", name="optuna", node=OptunaSweeperConf, provider="motionnet-pl"
    )


@dataclass
class Dimension:
    """One searched key: how to ask a trial for its value."""

    key: str
    kind: str  # categorical | int | float
    choices: list[Any] = field(default_factory=list)
    low: float = 0.0
    high: float = 0.0
    log: bool = False

    def suggest(self, trial: Any) -> Any:
        if self.kind == "categorical":
            return trial.suggest_categorical(self.key, self.choices)
        if self.kind == "int":
            return trial.suggest_int(self.key, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.key, float(self.low), float(self.high), log=self.log)


def dimension(override: Override) -> Dimension:
    """The search dimension of one sweep override (``key=choice(...)`` etc.)."""
    key = override.get_key_element()
    value = override.value()
    if isinstance(value, ChoiceSweep):
        return Dimension(key, "categorical", choices=list(override.sweep_iterator()))
    if isinstance(value, RangeSweep):
        return Dimension(key, "categorical", choices=list(override.sweep_iterator()))
    if isinstance(value, IntervalSweep):
        tags = set(value.tags or ())
        kind = "int" if "int" in tags else "float"
        if not value.start < value.end:
            raise SearchSpaceError(f"hydra.sweeper.params.{key}: interval needs low < high")
        if "log" in tags and value.start <= 0:
            raise SearchSpaceError(f"hydra.sweeper.params.{key}: a log interval needs low > 0")
        return Dimension(key, kind, low=value.start, high=value.end, log="log" in tags)
    raise SearchSpaceError(f"hydra.sweeper.params.{key}: not a search dimension")


def override_text(key: str, value: Any) -> str:
    """``key=value`` in Hydra's override grammar (strings quoted, numbers as Python writes them)."""
    if isinstance(value, str):
        return f"{key}='{value}'" if "'" not in value else f'{key}="{value}"'
    if value is None:
        return f"{key}=null"
    if isinstance(value, bool):
        return f"{key}={str(value).lower()}"
    return f"{key}={value!r}"


def check_keys_exist(config: DictConfig, dims: list[Dimension]) -> None:
    """Refuse a searched key that is neither in the config nor a config group."""
    choices = dict(OmegaConf.select(config, "hydra.runtime.choices", default=None) or {})
    missing = object()
    for dim in dims:
        key = dim.key
        if key.startswith("+") or key in choices:
            continue
        if OmegaConf.select(config, key.lstrip("~"), default=missing) is missing:
            raise SearchSpaceError(
                f"hydra.sweeper.params.{key}: no such config key (use +{key} to add one)"
            )


def search_space(params: dict[str, str], arguments: list[str]) -> tuple[list[Dimension], list[str]]:
    """(dimensions, fixed overrides) from ``hydra.sweeper.params`` and the command line."""
    texts = [f"{k}={v}" for k, v in params.items()] + list(arguments)
    overrides = OverridesParser.create().parse_overrides(texts)
    dims: dict[str, Dimension] = {}
    fixed: list[str] = []
    for override in overrides:
        if override.is_sweep_override():
            dim = dimension(override)
            dims[dim.key] = dim  # the command line wins over the config's params
        else:
            fixed.append(override.input_line)
    if not dims:
        raise SearchSpaceError("hydra.sweeper.params: no parameter to search")
    return list(dims.values()), fixed


def check_search(config: DictConfig, dims: list[Dimension]) -> None:
    """The search can run: every searched key exists, ``optimized_metric`` is set."""
    check_keys_exist(config, dims)
    if config.get("optimized_metric", "") is None:
        raise SearchSpaceError(
            "optimized_metric=null: an Optuna search needs the result key to optimize "
            "(e.g. optimized_metric=val/loss)"
        )


class OptunaSweeper(Sweeper):
    """Ask-and-tell Optuna study over Hydra jobs (see the module docstring)."""

    def __init__(
        self,
        direction: str = "minimize",
        n_trials: int = 20,
        n_jobs: int = 1,
        study_name: str | None = None,
        storage: str | None = None,
        sampler: Any = None,
        params: dict[str, str] | None = None,
    ) -> None:
        if direction not in ("minimize", "maximize"):
            raise SearchSpaceError(
                f"hydra.sweeper.direction={direction!r}: expected minimize or maximize"
            )
        if n_trials < 1 or n_jobs < 1:
            raise SearchSpaceError("hydra.sweeper.n_trials and n_jobs: expected >= 1")
        self.direction = direction
        self.n_trials = int(n_trials)
        self.n_jobs = int(n_jobs)
        self.study_name = study_name
        self.storage = storage
        self.sampler_cfg = sampler
        self.params = dict(params or {})
        self.config: DictConfig | None = None
        self.launcher: Any = None
        self.hydra_context: Any = None

    @staticmethod
    def check_config(config: DictConfig) -> None:
        """Refuse a search that cannot run, from the composed master config alone (called
        before the sweep starts, where the app does: motionnet_pl.tracking.sweep.check_sweep)."""
        params = config.hydra.sweeper.get("params")
        params = OmegaConf.to_container(params) if OmegaConf.is_config(params) else {}
        arguments = [str(o) for o in config.hydra.overrides.task]
        check_search(config, search_space(params, arguments)[0])

    def setup(self, *, hydra_context: Any, task_function: Any, config: DictConfig) -> None:
        from hydra.core.plugins import Plugins

        self.config = config
        self.hydra_context = hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def _sampler(self) -> Any:
        import optuna

        if self.sampler_cfg is None:
            return optuna.samplers.TPESampler()
        if isinstance(self.sampler_cfg, optuna.samplers.BaseSampler):
            return self.sampler_cfg  # Hydra instantiated it with the sweeper
        from hydra.utils import instantiate

        return instantiate(self.sampler_cfg)

    def sweep(self, arguments: list[str]) -> Any:
        import optuna

        assert self.config is not None and self.launcher is not None
        dims, fixed = search_space(self.params, arguments)
        check_search(self.config, dims)
        # Compose one job of the search before any trial: a bad value fails here.
        first = [override_text(d.key, d.choices[0] if d.choices else d.low) for d in dims]
        self.validate_batch_is_legal([first + fixed])

        study = optuna.create_study(
            direction=self.direction,
            sampler=self._sampler(),
            study_name=self.study_name,
            storage=self.storage,
            load_if_exists=self.storage is not None,
        )
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        job_idx = 0
        returns: list[Any] = []
        while job_idx < self.n_trials:
            trials = [study.ask() for _ in range(min(self.n_jobs, self.n_trials - job_idx))]
            batch = [[override_text(d.key, d.suggest(t)) for d in dims] + fixed for t in trials]
            results = self.launcher.launch(batch, initial_job_idx=job_idx)
            for trial, ret in zip(trials, results, strict=True):
                try:
                    value = ret.return_value  # raises the job's error when it failed
                except Exception:
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
                    raise
                if value is None:
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
                    raise SearchSpaceError(
                        f"trial {trial.number} returned no value: set optimized_metric"
                    )
                study.tell(trial, float(value))
            job_idx += len(batch)
            returns.append(results)
        self._write_results(study, sweep_dir)
        return returns

    def _write_results(self, study: Any, sweep_dir: Path) -> None:
        best = study.best_trial
        results = {
            "name": "optuna",
            "direction": self.direction,
            "best_trial": best.number,
            "best_value": best.value,
            "best_params": dict(best.params),
            "trials": {str(t.number): t.value for t in study.trials},
        }
        tmp = sweep_dir / f".{RESULTS_FILE}.tmp"
        OmegaConf.save(OmegaConf.create(results), tmp)
        tmp.replace(sweep_dir / RESULTS_FILE)
        log.info("best trial %d: %s = %s", best.number, best.params, best.value)
