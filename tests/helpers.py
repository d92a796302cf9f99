"""Small helpers shared by test modules."""

from __future__ import annotations

from motionnet_pl.train import compose_config


def compose_train(*overrides: str):
    """The composed ``train`` config, set as the current HydraConfig (``compose_config``)."""
    return compose_config("train", *overrides)
