"""Settings of the synthetic world (``data.synthetic`` in the config, keyword ``world``).

``WorldConfig`` holds what a user may change about the world (the scene count, seed and length
are arguments of ``generate_dataset``): hand-label jitter of the boxes, the class mix, the
terrain's steepness. ``WorldConfig.from_dict`` refuses unknown keys, unknown categories and
negative weights by name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from motionnet_pl.data.classes import NUSCENES_CATEGORIES


@dataclass(frozen=True)
class AnnotationJitter:
    """Per-keyframe labelling noise of the annotated boxes (standard deviations).

    ``xy`` and ``z`` of the centre (m), ``yaw`` (degrees), ``size`` (a fraction of the instance's
    size, per keyframe) and ``instance_size`` (a fraction, once per instance: the labeller's
    size for the whole track). ``enabled`` False writes the true boxes.
    """

    enabled: bool = True
    xy: float = 0.05
    z: float = 0.02
    yaw: float = 0.4
    size: float = 0.005
    instance_size: float = 0.02


@dataclass(frozen=True)
class WorldConfig:
    """What the synthetic world looks like.

    ``class_mix``: category -> weight multiplying that category's frequency wherever the world
    places it (1 = the nuScenes-like default, 0 = none, 3 = three times as many; e.g.
    ``{"vehicle.bicycle": 3.0}``). ``max_slope``: the steepest slope of each ground wave.
    """

    annotation_jitter: AnnotationJitter = field(default_factory=AnnotationJitter)
    class_mix: dict[str, float] = field(default_factory=dict)
    max_slope: float = 0.04

    def __post_init__(self) -> None:
        for name, w in self.class_mix.items():
            if name not in NUSCENES_CATEGORIES:
                raise ValueError(
                    f"class_mix: unknown category {name!r}; expected nuScenes names such as "
                    f"vehicle.car, vehicle.bicycle, human.pedestrian.adult"
                )
            if not isinstance(w, (int, float)) or not math.isfinite(w) or w < 0:
                raise ValueError(f"class_mix[{name!r}] = {w!r}: expected a weight >= 0")
        if not 0 <= self.max_slope <= 0.15:
            raise ValueError(f"max_slope = {self.max_slope!r}: expected a slope in 0..0.15")

    def weight(self, category: str) -> float:
        """The class-mix multiplier of ``category`` (1 unless set)."""
        return float(self.class_mix.get(category, 1.0))

    @staticmethod
    def from_dict(d: dict | WorldConfig | None) -> WorldConfig:
        """A ``WorldConfig`` from a plain dict (the YAML block); unknown keys refused by name."""
        if d is None:
            return WorldConfig()
        if isinstance(d, WorldConfig):
            return d
        d = dict(d)
        known = {f.name for f in dataclasses.fields(WorldConfig)}
        for key in d:
            if key not in known:
                raise ValueError(f"world: unknown key {key!r}; expected one of {sorted(known)}")
        jitter = d.pop("annotation_jitter", None)
        if isinstance(jitter, bool):
            jitter = AnnotationJitter(enabled=jitter)
        elif jitter is not None and not isinstance(jitter, AnnotationJitter):
            jitter = dict(jitter)
            fields = {f.name for f in dataclasses.fields(AnnotationJitter)}
            for key in jitter:
                if key not in fields:
                    raise ValueError(
                        f"world.annotation_jitter: unknown key {key!r}; expected one of "
                        f"{sorted(fields)}"
                    )
            jitter = AnnotationJitter(**jitter)
        mix = {str(k): v for k, v in dict(d.pop("class_mix", None) or {}).items()}
        return WorldConfig(annotation_jitter=jitter or AnnotationJitter(), class_mix=mix, **d)
