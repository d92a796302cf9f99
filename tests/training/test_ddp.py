"""DDP on the CPU (gloo): metric sync across processes and rank-zero logging of the train app.

The metric tests spawn two processes that join a gloo process group on a free port of
127.0.0.1, each updating ``MotionNetMetrics`` on its own shard of the clips; ``compute()`` on
every rank must give the result of one process that saw all clips.
"""

from __future__ import annotations

import copy
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from motionnet_pl.evaluation.metrics import MotionNetMetrics
from tests.helpers import app_env

WORLD = 2
BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def hand_clips() -> list[dict[str, torch.Tensor]]:
    """Three 4 x 4 clips, 2 future steps, every target static (zero motion, valid).

    Non-empty cells, their ground-truth class -> predicted class and 1 s error (metres):
    clip A: (0,0) bg->bg 1, (0,1) bg->bg 2; clip B: (1,1) vehicle->bg 3;
    clip C: (2,2) vehicle->vehicle 4, (3,3) bg->vehicle 10 (prediction (6, 8)).
    """
    cells = [
        [((0, 0), 0, 0, (1.0, 0.0)), ((0, 1), 0, 0, (0.0, 2.0))],
        [((1, 1), 1, 0, (3.0, 0.0))],
        [((2, 2), 1, 1, (0.0, 4.0)), ((3, 3), 0, 1, (6.0, 8.0))],
    ]
    clips = []
    for clip in cells:
        pred = torch.zeros(1, 2, 2, 4, 4)
        logits = torch.zeros(1, 5, 4, 4)
        cat = torch.zeros(1, 5, 4, 4)
        non_empty = torch.zeros(1, 4, 4, dtype=torch.bool)
        for (h, w), gt, predicted, (dx, dy) in clip:
            pred[0, -1, 0, h, w], pred[0, -1, 1, h, w] = dx, dy
            logits[0, predicted, h, w] = 1.0
            cat[0, gt, h, w] = 1.0
            non_empty[0, h, w] = True
        clips.append(
            {
                "pred_disp": pred,
                "cls_logits": logits,
                "target_disp": torch.zeros(1, 2, 2, 4, 4),
                "valid": torch.ones(1, 2, 4, 4, dtype=torch.bool),
                "cat": cat,
                "non_empty": non_empty,
            }
        )
    return clips


def random_clips(n: int = 5, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    """``n`` random 16 x 16 clips with 20 steps: static, slow and fast cells, soft and one-hot
    classes, invalid cells."""
    g = torch.Generator().manual_seed(seed)
    clips = []
    for _ in range(n):
        b, s, h, w = 2, 20, 16, 16
        speed = torch.rand(b, 1, 1, h, w, generator=g) * 12.0
        speed = torch.where(torch.rand(b, 1, 1, h, w, generator=g) < 0.4, 0.0, speed)
        steps = torch.linspace(0.05, 1.0, s).view(1, s, 1, 1, 1)
        direction = torch.nn.functional.normalize(torch.randn(b, 1, 2, h, w, generator=g), dim=2)
        target = speed * steps * direction
        pred = target + 0.3 * torch.randn(b, s, 2, h, w, generator=g)
        cls = torch.randint(0, 5, (b, h, w), generator=g)
        cat = torch.nn.functional.one_hot(cls, 5).permute(0, 3, 1, 2).float()
        soft = torch.rand(b, 1, h, w, generator=g) < 0.2
        cat = torch.where(soft, torch.full_like(cat, 0.2), cat)
        clips.append(
            {
                "pred_disp": pred,
                "cls_logits": torch.randn(b, 5, h, w, generator=g) + 2.0 * cat,
                "target_disp": target,
                "valid": torch.rand(b, s, h, w, generator=g) < 0.9,
                "cat": cat,
                "non_empty": torch.rand(b, h, w, generator=g) < 0.6,
            }
        )
    return clips


def compute(clips, border: int, **kwargs) -> dict[str, float]:
    metric = MotionNetMetrics(border=border, **kwargs)
    for clip in clips:
        metric.update(**clip)
    return {k: float(v) for k, v in metric.compute().items()}


def shard(clips: list, rank: int) -> list:
    """Uneven shards on purpose (rank 0 gets the first ceil(n/2) clips), as the last batch of
    an epoch gives them; list states of different lengths must still gather."""
    cut = (len(clips) + 1) // 2
    return clips[:cut] if rank == 0 else clips[cut:]


def _metric_worker(rank: int, port: int, out_dir: str) -> None:
    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=WORLD
    )
    try:
        results = {
            "hand": compute(shard(hand_clips(), rank), border=0),
            "random": compute(shard(random_clips(), rank), border=2),
        }
    finally:
        dist.destroy_process_group()
    Path(out_dir, f"rank{rank}.json").write_text(json.dumps(results))


@pytest.fixture(scope="module")
def ddp_results(tmp_path_factory) -> list[dict]:
    out = tmp_path_factory.mktemp("ddp")
    mp.spawn(_metric_worker, args=(free_port(), str(out)), nprocs=WORLD, join=True)
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(WORLD)]


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)


def test_hand_clips_pool_errors_and_confusion_over_both_processes(ddp_results):
    # Pooled errors [1, 2, 3, 4, 10]: mean 4, median 3 (per-rank means 2 and 7 would give 4.5).
    # Background 2 of 3 right, vehicle 1 of 2: MCA (2/3 + 1/2) / 2 = 7/12; clip accuracies
    # 1, 0, 1/2: OA 1/2.
    expected = {
        "err_static_mean": 4.0,
        "err_static_median": 3.0,
        "acc_background": 2 / 3,
        "acc_vehicle": 0.5,
        "mca": 7 / 12,
        "oa": 0.5,
    }
    single = compute(hand_clips(), border=0)
    for rank, results in enumerate(ddp_results):
        for key, value in expected.items():
            assert same(results["hand"][key], value), (rank, key, results["hand"][key], value)
        for key in ("err_slow_mean", "err_fast_median", "acc_pedestrian"):
            assert math.isnan(results["hand"][key]), (rank, key)
    for key, value in expected.items():
        assert same(single[key], value), (key, single[key], value)


def test_random_clips_under_ddp_equal_one_process_on_all_data(ddp_results):
    single = compute(random_clips(), border=2)
    assert all(math.isfinite(v) for v in single.values()), single  # every group populated
    for rank, results in enumerate(ddp_results):
        assert results["random"].keys() == single.keys()
        diff = {k: (results["random"][k], v) for k, v in single.items()}
        assert all(same(a, b) for a, b in diff.values()), (rank, diff)


def mgda_module():
    """MotionNetModule with the official MGDA hook (``optim=mgda``) on a 16 x 16 grid."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from motionnet_pl.builders import build_module
    from motionnet_pl.config.compose import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                "optim=mgda",
                "data.grid.x_range=[-2.0,2.0]",
                "data.grid.y_range=[-2.0,2.0]",
                "paths.root_dir=.",
                "paths.output_dir=.",
            ],
        )
    return build_module(cfg)


def mgda_batch(seed: int, b: int = 2, s: int = 20, h: int = 16, w: int = 16) -> dict:
    """A random batch (ARCHITECTURE.md "Batches") with moving foreground cells."""
    g = torch.Generator().manual_seed(seed)
    cls = torch.randint(0, 5, (b, h, w), generator=g)
    return {
        "bev": (torch.rand(b, 5, 13, h, w, generator=g) < 0.05).float(),
        "disp": torch.randn(b, s, 2, h, w, generator=g),
        "valid": torch.ones(b, s, h, w, dtype=torch.bool),
        "cat": torch.nn.functional.one_hot(cls, 5).permute(0, 3, 1, 2).float(),
        "non_empty": torch.rand(b, h, w, generator=g) < 0.5,
        "instance": torch.zeros(b, h, w, dtype=torch.long),
        "state": (cls > 0).long(),
        "sensor_to_global": torch.eye(4, dtype=torch.float64).expand(b, 4, 4).clone(),
    }


class _TrainingStep(torch.nn.Module):
    """``forward(batch) = training_step(batch)``, so that DDP wraps the MGDA step (as Lightning
    does in its strategy wrapper)."""

    def __init__(self, module) -> None:
        super().__init__()
        self.module = module

    def forward(self, batch: dict) -> torch.Tensor:
        return self.module.training_step(batch, 0)


def _mgda_worker(rank: int, port: int, out_dir: str) -> None:
    import warnings

    from torch.nn.parallel import DistributedDataParallel

    warnings.filterwarnings("ignore", message=".*self.log.*")  # no Trainer here: no logging
    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=WORLD
    )
    try:
        torch.manual_seed(0)
        module = mgda_module()
        batch = mgda_batch(seed=rank)
        # Expected: the mean over ranks of the gradient each rank's MGDA loss has alone.
        alone = copy.deepcopy(module)
        alone.training_step(copy.copy(batch), 0).backward()
        expected = [p.grad.clone() for p in alone.parameters()]
        for grad in expected:
            dist.all_reduce(grad)
            grad /= WORLD
        ddp = DistributedDataParallel(_TrainingStep(module))
        ddp(batch).backward()
        grad_err = max(
            float((p.grad - e).abs().max())
            for p, e in zip(module.parameters(), expected, strict=True)
        )
        torch.optim.Adam(module.parameters(), lr=0.002).step()
        flat = torch.cat([p.detach().reshape(-1) for p in module.parameters()])
        gathered = [torch.zeros_like(flat) for _ in range(WORLD)]
        dist.all_gather(gathered, flat)
        replica_diff = float((gathered[0] - gathered[1]).abs().max())
    finally:
        dist.destroy_process_group()
    Path(out_dir, f"mgda{rank}.json").write_text(
        json.dumps({"grad_err": grad_err, "replica_diff": replica_diff})
    )


@pytest.mark.slow  # two processes each build the full-size network
def test_one_mgda_step_under_ddp_averages_the_ranks_and_keeps_replicas_equal(tmp_path):
    """MGDA-UB under DDP: each rank solves its task scales on its own shard (its gradients
    against its own shared features, no collective), DDP then averages the scaled gradients
    once (the per-task ``autograd.grad`` calls do not fire the reducer), and both replicas
    take the same step."""
    mp.spawn(_mgda_worker, args=(free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    for rank in range(WORLD):
        result = json.loads((tmp_path / f"mgda{rank}.json").read_text())
        assert result["grad_err"] < 1e-5, (rank, result)
        assert result["replica_diff"] == 0.0, (rank, result)


@pytest.mark.slow  # two training processes end to end
def test_train_app_under_ddp_logs_once_from_rank_zero(tmp_path):
    """``trainer=ddp_cpu`` (2 gloo processes) on the smoke experiment: one MLflow run, one
    checkpoint folder, one table, and the val loss the two ranks agree on."""
    from mlflow.tracking import MlflowClient

    env = {**app_env(tmp_path), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            str(BIN / "motionnet-train"),
            "experiment=smoke",
            "trainer=ddp_cpu",
            "logger.experiment_name=ddp",
            "trainer.limit_train_batches=1",
            "trainer.limit_val_batches=1",
            # 4.5 s scenes: 2 val and 2 test clips by the release's walk, one per rank.
            "data.synthetic.duration_s=4.5",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # One table (rank 0's): one Static Model row and one per horizon below it.
    assert proc.stdout.count("| Static Model |") == 1 + 5, proc.stdout[-3000:]
    assert proc.stdout.count("| Static Model | 1.0 s |") == 1, proc.stdout[-3000:]

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlflow.db")
    runs = client.search_runs([client.get_experiment_by_name("ddp").experiment_id])
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    assert "val/loss" in runs[0].data.metrics and "test/oa" in runs[0].data.metrics
    artifacts = {a.path for a in client.list_artifacts(runs[0].info.run_id)}
    assert {"config_resolved.yaml", "eval_table.md", "checkpoints"} <= artifacts

    job_dirs = [p for p in (tmp_path / "runs" / "train").iterdir() if p.is_dir()]
    assert len(job_dirs) == 1, job_dirs
    ckpt_dirs = [p for p in (tmp_path / "runs" / "train").rglob("checkpoints") if p.is_dir()]
    assert ckpt_dirs == [job_dirs[0] / "checkpoints"]
    assert (job_dirs[0] / "checkpoints" / "last.ckpt").is_file()


def test_ddp_trainer_configs_compose_to_lightning_ddp_strategies():
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate
    from lightning.pytorch.strategies import DDPStrategy

    from motionnet_pl.config.compose import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        gpu = compose("train", overrides=["trainer=ddp", "trainer.sync_batchnorm=true"]).trainer
        cpu = compose("train", overrides=["trainer=ddp_cpu"]).trainer
    assert (gpu.accelerator, gpu.devices, gpu.sync_batchnorm) == ("gpu", 8, True)
    assert gpu.strategy.process_group_backend == "nccl"
    strategy = instantiate(cpu.strategy)
    assert isinstance(strategy, DDPStrategy) and strategy.process_group_backend == "gloo"
    assert (cpu.accelerator, cpu.devices) == ("cpu", 2)
