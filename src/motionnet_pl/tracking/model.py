"""The trained network as an MLflow model (weights and architecture in plain data).

``log_mlflow_model`` logs it through ``mlflow.pytorch.log_model``: in MLflow 3 a logged model
of the run (``models:/<model id>``, also reachable as ``runs:/<run id>/model``), optionally
registered under a name in the model registry. The model directory holds the network exported
with ``torch.export`` (``data/model.pt2``, no pickle) for ``mlflow.pytorch`` / pyfunc /
``mlflow models serve``, and ``extra_files/motionnet.ckpt``: the weights and the config the
network was built from (``checkpoints.loader``'s format, read weights-only), from which
``motionnet-eval run_id=...`` and ``deploy.api`` rebuild it.
"""

from __future__ import annotations

import contextlib
import copy
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from motionnet_pl.tracking.runs import is_rank_zero

MODEL_NAME = "model"  # the logged model's name (``runs:/<run id>/model``)
MODEL_CHECKPOINT = "motionnet.ckpt"  # our checkpoint inside the model, under extra_files/


# ---------------------------------------------------------------------- the model as MLflow model
class PackedMotionNet(torch.nn.Module):
    """A network whose output is one tensor, for MLflow (pyfunc, ``mlflow models serve``).

    ``forward(bev [B, T, Z, H, W]) -> [B, 2 * S + 5 + 2, H, W]``: channels ``0 .. 2S-1`` are the
    relative offsets ``disp [B, S, 2, H, W]`` flattened (step-major, then x, y; metres),
    then the 5 class logits, then the 2 state logits. ``unpack`` splits it back.
    """

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        out = self.net(bev)
        return torch.cat([out.disp.flatten(1, 2), out.cls, out.state], dim=1)

    @staticmethod
    def unpack(packed: torch.Tensor, num_classes: int = 5, num_states: int = 2):
        """``MotionNetOutput`` from a packed output ``[B, 2 * S + 7, H, W]``."""
        from motionnet_pl.models.output import MotionNetOutput

        b, c, h, w = packed.shape
        steps2 = c - num_classes - num_states
        if steps2 <= 0 or steps2 % 2:
            raise ValueError(f"packed output has {c} channels; expected 2 * steps + 7")
        disp = packed[:, :steps2].reshape(b, steps2 // 2, 2, h, w)
        cls = packed[:, steps2 : steps2 + num_classes]
        return MotionNetOutput(disp=disp, cls=cls, state=packed[:, steps2 + num_classes :])


def write_model_checkpoint(net: torch.nn.Module, config: dict | None, path: Path) -> Path:
    """``net``'s weights (keys ``net.*``, as in a Lightning checkpoint of ``MotionNetModule``)
    and ``config`` (``checkpoints.loader.checkpoint_config``) as a weights-only checkpoint."""
    from motionnet_pl.checkpoints.loader import CONFIG_KEY

    state = {f"net.{k}": v.detach().cpu() for k, v in net.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": state, CONFIG_KEY: config}, path)
    return path


@contextlib.contextmanager
def _env(**values: str) -> Iterator[None]:
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def log_mlflow_model(
    logger: Any,
    net: torch.nn.Module,
    input_shape: tuple[int, int, int, int],
    out_dir: Path,
    config: dict | None = None,
    registered_model_name: str | None = None,
) -> str | None:
    """Log ``net`` as the MLflow model ``model`` of ``logger``'s run; returns its URI
    (``models:/<model id>``), None without a run or off rank zero.

    ``input_shape`` is ``(T, Z, H, W)`` of one clip; the signature and the example input are
    one empty BEV of that shape (batch 1: the exported graph takes batches of one). The graph
    is saved as ``pt2`` (``torch.export``: no pickle), loadable with
    ``mlflow.pytorch.load_model`` (a module returning the packed tensor of ``PackedMotionNet``)
    and ``mlflow.pyfunc.load_model``; ``config`` is stored beside it in ``motionnet.ckpt``.
    ``registered_model_name``: also register it in the model registry (a new version).
    """
    run_id = getattr(logger, "run_id", None)
    if run_id is None or not is_rank_zero():
        return None
    import mlflow
    import mlflow.pytorch
    import numpy as np
    from mlflow.models import infer_signature
    from mlflow.tracking._tracking_service.utils import _use_tracking_uri

    # A CPU copy: the exported graph is the deployment's, and the trained module stays put.
    packed = PackedMotionNet(copy.deepcopy(net).cpu()).eval()
    example = torch.zeros((1, *input_shape))
    with torch.no_grad():
        output = packed(example)
    signature = infer_signature(example.numpy(), output.numpy())
    ckpt = write_model_checkpoint(net, config, Path(out_dir) / "mlflow_model" / MODEL_CHECKPOINT)
    uri = getattr(logger, "_tracking_uri", None) or mlflow.get_tracking_uri()
    experiment_id = logger.experiment.get_run(run_id).info.experiment_id
    # The fluent API reads a process-wide store and experiment (the logged model's home, and
    # where its files go): the run's, for this call only.
    with _use_tracking_uri(uri), _env(MLFLOW_EXPERIMENT_ID=experiment_id):
        info = mlflow.pytorch.log_model(
            packed,
            name=MODEL_NAME,
            run_id=run_id,
            signature=signature,
            input_example=np.zeros((1, *input_shape), dtype=np.float32),
            # Explicit requirements: inferring them loads the model in a subprocess (slow).
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "motionnet-pl"],
            serialization_format="pt2",
            extra_files=[str(ckpt)],
            registered_model_name=registered_model_name,
            validate_serving_input=False,  # the export itself is the check
        )
    return info.model_uri


# ------------------------------------------------------------------ a run's model, as a file
def run_model_checkpoint(tracking_uri: str, run_id: str, dst: str | Path) -> tuple[Path, str]:
    """``(local checkpoint, what it is)`` of MLflow run ``run_id`` in the store ``tracking_uri``,
    downloaded under ``dst``: the ``motionnet.ckpt`` of the run's logged model ``model`` (the
    weights the run tested and deployed), else the run's ``checkpoints/*.ckpt`` artifact (the
    newest name; runs logged before the model carried its checkpoint).

    A store that is not there (a SQLite file that does not exist is not created), a run that
    is not in it, or a run with neither is a ``TrackingError`` naming the run and the store.
    """
    from mlflow.artifacts import download_artifacts
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from motionnet_pl.tracking.store import TrackingError, check_tracking_uri, sqlite_path

    db = sqlite_path(tracking_uri)
    if db is not None and not db.is_file():
        raise TrackingError(
            f"run_id={run_id}: no MLflow store at {db} (tracking URI {tracking_uri})"
        )
    check_tracking_uri(tracking_uri)
    client = MlflowClient(tracking_uri=tracking_uri)
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise TrackingError(
            f"run_id={run_id}: no such run in the MLflow store {tracking_uri}"
        ) from None
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    models = client.search_logged_models(
        [run.info.experiment_id], filter_string=f"source_run_id = '{run_id}'"
    )
    for model in sorted(models, key=lambda m: m.creation_timestamp, reverse=True):
        if model.name != MODEL_NAME:
            continue
        files = {f.path for f in client.list_logged_model_artifacts(model.model_id, "extra_files")}
        if f"extra_files/{MODEL_CHECKPOINT}" in files:
            local = download_artifacts(
                artifact_uri=f"{model.artifact_location}/extra_files/{MODEL_CHECKPOINT}",
                dst_path=str(dst),
                tracking_uri=tracking_uri,
            )
            return Path(local), f"the logged model models:/{model.model_id} of run {run_id}"
    ckpts = sorted(
        a.path for a in client.list_artifacts(run_id, "checkpoints") if a.path.endswith(".ckpt")
    )
    if ckpts:
        local = client.download_artifacts(run_id, ckpts[-1], str(dst))
        return Path(local), f"the checkpoint {ckpts[-1]} of run {run_id}"
    raise TrackingError(
        f"run_id={run_id} (run {run.info.run_name!r} in the store {tracking_uri}): no logged "
        f"model with {MODEL_CHECKPOINT} and no checkpoints/*.ckpt artifact to evaluate"
    )
