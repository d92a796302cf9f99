"""Optimizer hooks: MGDA-UB multi-objective balancing of the loss tasks."""

from motionnet_pl.optim.mgda import MGDA, gradient_normalizers, min_norm_two, min_norm_weights

__all__ = ["MGDA", "gradient_normalizers", "min_norm_two", "min_norm_weights"]
