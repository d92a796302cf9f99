"""Training guards: a non-finite loss stops the run with the step and batch named; the RNG
states travel in the checkpoint so a resumed run draws what the uninterrupted one would."""

from __future__ import annotations

import logging
import random
from typing import Any

import torch
from lightning.pytorch.callbacks import Callback

log = logging.getLogger(__name__)


class NonFiniteLossError(RuntimeError):
    """A training loss that is NaN or inf under ``policy: stop`` (or too many in a row)."""


class RNGStateCallback(Callback):
    """Saves the torch and Python RNG states with each checkpoint and restores them on resume,
    so whatever draws random numbers after a resume (dropout, augmentation) draws the same."""

    def state_dict(self) -> dict[str, Any]:
        # random.getstate() is ints, a tuple and None/float: the weights-only loader reads it.
        state: dict[str, Any] = {"torch": torch.get_rng_state(), "python": random.getstate()}
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            state["cuda"] = torch.cuda.get_rng_state_all()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        torch.set_rng_state(state["torch"])
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
        if "cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------- non-finite losses
class NonFiniteLossGuard(Callback):
    """Checks every training loss; a NaN/inf one is reported with the batch's clip ids.

    ``policy="skip"``: the gradients are dropped before the optimizer step (no weight update,
    no optimizer-state update), the event is logged as a warning, counted in
    ``train/nonfinite_skipped`` and kept in ``events`` (saved in checkpoints);
    ``max_consecutive`` skips in a row stop the run. ``policy="stop"``: ``NonFiniteLossError``
    before the step is applied (the run ends FAILED; the last checkpoint is intact).

    The check reads one scalar per step from the device (the decision needs it on the host).
    """

    def __init__(self, policy: str = "skip", max_consecutive: int = 20) -> None:
        if policy not in ("skip", "stop"):
            raise ValueError(f"callbacks.nonfinite.policy={policy!r}: expected skip or stop")
        self.policy = policy
        self.max_consecutive = int(max_consecutive)
        self.events: list[dict[str, Any]] = []
        self._clip_ids: list[str] = []
        self._bad = False
        self._consecutive = 0

    @staticmethod
    def _ids(batch: Any) -> list[str]:
        if not isinstance(batch, dict):
            return []
        ids = [str(c) for c in batch.get("clip_id", [])]
        pair = batch.get("pair")
        if isinstance(pair, dict):
            ids += [f"{c} (pair)" for c in pair.get("clip_id", [])]
        return ids

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._clip_ids += self._ids(batch)

    def on_before_backward(self, trainer, pl_module, loss: torch.Tensor) -> None:
        if not bool(torch.isfinite(loss.detach()).all()):
            self._bad = True
            self._loss = float(loss.detach().float().sum())

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        if not self._bad:
            self._consecutive = 0
            self._clip_ids = []
            return
        event = {
            "step": int(trainer.global_step),
            "epoch": int(trainer.current_epoch),
            "loss": str(self._loss),
            "clip_ids": list(self._clip_ids),
        }
        self._bad, self._clip_ids = False, []
        self.events.append(event)
        self._consecutive += 1
        message = (
            f"non-finite training loss {event['loss']} at step {event['step']} (epoch "
            f"{event['epoch']}), batch clips: {', '.join(event['clip_ids']) or '<no clip ids>'}"
        )
        if self.policy == "stop" or self._consecutive > self.max_consecutive:
            why = "policy=stop" if self.policy == "stop" else f"{self._consecutive} in a row"
            raise NonFiniteLossError(f"{message}; stopping ({why}), the step was not applied")
        log.warning("%s; step skipped (callbacks.nonfinite.policy=skip)", message)
        for group in optimizer.param_groups:
            for p in group["params"]:
                p.grad = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.events:
            pl_module.log("train/nonfinite_skipped", float(len(self.events)), batch_size=1)

    def state_dict(self) -> dict[str, Any]:
        return {"events": [dict(e) for e in self.events]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.events = [dict(e) for e in state.get("events", [])]
