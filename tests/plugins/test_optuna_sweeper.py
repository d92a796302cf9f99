"""Our Optuna sweeper plugin (plugins/hydra_plugins/motionnet_optuna): the search space, the
ask-and-tell loop over a launcher, the results file; a 4-trial search end to end (slow)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from hydra_plugins.motionnet_optuna.sweeper import (
    RESULTS_FILE,
    OptunaSweeper,
    check_keys_exist,
    dimension,
    override_text,
    search_space,
)
from omegaconf import OmegaConf

from tests.helpers import compose_train

# SearchSpaceError is a ValueError; the tests match on ValueError because Hydra's plugin scan
# executes the plugin module again (a new class object) each time it looks for plugins.


def parse(text: str):
    return OverridesParser.create().parse_overrides([text])[0]


def test_dimensions_from_hydras_override_grammar():
    d = dimension(parse("a=choice(2,4,8)"))
    assert (d.kind, d.choices) == ("categorical", [2, 4, 8])
    d = dimension(parse("a=range(1,4)"))
    assert (d.kind, d.choices) == ("categorical", [1, 2, 3])
    d = dimension(parse("a=interval(0.5,2.0)"))
    assert (d.kind, d.low, d.high, d.log) == ("float", 0.5, 2.0, False)
    d = dimension(parse("a=tag(log,interval(1e-4,1e-2))"))
    assert (d.kind, d.low, d.high, d.log) == ("float", 1e-4, 1e-2, True)
    d = dimension(parse("a=tag(int,interval(1,5))"))
    assert (d.kind, d.low, d.high) == ("int", 1, 5)
    with pytest.raises(ValueError, match="a: a log interval needs low > 0"):
        dimension(parse("a=tag(log,interval(0,1))"))
    with pytest.raises(ValueError, match="interval needs low < high"):
        dimension(parse("a=interval(2.0,1.0)"))


def test_override_text_round_trips_through_hydras_parser():
    for value in (0.00123, 4, True, None, "stpn_late", "a b"):
        assert parse(override_text("k", value)).value() == value


def test_search_space_takes_the_command_line_over_the_config():
    dims, fixed = search_space({"x": "choice(1,2)", "y": "interval(0.0,1.0)"}, ["x=3,4", "z=1"])
    assert {d.key: d.choices for d in dims if d.kind == "categorical"} == {"x": [3, 4]}
    assert fixed == ["z=1"]
    with pytest.raises(ValueError, match="no parameter to search"):
        search_space({}, ["z=1"])


def test_a_searched_key_that_does_not_exist_is_refused():
    cfg = compose_train("hparams_search=optuna")
    dims, _ = search_space(dict(cfg.hydra.sweeper.params), [])
    check_keys_exist(cfg, dims)  # the shipped search space is valid
    bad, _ = search_space({"optim.optimizer.lrr": "choice(1,2)"}, [])
    with pytest.raises(ValueError, match="params.optim.optimizer.lrr: no such config key"):
        check_keys_exist(cfg, bad)
    group, _ = search_space({"model/backbone": "choice(stpn,stpn_late)", "+new": "choice(1)"}, [])
    check_keys_exist(cfg, group)  # a config group and an added key are fine


class FakeLauncher:
    """Runs 'jobs' in-process: value = (lr - 0.003)^2, from each job's overrides."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.batches: list[tuple[int, list[list[str]]]] = []
        self.fail_at = fail_at

    def launch(self, batch, initial_job_idx):
        self.batches.append((initial_job_idx, [list(b) for b in batch]))
        rets = []
        for i, overrides in enumerate(batch):
            lr = float(dict(o.split("=", 1) for o in overrides)["lr"])
            ret = JobReturn(overrides=list(overrides), status=JobStatus.COMPLETED)
            ret._return_value = (lr - 0.003) ** 2
            if initial_job_idx + i == self.fail_at:
                ret.status, ret._return_value = JobStatus.FAILED, RuntimeError("job broke")
            rets.append(ret)
        return rets


def make_sweeper(tmp_path, launcher, **kw):
    sweeper = OptunaSweeper(params={"lr": "interval(0.001,0.01)"}, **kw)
    sweeper.config = OmegaConf.create(
        {"lr": 0.002, "optimized_metric": "m", "hydra": {"sweep": {"dir": str(tmp_path)}}}
    )
    sweeper.launcher = launcher
    sweeper.hydra_context = SimpleNamespace(config_loader=None)
    sweeper.validate_batch_is_legal = lambda batch: None
    return sweeper


def test_the_loop_numbers_jobs_as_trials_and_writes_the_best(tmp_path):
    import optuna

    launcher = FakeLauncher()
    sampler = optuna.samplers.RandomSampler(seed=0)
    make_sweeper(tmp_path, launcher, n_trials=5, n_jobs=2, sampler=sampler).sweep(["z=1"])
    assert [(i, len(b)) for i, b in launcher.batches] == [(0, 2), (2, 2), (4, 1)]
    assert all(b[-1] == "z=1" for _, batch in launcher.batches for b in batch)
    lrs = [float(b[0].split("=")[1]) for _, batch in launcher.batches for b in batch]
    values = [(lr - 0.003) ** 2 for lr in lrs]
    results = OmegaConf.load(tmp_path / RESULTS_FILE)
    best = min(range(5), key=values.__getitem__)
    assert results.best_trial == best and results.best_value == pytest.approx(values[best])
    assert results.best_params.lr == pytest.approx(lrs[best])
    assert [results.trials[str(i)] for i in range(5)] == pytest.approx(values)


def test_a_failed_trial_stops_the_search_with_its_error(tmp_path):
    sweeper = make_sweeper(tmp_path, FakeLauncher(fail_at=1), n_trials=4)
    with pytest.raises(RuntimeError, match="job broke"):
        sweeper.sweep([])
    assert not (tmp_path / RESULTS_FILE).exists()


def test_settings_are_checked():
    with pytest.raises(ValueError, match="direction='up'"):
        OptunaSweeper(direction="up")
    with pytest.raises(ValueError, match="n_trials and n_jobs"):
        OptunaSweeper(n_trials=0)
    cfg = compose_train("hparams_search=optuna", "optimized_metric=null")
    with pytest.raises(ValueError, match="optimized_metric=null"):
        OptunaSweeper.check_config(cfg)


@pytest.mark.slow  # four smoke trainings
def test_a_four_trial_search_on_the_smoke_world_is_one_parent_with_a_tagged_best(tmp_path):
    from mlflow.tracking import MlflowClient

    from tests.helpers import run_app

    proc = run_app(
        "motionnet-train",
        tmp_path,
        "hparams_search=optuna",
        "debug=smoke",
        "hydra.sweeper.n_trials=4",
        "baseline_static=false",
        "log_mlflow_model=false",
        "callbacks.bev_figures.num_val=0",
        "callbacks.bev_figures.num_test=0",
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlflow.db")
    exp = client.get_experiment_by_name("motionnet")
    runs = client.search_runs([exp.experiment_id])
    (parent,) = [r for r in runs if r.data.tags.get("sweep") == "parent"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert parent.info.status == "FINISHED" and len(children) == 4
    assert sorted(r.data.tags["job_num"] for r in children) == ["0", "1", "2", "3"]
    values = {r.info.run_id: r.data.metrics["val/err_slow_mean"] for r in children}
    best = [r for r in children if r.data.tags.get("best_trial") == "true"]
    assert len(best) == 1 and values[best[0].info.run_id] == pytest.approx(min(values.values()))
    assert parent.data.tags["best_trial_run_id"] == best[0].info.run_id
    assert float(parent.data.tags["best_value"]) == pytest.approx(min(values.values()))
    lrs = {r.data.params["optim.optimizer.lr"] for r in children}
    assert len(lrs) == 4  # four different learning rates were tried
