"""The Python API: load a trained network and predict on a clip, a cache or a stream of sweeps.

    from motionnet_pl.deploy.api import load

    model = load("runs/train/DATE/checkpoints/last.ckpt")   # or load(run_id=..., tracking_uri=...)
    pred = model.predict(bev)                                # bev [T, Z, H, W] or [B, T, Z, H, W]
    for pred in model.predict_cache("data_cache/.../f5_g8.0", split="test"): ...
    for out in model.predict_stream(sweeps): ...             # (points, sensor_to_global, time)

Every network ``checkpoints.load_network`` builds works here (any backbone of ``conf/model``, a
plugin's, the authors' files); the grid, frames and jitter suppression are those the checkpoint
carries. Input of another grid or frame count than the checkpoint's is refused in one line.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from motionnet_pl.checkpoints.loader import LoadedNetwork, load_network
from motionnet_pl.data.clips import ClipSettings
from motionnet_pl.deploy.streaming import StreamingPrediction, StreamingPredictor
from motionnet_pl.models.postprocess import suppress_jitter


@dataclass
class Prediction:
    """The predictions for a batch of clips (CPU tensors; the grid of the checkpoint).

    disp:    float32 [B, S, 2, H, W] absolute displacement to each future step (S = 20 steps of
             0.05 s), metres, jitter-suppressed; channel 0 is x (axis H).
    cls:     int64 [B, H, W] predicted class (0 background, 1 vehicle, 2 pedestrian,
             3 bicycle, 4 others).
    state:   int64 [B, H, W] predicted motion state (0 static, 1 moving).
    clip_id: the cache's clip names (``predict_cache``), else None.

    The same fields as ``MotionNetModule.predict_step`` gives ``trainer.predict``.
    """

    disp: torch.Tensor
    cls: torch.Tensor
    state: torch.Tensor
    clip_id: list[str] | None = None


class MotionNetModel:
    """A trained network with the settings its checkpoint carries; build it with ``load``.

    ``loaded``: the ``checkpoints.loader.LoadedNetwork`` (``net`` in eval mode on CPU,
    ``config`` carried, ``fmt``); ``settings``: its ``ClipSettings`` (grid, frames, spacing).
    """

    def __init__(self, loaded: LoadedNetwork) -> None:
        self.loaded = loaded
        self.net = loaded.net.eval()
        # An older checkpoint without a config: the defaults, with the network's frame count.
        frames = getattr(getattr(self.net, "backbone", None), "num_frames", None)
        carried = bool((loaded.config or {}).get("data"))
        self.settings: ClipSettings = loaded.clip_settings(
            **({} if carried or frames is None else {"num_frames": frames})
        )
        self.jitter = loaded.jitter()

    @property
    def config(self) -> dict[str, Any] | None:
        """The config the checkpoint carried (``checkpoints.loader.checkpoint_config``)."""
        return self.loaded.config

    def predict(self, bev: torch.Tensor | np.ndarray) -> Prediction:
        """Predict for ``bev``: occupancy ``[T, Z, H, W]`` (one clip) or ``[B, T, Z, H, W]``,
        float or bool, oldest frame first, on the checkpoint's grid."""
        bev = torch.as_tensor(bev)
        given = list(bev.shape)
        if bev.dim() == 4:
            bev = bev.unsqueeze(0)
        if bev.dim() != 5 or tuple(bev.shape[1:]) != self.settings.shape:
            raise ValueError(
                f"predict: bev must be [T, Z, H, W] or [B, T, Z, H, W] with T, Z, H, W = "
                f"{self.settings.shape} (the checkpoint's), got {given}"
            )
        with torch.inference_mode():
            out = self.net(bev.float())
            disp = suppress_jitter(
                out.absolute_disp(), out.cls, out.state, **self.jitter.as_kwargs()
            )
        return Prediction(disp=disp, cls=out.cls.argmax(dim=1), state=out.state.argmax(dim=1))

    def predict_cache(
        self, cache_dir: str | Path, split: str = "test", batch_size: int = 4
    ) -> Iterator[Prediction]:
        """Predict for every clip of ``split`` of a clip cache (``motionnet-data preprocess``),
        in the manifest's order, ``batch_size`` clips at a time; the cache's grid and frames
        must be the checkpoint's."""
        from motionnet_pl.data.cache_index import load_cache
        from motionnet_pl.data.dataset import ClipDataset, collate
        from motionnet_pl.data.grid import Grid

        manifest = load_cache(cache_dir)
        config = manifest["config"]
        self.loaded.check_input(
            Grid(**config["grid"]), int(config["num_frames"]), f"the cache {cache_dir}"
        )
        if split not in manifest["splits"]:
            raise ValueError(f"{cache_dir}: no split {split!r}; have {sorted(manifest['splits'])}")
        dataset = ClipDataset(cache_dir, split, manifest=manifest)
        for start in range(0, len(dataset), batch_size):
            batch = collate(
                [dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]
            )
            pred = self.predict(batch["bev"])
            pred.clip_id = list(batch["clip_id"])
            yield pred

    def streaming(self, **fast: Any) -> StreamingPredictor:
        """A ``StreamingPredictor`` of this network with its clip settings and jitter
        suppression; ``fast``: ``compile_for_inference`` options (default: fp32, no compile)."""
        options = {"precision": "fp32", "compile": False, **fast}
        return StreamingPredictor(self.net, self.settings, postprocess=self.jitter, fast=options)

    def predict_stream(
        self, sweeps: Iterable[tuple[np.ndarray, np.ndarray, int | None]], **fast: Any
    ) -> Iterator[StreamingPrediction]:
        """One ``StreamingPrediction`` per sweep ``(points [N, >=3] in its sensor frame, metres;
        sensor_to_global [4, 4]; timestamp)``, in the order given (``streaming``)."""
        predictor = self.streaming(**fast)
        for points, pose, timestamp in sweeps:
            yield predictor.push(points, pose, timestamp)


def load(
    path: str | Path | None = None,
    run_id: str | None = None,
    tracking_uri: str | None = None,
) -> MotionNetModel:
    """The network of a checkpoint file (ours or the authors'), or of MLflow run ``run_id``
    (its logged model, else its checkpoint artifact) in the store ``tracking_uri`` (default
    ``MLFLOW_TRACKING_URI``). Bad input is a ``UserError`` naming the file or run."""
    if (path is None) == (run_id is None):
        raise ValueError("load: give a checkpoint path or an MLflow run_id, one of them")
    if path is not None:
        return MotionNetModel(load_network(path))
    from motionnet_pl.tracking.model import run_model_checkpoint
    from motionnet_pl.tracking.store import resolve_tracking_uri

    uri = resolve_tracking_uri(tracking_uri)
    with tempfile.TemporaryDirectory(prefix="motionnet-run-") as tmp:
        local, _ = run_model_checkpoint(uri, run_id, tmp)
        return MotionNetModel(load_network(local))
