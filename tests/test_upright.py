"""Initial poses in another convention (a Z-up world, camera body frames, a camera's frame as the world) are
named; rigs that really hang so (portrait, upside down, looking straight down) are not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal import poses
from rigcal.rig import Dataset, Rig
from rigcal.synth.cameras import Mount, corridor_mounts, room_mounts
from rigcal.upright import BODY, BODY_FROM_OPTICAL, Y_UP, Z_UP, convention_warnings, looks_up_deg, tilt_from_upright_deg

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


GL = np.diag([1.0, -1.0, -1.0])  # OpenGL / Blender camera axes (x right, y up, z back) against OpenCV's


def _mistaken(kind: str, truth: list[np.ndarray]) -> list[np.ndarray]:
    """The poses a file would hold had its writer made mistake ``kind``."""
    if kind in ("z_up", "body", "both"):
        return _as_if(kind, truth)
    if kind == "opengl":
        return _turned(truth, np.eye(3), GL)
    if kind == "y_down":  # a world whose y points down (a marker's frame on a wall, say)
        return _turned(truth, GL)
    return [poses.invert(truth[0]) @ p for p in truth]  # "reference": the reference camera's frame as the world


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_synthetic_rigs_look_down_and_the_clear_mistakes_are_named(seed):
    room, corridor = _mounted(seed, "room"), _mounted(seed, "corridor")
    for truth in (room, corridor):
        assert max(looks_up_deg(p[:3, :3]) for p in truth) < -20 and convention_warnings(_rig(truth)) == []
    (warning,) = convention_warnings(_rig(_as_if("z_up", room)))
    assert "'cam" in warning and "above the horizon" in warning and f"if {Z_UP}" in warning and "body frame" not in warning
    for truth in (room, corridor):
        (warning,) = convention_warnings(_rig(_as_if("body", truth)))
        assert f"if {BODY}" in warning and "Z-up" not in warning
    # The corridor's cameras face across it: in a Z-up file they look down, rolled on their side. Missed (said).
    assert convention_warnings(_rig(_as_if("z_up", corridor))) == []


def test_an_mcap_world_that_was_y_up_is_named():
    """The MCAP reader turns every world from REP 103; a recording whose world frame was Y-up already (a marker's
    frame, say) is then turned once too often."""
    read = [poses.RIGCAL_FROM_ROS @ p for p in _mounted(0, "room")]
    (warning,) = convention_warnings(_rig(read), mcap=True)
    assert f"if {Y_UP}" in warning and "Z-up (ROS" not in warning


@pytest.mark.parametrize("mistake", ["z_up", "body", "both", "opengl", "y_down", "reference"])
def test_a_named_convention_is_the_right_one(mistake):
    """Where a convention is named, undoing it gives back the true cameras (up to a turn about the vertical, which
    a world may have): naming a wrong one sent a user to make the poses worse (OpenGL axes named body frames)."""
    from rigcal.upright import readings

    rng = np.random.default_rng(5)
    named = 0
    for _ in range(300):
        n = int(rng.integers(2, 7))
        one_way = rng.random() < 0.5
        headings = rng.uniform(0, 360) + (rng.uniform(-20, 20, n) if one_way else rng.uniform(0, 360, n))
        truth = [Mount(rng.normal(0, 2, 3) + [0, 2, 0], _heading(h), rng.uniform(15, 50), rng.uniform(-5, 5)).world_from_camera()
                 for h in headings]
        for warning in convention_warnings(_rig(_mistaken(mistake, truth))):
            assert "above the horizon" in warning
            for text, (left, right) in readings(False).items():
                if f"if {text}." in warning:
                    named += 1
                    for file_pose, true_pose in zip(_mistaken(mistake, truth), truth):
                        fixed = left @ file_pose[:3, :3] @ right
                        assert abs(looks_up_deg(fixed) - looks_up_deg(true_pose[:3, :3])) < 1e-6
                        assert abs(tilt_from_upright_deg(fixed) - tilt_from_upright_deg(true_pose[:3, :3])) < 1e-6
    assert named > 0 if mistake in ("z_up", "body") else True


def test_cameras_looking_up_are_told_even_where_no_convention_explains_them():
    from rigcal.upright import OPENGL, Y_DOWN

    ring = _mounted(0, "room")
    for pitch in (55.0, 70.0, 89.0):  # a Z-up ring with an overhead camera: steeper than 60°, no reading explains it
        overhead = Mount(np.array([0.0, 2.7, 0.0]), _heading(0.0), pitch).world_from_camera()
        (warning,) = convention_warnings(_rig(_as_if("z_up", ring + [overhead])))
        assert "above the horizon" in warning and (f"if {Z_UP}" in warning) is (pitch < 60), (pitch, warning)
        if pitch > 60:
            assert "Is that world rigcal's" in warning and "camera body or OpenGL axes" in warning
            (warning,) = convention_warnings(_rig(_as_if("z_up", ring + [overhead])), mcap=True)
            assert "--world-frame" in warning and "frame_id" in warning
    # OpenGL camera axes and a y-down world turn every camera alike (a half turn of both): both are named.
    (warning,) = convention_warnings(_rig(_mistaken("opengl", ring)))
    assert f"if {OPENGL}" in warning and Y_DOWN in warning and "cannot tell" in warning and "body frame" not in warning


def test_poses_from_an_initial_calibration_are_read_as_a_file_not_as_a_recording():
    from rigcal.io.calibration import Calibration
    from rigcal.upright import pose_source

    recording = Dataset(_rig(_mounted(0, "room")), {}, Path("r.mcap"), meta={"mcap": {}})
    assert pose_source(recording)["mcap"] is True
    init = Calibration(world_from_sensor={}, reference="cam0", source=Path("zup.json"))
    assert pose_source(recording, init) == {"mcap": False, "source": "the initial calibration zup.json"}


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
    assert "Perhaps why: in the input's world_from_camera camera" in said and "above the horizon" in said, said
    assert (Z_UP in said) is (world == "z_up") and ("a camera's own frame taken for the world" in said) is (world != "z_up")


def test_inspect_says_it_too(tmp_path, capsys):
    """`rigcal inspect` is where a user looks first: a Z-up file gets the same warning there."""
    from rigcal.cli import main
    from rigcal.io.hdf5 import write_depth_file

    scene, z_up = _scene_as(lambda p: _as_if("z_up", p), 160, 90)
    for name, rig in (("plain.h5", scene.initial), ("zup.h5", z_up)):
        assert main(["inspect", str(write_depth_file(tmp_path / name, rig, scene.observations))]) == 0
        said = capsys.readouterr().out.replace("\n", " ")
        assert ("if the world is Z-up" in said) is (name == "zup.h5"), said
