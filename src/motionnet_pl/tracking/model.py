"""The trained network as an MLflow model (weights and architecture in plain data)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from motionnet_pl.tracking.runs import is_rank_zero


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


def log_mlflow_model(
    logger: Any, net: torch.nn.Module, input_shape: tuple[int, int, int, int], out_dir: Path
) -> str | None:
    """Log ``net`` as an MLflow model (artifact ``model``) with a signature; returns its URI.

    ``input_shape`` is ``(T, Z, H, W)`` of one clip; the example input is one empty BEV of that
    shape. Saved as ``pt2`` (``torch.export``: no pickle), loadable with
    ``mlflow.pytorch.load_model("runs:/<run id>/model")`` (a module returning the packed
    tensor of ``PackedMotionNet``) and with ``mlflow.pyfunc.load_model``.
    """
    run_id = getattr(logger, "run_id", None)
    if run_id is None or not is_rank_zero():
        return None
    import shutil

    import mlflow
    import mlflow.pytorch
    import numpy as np
    from mlflow.models import infer_signature

    packed = PackedMotionNet(net).eval()
    param = next(net.parameters(), None)
    example = torch.zeros((1, *input_shape), device=None if param is None else param.device)
    with torch.no_grad():
        output = packed(example)
    signature = infer_signature(example.cpu().numpy(), output.cpu().numpy())
    path = out_dir / "mlflow_model"
    shutil.rmtree(path, ignore_errors=True)
    # Explicit requirements: MLflow's inference of them loads the model in a subprocess (slow).
    mlflow.pytorch.save_model(
        packed,
        str(path),
        signature=signature,
        input_example=np.zeros((1, *input_shape), dtype=np.float32),
        pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "motionnet-pl"],
        serialization_format="pt2",
    )
    logger.experiment.log_artifacts(run_id, str(path), "model")
    return f"runs:/{run_id}/model"
