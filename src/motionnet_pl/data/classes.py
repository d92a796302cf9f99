"""The class map (SPEC section 2): nuScenes category names -> the five MotionNet classes."""

from __future__ import annotations

from motionnet_pl.errors import UserError

CLASS_NAMES: tuple[str, ...] = ("background", "vehicle", "pedestrian", "bicycle", "others")
NUM_CLASSES = len(CLASS_NAMES)
BACKGROUND, VEHICLE, PEDESTRIAN, BICYCLE, OTHERS = range(NUM_CLASSES)

# Matched by prefix, in this order; an annotated category matching none is "others".
_PREFIX_RULES: tuple[tuple[str, int], ...] = (
    ("vehicle.car", VEHICLE),
    ("vehicle.bus.rigid", VEHICLE),
    ("vehicle.bus.bendy", VEHICLE),
    ("human.pedestrian", PEDESTRIAN),
    ("vehicle.bicycle", BICYCLE),
)

# The official nuScenes detection categories (v1.0): a name outside this list is "unknown".
NUSCENES_CATEGORIES: tuple[str, ...] = (
    "animal",
    "human.pedestrian.adult",
    "human.pedestrian.child",
    "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer",
    "human.pedestrian.stroller",
    "human.pedestrian.wheelchair",
    "movable_object.barrier",
    "movable_object.debris",
    "movable_object.pushable_pullable",
    "movable_object.trafficcone",
    "static_object.bicycle_rack",
    "vehicle.bicycle",
    "vehicle.bus.bendy",
    "vehicle.bus.rigid",
    "vehicle.car",
    "vehicle.construction",
    "vehicle.emergency.ambulance",
    "vehicle.emergency.police",
    "vehicle.motorcycle",
    "vehicle.trailer",
    "vehicle.truck",
)


class UnknownCategoryError(UserError, ValueError):
    """A category name that is not an official nuScenes category."""


def category_to_class(name: str, strict: bool = True) -> int:
    """MotionNet class index (1..4) of a nuScenes category name.

    With ``strict`` a name outside the official list raises ``UnknownCategoryError``;
    without it such a name is "others".
    """
    if strict and name not in NUSCENES_CATEGORIES:
        raise UnknownCategoryError(
            f"unknown nuScenes category {name!r}: expected one of the official names "
            f"({', '.join(NUSCENES_CATEGORIES[:4])}, ...)"
        )
    for prefix, cls in _PREFIX_RULES:
        if name.startswith(prefix):
            return cls
    return OTHERS
