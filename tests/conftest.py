"""Shared test fixtures."""

from __future__ import annotations

import pytest

from tests.fixtures.mini_nuscenes import MiniNuScenes, write_mini_nuscenes


@pytest.fixture
def mini_nuscenes(tmp_path) -> MiniNuScenes:
    """The hand-built nuScenes-format dataset of ``tests/fixtures/mini_nuscenes.py``."""
    return write_mini_nuscenes(tmp_path / "mini")
