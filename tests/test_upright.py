"""Initial poses in another convention (a Z-up world, camera body frames, a camera's frame as the world) are
named; rigs that really hang so (portrait, upside down, looking straight down) are not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal import poses
from rigcal.rig import Dataset, Rig
from rigcal.synth.cameras import Mount, corridor_mounts, room_mounts
from rigcal.upright import BODY, BODY_FROM_OPTICAL, Y_UP, Z_UP, convention_warnings, looks_up_deg, world_hint

ROS = poses.RIGCAL_FROM_ROS[:3, :3]


def _rig(world_from_camera: list[np.ndarray]) -> Rig:
    names = [f"cam{i}" for i in range(len(world_from_camera))]
    return Rig({n: None for n in names}, dict(zip(names, world_from_camera)), names[0])


def _mounted(seed: int, kind: str) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    mounts = room_mounts(4, 3.0, 2.5, rng) if kind == "room" else corridor_mounts(6, rng)
    return [m.world_from_camera() for m in mounts]


def _turned(world_from_camera: list[np.ndarray], left=np.eye(3), right=np.eye(3)) -> list[np.ndarray]:
    return [poses.make_pose(left @ p[:3, :3] @ right, left @ p[:3, 3]) for p in world_from_camera]


def _as_if(mistake: str, world_from_camera: list[np.ndarray]) -> list[np.ndarray]:
    """The poses a file would hold had its writer made ``mistake``: a Z-up world, camera body frames, or both."""
    left = ROS.T if mistake in ("z_up", "both") else np.eye(3)
    right = BODY_FROM_OPTICAL.T if mistake in ("body", "both") else np.eye(3)
    return _turned(world_from_camera, left, right)


def _heading(deg: float) -> np.ndarray:
    return np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))])


@pytest.mark.parametrize("kind", ["room", "corridor"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_synthetic_rigs_look_down_and_each_mistake_is_named(kind, seed):
    truth = _mounted(seed, kind)
    assert max(looks_up_deg(p[:3, :3]) for p in truth) < -20 and convention_warnings(_rig(truth)) == []
    for mistake, says, not_says in (("z_up", Z_UP, "body frame"), ("body", BODY, "Z-up"), ("both", Z_UP, None)):
        if mistake == "both" and kind == "corridor":
            # Read as given, the corridor's cameras then all look 12-16° down, every other one upside down: a rig
            # that could hang so. Missed.
            assert convention_warnings(_rig(_as_if(mistake, truth))) == []
            continue
        (warning,) = convention_warnings(_rig(_as_if(mistake, truth)))
        assert says in warning and ("above the horizon, where it sees little floor" in warning or "from upright" in warning), warning
        assert not_says not in warning if not_says else "body frame" in warning


def test_an_mcap_world_that_was_y_up_is_named():
    """The MCAP reader turns every world from REP 103; a recording whose world frame was Y-up already (a marker's
    frame, say) is then turned once too often."""
    read = [poses.RIGCAL_FROM_ROS @ p for p in _mounted(0, "room")]
    (warning,) = convention_warnings(_rig(read), mcap=True)
    assert Y_UP in warning and Z_UP not in warning


def test_rigs_that_really_hang_oddly_are_not_warned_about():
    """Portrait, upside-down and straight-down cameras, alone, on one bar facing one way, or in a ring: a rig
    calibrated on its floor looks down at it, and only a camera looking up is evidence."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(2, 7))
        roll = rng.choice([0.0, 90.0, -90.0, 180.0]) + rng.uniform(-3, 3, n)
        one_way = rng.random() < 0.5
        headings = rng.uniform(0, 360) + (rng.uniform(-15, 15, n) if one_way else rng.uniform(0, 360, n))
        pitch = rng.uniform(-15, 90, n)  # up to 15° above the horizon (a level camera still sees the floor)
        rig = [Mount(rng.normal(0, 2, 3), _heading(h), p, r).world_from_camera() for h, p, r in zip(headings, pitch, roll)]
        assert convention_warnings(_rig(rig)) == [] and world_hint(_rig(rig)) is None


def test_a_z_up_rig_with_an_overhead_camera_is_still_named():
    ring = _mounted(0, "room")
    for pitch in (55.0, 62.0, 70.0, 89.0):
        overhead = Mount(np.array([0.0, 2.7, 0.0]), _heading(0.0), pitch).world_from_camera()
        (warning,) = convention_warnings(_rig(_as_if("z_up", ring + [overhead])))
        assert Z_UP in warning


def test_a_z_up_rig_facing_one_way_is_named_only_where_its_cameras_look_up():
    """The blind spot the module states: two cameras on a bar facing one way. Facing rigcal −z (ROS +y) they look
    up in the file's axes and are named; facing elsewhere they look down or level there, rolled, as cameras that
    really hang so would: not named."""
    for heading, named in ((180.0, True), (0.0, False), (90.0, False), (270.0, False)):
        rig = [Mount(np.array([x, 2.0, 0.0]), _heading(heading + d), 30.0).world_from_camera() for x, d in ((-1, -5), (1, 5))]
        warned = convention_warnings(_rig(_as_if("z_up", rig)))
        assert bool(warned) is named, (heading, warned)


def _scene_as(rig_of, width: int, height: int):
    from rigcal.synth import SynthConfig, generate

    scene = generate(SynthConfig(scene="furnished", width=width, height=height, frames=1, seed=0))
    names = scene.initial.names
    turned = dict(zip(names, rig_of([scene.initial.world_from_camera[n] for n in names])))
    return scene, Rig(scene.initial.sensors, turned, scene.initial.reference)


def test_refine_warns_of_a_z_up_world():
    """End to end on a scene whose poses were written in a Z-up world: the levelling stage takes a wall for
    the floor (nothing in the depth says otherwise), and the run's warnings say what probably happened."""
    import rigcal

    scene, z_up = _scene_as(lambda p: _as_if("z_up", p), 640, 360)
    for rig, warned in ((scene.initial, False), (z_up, True)):
        result = rigcal.refine(Dataset(rig, scene.observations, Path("zup.h5")), stage="ground")
        said = [w for w in result.warnings if w.stage == "input" and Z_UP in w.message]
        assert bool(said) is warned


@pytest.mark.parametrize("world", ["z_up", "reference camera"])
def test_a_run_that_finds_no_floor_says_why_it_may_be(world):
    """At 320×180 the Z-up scene's walls are too small for a floor, and a world that is the reference camera's own
    frame (y down) has none: the error that ends the run says what the poses look like (else lost with the run)."""
    import rigcal
    from rigcal.errors import CalibrationError

    def reference_frame(p):
        return [poses.invert(p[0]) @ q for q in p]

    scene, turned = _scene_as((lambda p: _as_if("z_up", p)) if world == "z_up" else reference_frame, 320, 180)
    assert rigcal.refine(Dataset(scene.initial, scene.observations, Path("s.h5")), stage="ground").warnings == []
    with pytest.raises(CalibrationError, match="no camera sees a usable floor") as failed:
        rigcal.refine(Dataset(turned, scene.observations, Path("s.h5")), stage="ground")
    said = str(failed.value)
    assert "Perhaps because in the input's world_from_camera 'cam" in said and "above the horizon" in said, said
    assert (Z_UP in said) is (world == "z_up") and ("a camera's own frame (y down)" in said) is (world != "z_up")


def test_inspect_says_it_too(tmp_path, capsys):
    """`rigcal inspect` is where a user looks first: a Z-up file gets the same warning there."""
    from rigcal.cli import main
    from rigcal.io.hdf5 import write_depth_file

    scene, z_up = _scene_as(lambda p: _as_if("z_up", p), 160, 90)
    for name, rig in (("plain.h5", scene.initial), ("zup.h5", z_up)):
        assert main(["inspect", str(write_depth_file(tmp_path / name, rig, scene.observations))]) == 0
        said = capsys.readouterr().out.replace("\n", " ")
        assert ("if the world were Z-up" in said) is (name == "zup.h5"), said
