"""Generate a synthetic rig recording with ground truth (see :mod:`.files` to write it).

``generate()`` ray-casts each camera once (the scene is static), adds the
stereo noise per frame, pools the frames exactly like a reader would, and
returns the true rig, the ArUco-like initial rig and everything in between.
Every random choice comes from a named substream of ``seed`` so that, e.g.,
changing the noise level does not move the cameras.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from .. import poses
from ..pooling import pool_confidence, pool_median
from ..rig import DepthObservation, Rig, Sensor
from . import cameras
from .catalog import SCENES
from .noise import NOISE_MODELS, noisy_frames
from .raycast import BoxScene

BASELINE_M = 0.12
MODEL = "ZED 2i (synthetic)"
FRAME_PERIOD_NS = 66_666_667  # 15 fps
START_NS = 1_700_000_000_000_000_000


class SynthConfig(BaseModel):
    """What to generate. ``cameras=None`` takes the scene's default; scene "noise-free" forces noise="none"."""

    model_config = ConfigDict(extra="forbid")

    scene: str = "furnished"
    cameras: int | None = Field(None, ge=2, le=12)
    seed: int = 0
    noise: Literal["none", "realistic", "unbiased", "bending", "strong"] = "realistic"
    frames: int = Field(10, ge=1)
    width: int = Field(1280, ge=16)
    height: int = Field(720, ge=16)
    init_rotation_deg: float = Field(1.0, ge=0)
    init_translation_m: float = Field(0.025, ge=0)
    marker_tilt_deg: float = Field(0.3, ge=0)
    marker_yaw_deg: float = Field(0.0, ge=-360, le=360)  # the marker world turned about +Y against the room's walls

    @field_validator("scene")
    @classmethod
    def _known_scene(cls, value: str) -> str:
        if value not in SCENES:
            raise ValueError(f"unknown scene {value!r} (known: {', '.join(SCENES)})")
        return value


@dataclass
class SyntheticScene:
    """A generated recording. ``truth`` is in the gravity world (floor y = 0), ``initial`` in the marker world.

    Beyond the file contents it keeps per camera the exact depth (``true_depth``,
    NaN = nothing hit), the index into ``meta["objects"]`` each pixel sees
    (``surface``, -1 = nothing) and the static disparity bias (``disparity_bias``, px).
    """

    config: SynthConfig
    truth: Rig
    initial: Rig
    observations: dict[str, DepthObservation]
    raw_frames: dict[str, dict[str, np.ndarray]]
    meta: dict
    true_depth: dict[str, np.ndarray] = field(default_factory=dict)
    surface: dict[str, np.ndarray] = field(default_factory=dict)
    disparity_bias: dict[str, np.ndarray] = field(default_factory=dict)


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _timestamps(frames: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """15 fps with a per-camera offset of a few ms and sub-ms jitter (no hardware sync)."""
    offset_ns = rng.uniform(-6e6, 6e6)
    jitter = rng.uniform(-3e5, 3e5, frames)
    return (START_NS + np.arange(frames) * FRAME_PERIOD_NS + offset_ns + jitter).astype(np.int64), offset_ns / 1e6


def generate(
    config: SynthConfig | None = None,
    *,
    true_poses: dict[str, np.ndarray] | None = None,
    only: Iterable[str] | None = None,
    **overrides,
) -> SyntheticScene:
    """Build the scene described by ``config`` (fields can be overridden by keyword).

    ``true_poses`` moves some cameras (``world_from_camera`` in the gravity
    world, e.g. a camera after a knock): they are ray-cast from there, and
    everything else is drawn as without it, the initial calibration and each
    camera's noise and static bias included. ``only`` renders just these
    cameras (the rigs keep every camera).
    """
    base = config.model_dump() if config is not None else {}
    config = SynthConfig(**{**base, **overrides})
    spec = SCENES[config.scene]
    config = SynthConfig(**{**config.model_dump(), **spec.forced})
    n = config.cameras or spec.default_cameras
    seed = config.seed

    boxes = spec.build(_rng(seed, 0))
    mounts = spec.mounts(n, _rng(seed, 1))
    names = [f"cam{k}" for k in range(n)]
    sensors = {
        name: Sensor(name, cameras.intrinsics(config.width, config.height, _rng(seed, 2, k)), model=MODEL, baseline_m=BASELINE_M)
        for k, name in enumerate(names)
    }
    mounted = {name: m.world_from_camera() for name, m in zip(names, mounts)}
    only = None if only is None else set(only)
    unknown = (set(true_poses or {}) | (only or set())) - set(names)
    if unknown:
        raise ValueError(f"unknown cameras {sorted(unknown)} (cameras: {', '.join(names)})")
    true_poses = {**mounted, **{n: np.asarray(p, dtype=float) for n, p in (true_poses or {}).items()}}
    truth = Rig(sensors, true_poses, names[0])

    marker_from_world = cameras.marker_from_world(config.marker_tilt_deg, _rng(seed, 3), yaw_deg=config.marker_yaw_deg)
    perturb = {
        name: cameras.perturbation(config.init_rotation_deg, config.init_translation_m, _rng(seed, 4, k))
        for k, name in enumerate(names)
    }
    initial = Rig(sensors, {nm: marker_from_world @ mounted[nm] @ perturb[nm] for nm in names}, names[0])

    model = NOISE_MODELS.get(config.noise)
    geometry = BoxScene(boxes)

    def record(k: int, name: str) -> tuple:
        intr = sensors[name].intrinsics
        hit = geometry.cast(intr, true_poses[name])
        if model is None:
            depth = np.broadcast_to(hit.depth, (config.frames, *hit.depth.shape)).copy()
            conf, bias, pooled = np.ones_like(depth), np.zeros_like(hit.depth), hit.depth.copy()
        else:
            depth, conf, bias = noisy_frames(
                hit, intr.fx, BASELINE_M, model, config.frames, _rng(seed, 5, k), px_scale=intr.width / cameras.HD720_WIDTH
            )
            pooled = pool_median(depth)
        stamps, offset_ms = _timestamps(config.frames, _rng(seed, 6, k))
        obs = DepthObservation(pooled, pool_confidence(conf, depth), config.frames, stamps)
        return hit, obs, {"depth_map": depth, "confidence_map": conf, "timestamp_ns": stamps}, bias, offset_ms

    # numpy, Embree and the sorts in pooling release the GIL: two cameras at a time use both cores.
    rendered = [(k, nm) for k, nm in enumerate(names) if only is None or nm in only]
    with ThreadPoolExecutor(max_workers=min(2, len(rendered))) as pool:
        results = dict(zip([nm for _, nm in rendered], pool.map(record, *zip(*rendered))))
    observations = {nm: r[1] for nm, r in results.items()}
    raw = {nm: r[2] for nm, r in results.items()}
    offsets = {nm: r[4] for nm, r in results.items()}

    meta = {
        "scene": spec.name,
        "description": spec.description,
        "seed": seed,
        "cameras": n,
        "frames": config.frames,
        "image_size": [config.width, config.height],
        "noise": {"level": config.noise, **(model.to_json() if model else {}), "pixel_units": "HD720 px, scaled by width / 1280"},
        "baseline_m": BASELINE_M,
        "objects": [b.to_json() for b in boxes],
        "object_counts": dict(Counter(b.label for b in boxes)),
        "marker_tilt_deg": config.marker_tilt_deg,
        "marker_from_world": marker_from_world.tolist(),
        "perturbation_model": "initial = marker_from_world @ truth @ P; P: angle and length ~ N(nominal, (0.2 nominal)^2) "
        "clipped to 0.5..1.5 nominal, uniform random axis / direction (camera frame), every camera incl. the reference",
        "init_rotation_deg": config.init_rotation_deg,
        "init_translation_m": config.init_translation_m,
        "perturbation": {
            nm: {
                "rotation_deg": round(poses.rotation_angle_deg(p[:3, :3]), 6),
                "translation_mm": round(1000.0 * float(np.linalg.norm(p[:3, 3])), 6),
            }
            for nm, p in perturb.items()
        },
        "frame_period_ns": FRAME_PERIOD_NS,
        "timestamp_offset_ms": {nm: round(v, 4) for nm, v in offsets.items()},
    }
    true_depth = {nm: r[0].depth for nm, r in results.items()}
    surface = {nm: r[0].surface for nm, r in results.items()}
    bias = {nm: r[3] for nm, r in results.items()}
    return SyntheticScene(config, truth, initial, observations, raw, meta, true_depth, surface, bias)
