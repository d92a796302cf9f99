"""Shared test fixtures."""

from __future__ import annotations

import pytest

from tests.fixtures.mini_nuscenes import MiniNuScenes, write_mini_nuscenes


@pytest.fixture
def mini_nuscenes(tmp_path) -> MiniNuScenes:
    """The hand-built nuScenes-format dataset of ``tests/fixtures/mini_nuscenes.py``."""
    return write_mini_nuscenes(tmp_path / "mini")


@pytest.fixture(autouse=True)
def _tracking_uri_env_kept():
    """Lightning's MLFlowLogger sets MLFLOW_TRACKING_URI for the whole process when a test
    builds one in-process: no test may leak it into the apps later tests start."""
    from motionnet_pl.utils.tracking import tracking_env_kept

    with tracking_env_kept():
        yield
