"""Camera-frame points, shared with later stages through the context cache.

``ctx.cache["camera_points"]`` is ``{name: CameraPoints}`` made with the
unprojection settings in ``ctx.cache["camera_points_config"]`` (a plain dict,
``UnprojectConfig.model_dump()``); a stage reuses them when its settings are
the same and unprojects afresh otherwise.
"""

from __future__ import annotations

import zlib

import numpy as np

from rigcal.stages import StageContext
from rigcal.unproject import CameraPoints, UnprojectConfig, unproject

from .plane import PlanePoints

CACHE_KEY = "camera_points"
CACHE_CONFIG_KEY = "camera_points_config"


def camera_points(ctx: StageContext, config: UnprojectConfig) -> dict[str, CameraPoints]:
    """Points of every camera with an observation, from the cache when it was made the same way."""
    settings = config.model_dump()
    cached = ctx.cache.get(CACHE_KEY) if ctx.cache.get(CACHE_CONFIG_KEY) == settings else None
    clouds = dict(cached or {})
    for name in ctx.rig.names:
        if name not in clouds and name in ctx.observations:
            clouds[name] = unproject(ctx.rig.sensors[name], ctx.observations[name], config)
    ctx.cache[CACHE_KEY] = clouds
    ctx.cache[CACHE_CONFIG_KEY] = settings
    return clouds


def camera_seed(seed: int, name: str) -> int:
    """A per-camera seed that does not depend on the order of the cameras."""
    return (seed * 1_000_003 + zlib.crc32(name.encode())) % 2**31


def subsample(cloud: PlanePoints, count: int, rng: np.random.Generator) -> PlanePoints:
    """At most ``count`` points drawn at random (all of them when there are fewer)."""
    if len(cloud) <= count:
        return cloud
    return cloud.take(np.sort(rng.choice(len(cloud), count, replace=False)))
