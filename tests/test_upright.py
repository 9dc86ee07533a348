"""Initial poses in another convention (a Z-up world, camera body frames) are named, ordinary rigs are not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal import poses
from rigcal.rig import Dataset, Rig
from rigcal.synth.cameras import Mount, corridor_mounts, room_mounts
from rigcal.upright import BODY, BODY_FROM_OPTICAL, UPRIGHT_DEG, Y_UP_FROM_Z_UP, Z_UP, convention_warnings, tilt_from_upright_deg


def _rig(world_from_camera: list[np.ndarray]) -> Rig:
    names = [f"cam{i}" for i in range(len(world_from_camera))]
    return Rig({n: None for n in names}, dict(zip(names, world_from_camera)), names[0])


def _mounted(seed: int, kind: str) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    mounts = room_mounts(4, 3.0, 2.5, rng) if kind == "room" else corridor_mounts(6, rng)
    return [m.world_from_camera() for m in mounts]


def _as_if(mistake: str, world_from_camera: list[np.ndarray]) -> list[np.ndarray]:
    """The poses a file would hold had its writer made ``mistake``: a Z-up world, camera body frames, or both."""
    left = Y_UP_FROM_Z_UP.T if mistake in ("z_up", "both") else np.eye(3)
    right = BODY_FROM_OPTICAL.T if mistake in ("body", "both") else np.eye(3)
    return [poses.make_pose(left @ p[:3, :3] @ right, left @ p[:3, 3]) for p in world_from_camera]


def _steep(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Cameras high up looking 65-90° down, at any heading and rolled up to ±20°."""
    headings = rng.uniform(0, 2 * np.pi, n)
    return [Mount(rng.normal(0, 2, 3), np.array([np.sin(a), 0.0, np.cos(a)]), rng.uniform(65, 89.9), rng.uniform(-20, 20)).world_from_camera()
            for a in headings]


@pytest.mark.parametrize("kind", ["room", "corridor"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_synthetic_rigs_are_upright_and_each_mistake_is_named(kind, seed):
    truth = _mounted(seed, kind)
    assert max(tilt_from_upright_deg(p[:3, :3]) for p in truth) < 45 and convention_warnings(_rig(truth)) == []
    for mistake, says, not_says in (("z_up", Z_UP, "body frame"), ("body", BODY, "Z-up"), ("both", Z_UP, None)):
        (warning,) = convention_warnings(_rig(_as_if(mistake, truth)))
        assert says in warning and "hang oddly" in warning
        if not_says:
            assert not_says not in warning
        else:
            assert "body frame" in warning


def test_rigs_looking_steeply_down_are_seldom_taken_for_a_mistake():
    """The warning's cost: a rig of cameras that really look straight down reads like a Z-up world when
    every image's down happens to point one way. Drawn at random, 4 to 7 cameras, that is rare."""
    rng = np.random.default_rng(7)
    rigs = [_steep(rng, int(rng.integers(4, 8))) for _ in range(300)]
    warned = sum(bool(convention_warnings(_rig(rig))) for rig in rigs)
    assert warned <= 3, warned  # measured: 0 of 300 (2 cameras: 17 of 300)
    # One camera: too little to go on, even under a mistake.
    assert convention_warnings(_rig(_as_if("z_up", _mounted(0, "room")[:1]))) == []
    # Four cameras on the ceiling looking straight down, their images turned four ways.
    ceiling = [Mount(np.array([x, 2.8, z]), np.array([np.sin(a), 0.0, np.cos(a)]), 89.9).world_from_camera()
               for x, z, a in ((-1, -1, 0.0), (1, -1, np.pi / 2), (1, 1, np.pi), (-1, 1, 1.5 * np.pi))]
    assert convention_warnings(_rig(ceiling)) == []


def _z_up_scene(width: int, height: int):
    from rigcal.synth import SynthConfig, generate

    scene = generate(SynthConfig(scene="furnished", width=width, height=height, frames=1, seed=0))
    names = scene.initial.names
    z_up = dict(zip(names, _as_if("z_up", [scene.initial.world_from_camera[n] for n in names])))
    return scene, Rig(scene.initial.sensors, z_up, scene.initial.reference)


def test_refine_warns_of_a_z_up_world():
    """End to end on a scene whose poses were written in a Z-up world: the levelling stage takes a wall for
    the floor (nothing in the depth says otherwise), and the run's warnings say what probably happened."""
    import rigcal

    scene, z_up = _z_up_scene(640, 360)
    for rig, warned in ((scene.initial, False), (z_up, True)):
        result = rigcal.refine(Dataset(rig, scene.observations, Path("zup.h5")), stage="ground")
        said = [w for w in result.warnings if w.stage == "input" and Z_UP in w.message]
        assert bool(said) is warned


def test_a_run_that_fails_in_a_z_up_world_says_so():
    """At 320×180 the same scene's walls are too small for a floor: the error that ends the run carries the
    warning, which would otherwise be lost with it."""
    import rigcal
    from rigcal.errors import CalibrationError

    scene, z_up = _z_up_scene(320, 180)
    assert rigcal.refine(Dataset(scene.initial, scene.observations, Path("zup.h5")), stage="ground").warnings == []
    with pytest.raises(CalibrationError, match="no camera sees a usable floor") as failed:
        rigcal.refine(Dataset(z_up, scene.observations, Path("zup.h5")), stage="ground")
    assert "Perhaps because the cameras hang oddly" in str(failed.value) and Z_UP in str(failed.value)
