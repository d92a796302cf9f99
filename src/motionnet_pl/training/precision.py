"""The trainer's numeric precision on the machine a job lands on: ``speed.precision=auto``
(``speed=fast``) becomes bf16 mixed precision where the device has native bf16 and 32-true (a
CUDA GPU without bf16: 16-mixed) elsewhere; an explicit bf16 precision on a CPU that only
emulates bf16 gets one warning line (``utils.hardware``)."""

from __future__ import annotations

import logging

from omegaconf import DictConfig

from motionnet_pl.utils import hardware

log = logging.getLogger(__name__)


def resolve_precision(cfg: DictConfig) -> str | None:
    """Set ``auto`` in ``cfg`` (``speed.precision``, or ``trainer.precision`` when given there)
    to the precision for the trainer's accelerator, and return the trainer's precision (None
    without a trainer node). Call before the config is printed and recorded, so that both
    show what runs."""
    trainer = cfg.get("trainer")
    if trainer is None:
        return None
    value = trainer.get("precision")
    kind = hardware.device_kind(trainer.get("accelerator", "auto"))
    if str(value) == "auto":
        chosen = hardware.auto_training_precision(kind)
        speed = cfg.get("speed")
        if speed is not None and str(speed.get("precision")) == "auto":
            speed.precision = chosen  # trainer.precision interpolates it
        else:
            trainer.precision = chosen
        why = "native bf16" if "bf16" in chosen else "no native bf16"
        log.info("precision auto: %s on %s (%s)", chosen, kind, why)
        return chosen
    if kind == "cpu" and "bf16" in str(value) and not hardware.native_bf16("cpu"):
        log.warning(
            hardware.emulated_bf16_message(
                f"trainer precision {value}", "speed.precision=auto (32-true here)"
            )
        )
    return None if value is None else str(value)
