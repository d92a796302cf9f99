"""OmegaConf resolvers the configs use (``${cells:...}``)."""

from __future__ import annotations

from typing import Any

from omegaconf import OmegaConf

from motionnet_pl.data.grid import cell_count


def _cells(value_range: Any, size: Any) -> int:
    lo, hi = (float(v) for v in value_range)
    return cell_count(lo, hi, size)


def register_resolvers() -> None:
    """``${grid_cells:${data.grid.z_range},0.4}`` -> number of cells along that axis."""
    if not OmegaConf.has_resolver("grid_cells"):
        OmegaConf.register_new_resolver("grid_cells", _cells)
