"""StreamingPredictor: ring buffer, ego-motion compensation, occupancy, jitter suppression."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionnet_pl.data.grid import Grid
from motionnet_pl.deploy.streaming import STAGES, StreamingPredictor
from motionnet_pl.models.output import MotionNetOutput
from tests.helpers import random_points

# 32 x 32 cells of 0.25 m, 13 height bins: cell i = floor(x / 0.25) + 16, k = floor(z / 0.4) + 8.
GRID = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0))


class Recorder:
    """A stand-in model: remembers its input; predicts background except at one cell, moving,
    with a relative offset of (0.05, 0) m per step (1 m at 1 s)."""

    def __init__(self, hot=(5, 6)):
        self.inputs = []
        self.hot = hot

    def __call__(self, bev: torch.Tensor) -> MotionNetOutput:
        self.inputs.append(bev.clone())
        b, _, _, h, w = bev.shape
        cls = torch.zeros(b, 5, h, w)
        cls[:, 0] = 1.0
        cls[:, 1, self.hot[0], self.hot[1]] = 2.0
        state = torch.zeros(b, 2, h, w)
        state[:, 1] = 1.0
        disp = torch.zeros(b, 20, 2, h, w)
        disp[:, :, 0] = 0.05
        return MotionNetOutput(disp=disp, cls=cls, state=state)


def _pose(x: float) -> np.ndarray:
    m = np.eye(4)
    m[0, 3] = x
    return m


def test_ego_motion_compensation_and_frames():
    model = Recorder()
    sp = StreamingPredictor(model, grid=GRID, num_frames=5, frame_spacing=2)
    assert sp.history == 9
    # A static world point at global (10.1, 0.6, 0.1); the sensor drives +1 m in x per sweep,
    # so in sweep k's own frame it lies at x = 10.1 - k. A point at (0.5, 0.5) of each sweep is
    # dropped only where it is close after the move (SPEC section 1): in the newest sweep.
    for k in range(9):
        pts = np.array([[10.1 - k, 0.6, 0.1, 0.0], [0.5, 0.5, 0.0, 0.0]], dtype=np.float32)
        result = sp.push(pts, _pose(float(k)), timestamp=k)
    assert result.history_complete and result.timestamp == 8
    bev = model.inputs[-1]
    assert bev.shape == (1, 5, 13, 32, 32)
    # In sweep 8's frame the point is at x = 2.1 for every frame: cell (24, 18), bin 8.
    expected = torch.zeros(5, 13, 32, 32)
    expected[:, 8, 24, 18] = 1.0
    # The close point of sweep k moves to x = 0.5 + k - 8: sweeps 0 and 2 fall outside the crop,
    # sweep 4 gives x = -3.5 (cell 2), sweep 6 x = -1.5 (cell 10); y = 0.5 is cell 18.
    expected[2, 8, 2, 18] = 1.0
    expected[3, 8, 10, 18] = 1.0
    torch.testing.assert_close(bev[0], expected)
    assert result.occupied.sum() == 1 and result.occupied[24, 18]


def test_ring_buffer_spacing_and_warm_up():
    model = Recorder()
    sp = StreamingPredictor(model, grid=GRID, num_frames=3, frame_spacing=2, remove_close=None)
    # Sweep j holds one point at x = -3.9 + 0.25 j (cell i = j + 0), identity pose.
    for j in range(7):
        pts = np.array([[-3.9 + 0.25 * j, 0.1, 0.1]], dtype=np.float32)
        result = sp.push(pts, np.eye(4))
        if j == 1:
            # Two sweeps: frames are sweeps (0, 0, 1) - the oldest repeats - and incomplete.
            cells = model.inputs[-1][0, :, 8, :, 16].argmax(dim=1).tolist()
            assert cells == [0, 0, 1] and not result.history_complete
    # Seven sweeps, spacing 2, 3 frames: sweeps 2, 4, 6, oldest first.
    assert model.inputs[-1][0, :, 8, :, 16].argmax(dim=1).tolist() == [2, 4, 6]
    assert len(sp) == 5 and result.history_complete
    sp.reset()
    assert len(sp) == 0


def test_prediction_postprocessed_and_timed():
    sp = StreamingPredictor(Recorder(hot=(5, 6)), grid=GRID)
    result = sp.push(np.zeros((0, 3), dtype=np.float32), np.eye(4))
    assert result.disp.shape == (20, 2, 32, 32) and result.disp.dtype == np.float32
    # Only the one vehicle cell keeps its motion: 0.05 m per step, 1.0 m at 1 s.
    moving = np.abs(result.disp).sum(axis=(0, 1)) > 0
    assert moving.sum() == 1 and moving[5, 6]
    assert result.disp[-1, 0, 5, 6] == pytest.approx(1.0)
    assert result.disp[0, 0, 5, 6] == pytest.approx(0.05)
    assert result.cls[5, 6] == 1 and result.cls.sum() == 1
    assert set(result.timings) == set(STAGES) | {"total"}
    assert all(v >= 0 for v in result.timings.values())
    assert result.timings["total"] >= result.timings["model"]


def test_bad_input_named():
    sp = StreamingPredictor(Recorder(), grid=GRID)
    with pytest.raises(ValueError, match="points"):
        sp.push(np.zeros((4, 2)), np.eye(4))
    with pytest.raises(ValueError, match="sensor_to_global"):
        sp.push(np.zeros((4, 3)), np.eye(3))


def test_predict_cli_writes_npz_and_gif(mini_nuscenes, tmp_path, monkeypatch, capsys):
    from motionnet_pl.data.nuscenes import NuScenesReader
    from motionnet_pl.deploy import predict
    from motionnet_pl.utils import hardware

    # The CLI keeps freed memory (process-wide): record the call instead of changing pytest's.
    calls = []
    monkeypatch.setattr(predict, "keep_freed_memory", lambda: calls.append(1) or True)
    out = tmp_path / "pred"
    argv = ["--root", str(mini_nuscenes.root), "--random-init", "--out", str(out)]
    argv += ["--half-extent", "4", "--precision", "fp32", "--no-compile", "--max-sweeps", "3"]
    assert predict.main(argv) == 0
    assert calls == [1]
    assert "inference: precision fp32, eager" in capsys.readouterr().out
    assert predict.build_parser().parse_args([*argv, "--release-memory"]).release_memory
    with np.load(out / "predictions.npz", allow_pickle=False) as z:
        sweeps = NuScenesReader(mini_nuscenes.root).lidar_sweeps(mini_nuscenes.scene_token)[:3]
        assert list(z["token"]) == [sd["token"] for sd in sweeps]
        assert z["cls"].shape == (3, 32, 32) and z["disp_1s"].shape == (3, 2, 32, 32)
        assert list(z["stages"]) == [*STAGES, "total"] and z["timings"].shape == (3, 5)
        assert not z["history_complete"].any()  # 3 sweeps < the 17 the buffer holds
    assert (out / "predictions.gif").stat().st_size > 0
    # The default precision, auto, says what it picked on this CPU.
    monkeypatch.setattr(hardware, "native_bf16", lambda device="cpu": False)
    argv[argv.index("--precision") : argv.index("--precision") + 2] = []
    assert predict.main([*argv, "--no-video", "--max-sweeps", "1"]) == 0
    printed = capsys.readouterr().out
    assert f"inference: precision fp32 (auto on {hardware.cpu_name()}), eager" in printed


def _streams_agree(fast: dict, tol: float) -> None:
    """A FastPredictor (network, jitter suppression and argmax in one graph) and the plain
    eager model (jitter suppression after it) give the same streaming predictions."""
    from motionnet_pl.checkpoints.official import build_official_architecture
    from motionnet_pl.deploy.fast import FastPredictor

    torch.manual_seed(0)
    net = build_official_architecture().eval()
    pp = {"use_class": False, "use_state": False, "min_norm": 1e-3}
    fused = StreamingPredictor(net, grid=GRID, postprocess=pp, fast=fast)
    assert isinstance(fused.predict, FastPredictor) and fused._fused is not None

    def eager(bev):
        with torch.no_grad():
            return net(bev)

    plain = StreamingPredictor(eager, grid=GRID, postprocess=pp)
    for k in range(6):
        pts = random_points(400, seed=k, half_extent=4.0, z_range=(-3.0, 2.0))
        a, b = fused.push(pts, _pose(0.3 * k)), plain.push(pts, _pose(0.3 * k))
        np.testing.assert_allclose(a.disp, b.disp, atol=tol, rtol=0)
        assert (a.cls == b.cls).mean() >= 0.99 and (a.state == b.state).mean() >= 0.99
        np.testing.assert_array_equal(a.occupied, b.occupied)
    assert np.abs(a.disp).sum() > 0  # motion survives this jitter setting


def test_fused_fast_path_streams_like_the_eager_model():
    _streams_agree({"precision": "fp32", "compile": False}, tol=1e-4)


@pytest.mark.slow
def test_compiled_fused_fast_path_streams_like_the_eager_model():
    _streams_agree({"precision": "fp32", "compile": True}, tol=1e-4)


def test_frame_settings_come_from_clip_settings():
    from motionnet_pl.data.clips import ClipSettings

    sp = StreamingPredictor(Recorder(), ClipSettings(grid=GRID, num_frames=3, frame_spacing=2))
    assert (sp.grid, sp.num_frames, sp.frame_spacing, sp.history) == (GRID, 3, 2, 5)
    # Defaults: ClipSettings' (5 frames, 4 sweeps apart: 17 sweeps held).
    assert StreamingPredictor(Recorder()).history == 17
    with pytest.raises(ValueError, match="frame_spacing must be >= 1, got 0"):
        StreamingPredictor(Recorder(), grid=GRID, frame_spacing=0)


def test_the_voxeliser_keeps_its_old_path_for_a_release():
    from motionnet_pl.data import bev
    from motionnet_pl.deploy import streaming

    for name in ("voxel_cells", "voxelise_frames", "fill_voxels"):
        with pytest.warns(DeprecationWarning, match=f"moved to motionnet_pl.data.bev.{name}"):
            assert getattr(streaming, name) is getattr(bev, name)
