"""The named scenes: geometry, camera mounts, default camera count and forced settings."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import scenes
from .cameras import Mount, corridor_mounts, room_mounts


@dataclass(frozen=True)
class SceneSpec:
    name: str
    description: str
    build: Callable[[np.random.Generator], list[scenes.Box]]
    mounts: Callable[[int, np.random.Generator], list[Mount]]
    default_cameras: int = 4
    forced: dict = field(default_factory=dict)  # config fields this scene overrides (e.g. noise)


def _room_mounts(n: int, rng: np.random.Generator) -> list[Mount]:
    return room_mounts(n, 3.0, 2.5, rng)


SCENES: dict[str, SceneSpec] = {
    "furnished": SceneSpec(
        "furnished",
        "6 x 5 m room, 2.6 m walls, baseboards, table, two chairs, sofa, cabinet, three floor boxes, a pillar",
        scenes.furnished_room,
        _room_mounts,
    ),
    "bare": SceneSpec(
        "bare",
        "6 x 5 m room with only walls and baseboards: the only things that constrain the horizontal pose",
        scenes.bare_room,
        _room_mounts,
    ),
    "corridor": SceneSpec(
        "corridor",
        "2.4 x 14 m corridor, lightly furnished; neighbouring cameras overlap, distant ones do not",
        scenes.corridor,
        corridor_mounts,
        default_cameras=6,
    ),
    "noise-free": SceneSpec(
        "noise-free",
        "the furnished room with exact depth (noise='none')",
        scenes.furnished_room,
        _room_mounts,
        forced={"noise": "none"},
    ),
}
