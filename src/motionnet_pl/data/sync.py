"""Sweep synchronisation (the paper's Table 3): ground-truth ego poses, none, or ICP.

``gt`` moves every past sweep into the current sensor frame through the recorded poses (SPEC
section 1); ``none`` leaves each sweep in its own sensor frame; ``icp`` estimates the rigid motion
between consecutive input frames with GICP (small_gicp) and chains those estimates, so no pose is
read at all. The pose error of ICP against the recorded poses is ``pose_error``.

Transforms are float64 ``[4, 4]`` homogeneous matrices; ``T_a_b`` maps points of frame ``b`` into
frame ``a``. Points are ``[N, >=3]`` metres; extra columns ride along untouched.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from motionnet_pl.data.geometry import transform_points
from motionnet_pl.data.nuscenes import NuScenesReader, drop_close

SYNC_MODES = ("gt", "none", "icp")


def resolve_sync(sync: str | None, ego_compensation: bool = True) -> str:
    """The effective mode from the ``sync`` setting and the older ``ego_compensation`` flag.

    ``sync=None`` means ``gt`` with ego compensation, ``none`` without. ``ego_compensation=False``
    with the default ``gt`` is ``none`` (backward compatible); with ``icp`` it is a contradiction
    and raises.
    """
    if sync is None:
        return "gt" if ego_compensation else "none"
    sync = str(sync)
    if sync not in SYNC_MODES:
        raise ValueError(f"sync must be one of {SYNC_MODES}, got {sync!r}")
    if not ego_compensation:
        if sync == "icp":
            raise ValueError(
                "sync='icp' contradicts ego_compensation=false (which means sync='none'); "
                "drop ego_compensation or set sync='none'"
            )
        return "none"
    return sync


@dataclass(frozen=True)
class ICPSettings:
    """GICP settings (metres): a coarse pass then a fine pass, both on voxel-downsampled clouds.

    The coarse pass tolerates the ~3 m an ego car moves in 0.2 s at 15 m/s when started from the
    previous pair's estimate (constant velocity); the fine pass sets the accuracy.
    """

    coarse_downsample: float = 0.5
    coarse_max_distance: float = 3.0
    fine_downsample: float = 0.25
    fine_max_distance: float = 0.5
    max_iterations: int = 30
    num_threads: int = 1
    min_range: float = 1.0  # the ego car's own returns (|x| and |y| below) are not registered

    def to_dict(self) -> dict:
        return asdict(self)


def register(
    source: np.ndarray,
    target: np.ndarray,
    init: np.ndarray | None = None,
    settings: ICPSettings | None = None,
) -> np.ndarray:
    """``T_target_source`` float64 [4, 4]: the rigid motion that maps ``source`` onto ``target``.

    ``source`` and ``target`` are point clouds ``[N, >=3]`` (metres) each in its own frame;
    ``init`` is the starting guess (identity by default). Raises ``ValueError`` when a cloud has
    fewer than 10 points or GICP does not converge.
    """
    import small_gicp

    st = settings or ICPSettings()
    src = _for_registration(source, st.min_range, "source")
    tgt = _for_registration(target, st.min_range, "target")
    guess = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    for down, dist in (
        (st.coarse_downsample, st.coarse_max_distance),
        (st.fine_downsample, st.fine_max_distance),
    ):
        result = small_gicp.align(
            tgt,
            src,
            init_T_target_source=guess,
            registration_type="GICP",
            downsampling_resolution=down,
            max_correspondence_distance=dist,
            num_threads=st.num_threads,
            max_iterations=st.max_iterations,
        )
        guess = np.asarray(result.T_target_source, dtype=np.float64)
    if not result.converged or not np.all(np.isfinite(guess)):
        raise ValueError(
            f"ICP did not converge ({result.iterations} iterations, {result.num_inliers} inliers)"
        )
    return guess


def _for_registration(points: np.ndarray, min_range: float, name: str) -> np.ndarray:
    p = drop_close(np.asarray(points)[:, :3], min_range).astype(np.float64)
    if len(p) < 10:
        raise ValueError(f"ICP {name} cloud has {len(p)} points, expected at least 10")
    return np.ascontiguousarray(p)


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(translation error in metres, rotation error in degrees) of ``inv(truth) @ estimate``."""
    delta = np.linalg.inv(np.asarray(truth, np.float64)) @ np.asarray(estimate, np.float64)
    cos = np.clip((np.trace(delta[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(delta[:3, 3])), float(np.degrees(np.arccos(cos)))


def relative_gt(reader: NuScenesReader, source_sd: dict, target_sd: dict) -> np.ndarray:
    """Recorded ``T_target_source``: sensor of ``source_sd`` -> sensor of ``target_sd``."""
    return np.linalg.inv(reader.sensor_to_global(target_sd)) @ reader.sensor_to_global(source_sd)


def synchronised_frames(
    reader: NuScenesReader,
    frame_sweeps: list[dict],
    mode: str,
    settings: ICPSettings | None = None,
    remove_close: float = 1.0,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Points float32 ``[N, 5]`` of each sweep of ``frame_sweeps`` (oldest first, the current
    sweep last) in the current sensor frame by ``mode``, close points dropped after the move;
    and the ``T_current_frame`` [4, 4] used for each (identity for the current one).

    ``icp`` registers each frame onto the next one (newer) and chains the estimates; each pair
    starts from the previous (newer) pair's estimate.
    """
    if mode not in SYNC_MODES:
        raise ValueError(f"sync must be one of {SYNC_MODES}, got {mode!r}")
    current = frame_sweeps[-1]
    if mode != "icp":
        frames = [
            reader.points_in_frame(sd, current, mode == "gt", remove_close) for sd in frame_sweeps
        ]
        poses = [
            relative_gt(reader, sd, current) if mode == "gt" else np.eye(4) for sd in frame_sweeps
        ]
        return frames, poses
    raw = [reader.points_in_frame(sd, sd, False, None) for sd in frame_sweeps]
    poses = [np.eye(4)]
    step = np.eye(4)
    for k in range(len(raw) - 2, -1, -1):
        step = register(raw[k], raw[k + 1], init=step, settings=settings)
        poses.insert(0, poses[0] @ step)
    frames = [
        drop_close(transform_points(t, p) if i < len(raw) - 1 else p, remove_close)
        for i, (t, p) in enumerate(zip(poses, raw, strict=True))
    ]
    return frames, poses
