"""Initial poses in another convention (a Z-up world, camera body frames, a camera's frame as the world) are told:
cameras that look up in the input's world are named, with the usual causes; rigs in rigcal's axes are not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal import poses
from rigcal.rig import Dataset, Rig
from rigcal.synth.cameras import Mount, corridor_mounts, room_mounts
from rigcal.upright import FILE_CAUSES, LOOKS_UP_DEG, convention_warnings, initial_pose_warnings, looks_up_deg

ROS = poses.RIGCAL_FROM_ROS[:3, :3]
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # ROS camera_link ← OpenCV axes
FLIP = np.diag([1.0, -1.0, -1.0])  # a half turn about x: OpenGL camera axes, or a world with y (and z) reversed


def _poses(world_from_camera: list[np.ndarray]) -> dict[str, np.ndarray]:
    return {f"cam{i}": p for i, p in enumerate(world_from_camera)}


def _mounted(seed: int, kind: str) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    mounts = room_mounts(4, 3.0, 2.5, rng) if kind == "room" else corridor_mounts(6, rng)
    return [m.world_from_camera() for m in mounts]


def _turned(world_from_camera: list[np.ndarray], left=np.eye(3), right=np.eye(3)) -> list[np.ndarray]:
    return [poses.make_pose(left @ p[:3, :3] @ right, left @ p[:3, 3]) for p in world_from_camera]


def _mistaken(kind: str, truth: list[np.ndarray]) -> list[np.ndarray]:
    """The poses a file would hold had its writer made mistake ``kind``."""
    return {
        "z_up": lambda: _turned(truth, ROS.T),
        "body": lambda: _turned(truth, right=BODY_FROM_OPTICAL.T),
        "opengl": lambda: _turned(truth, right=FLIP),
        "z_down": lambda: _turned(truth, ROS @ FLIP),  # a board on the floor as the world: z into the floor
        "inverted": lambda: [poses.invert(p) for p in truth],
        "reference": lambda: [poses.invert(truth[0]) @ p for p in truth],  # the reference camera's frame as the world
    }[kind]()


def _heading(deg: float) -> np.ndarray:
    return np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))])


@pytest.mark.parametrize("mistake", ["z_up", "body", "opengl", "z_down", "reference"])
def test_each_usual_mistake_on_a_room_rig_is_told(mistake):
    truth = _mounted(0, "room")
    assert max(looks_up_deg(p[:3, :3]) for p in truth) < -20 and convention_warnings(_poses(truth)) == []
    file = _mistaken(mistake, truth)
    (warning,) = convention_warnings(_poses(file))
    up = [n for n, p in _poses(file).items() if looks_up_deg(p[:3, :3]) >= LOOKS_UP_DEG]
    assert up and all(f"'{n}'" in warning for n in up) and "above the horizon" in warning
    assert FILE_CAUSES in warning and "x = x_ros, y = z_ros, z = -y_ros" in warning


def test_what_it_misses_is_what_it_says():
    """No camera looks up in these files, so nothing is said: a corridor whose cameras face across it in a Z-up
    world (they look down, rolled on their side), a Z-up bar whose cameras face rigcal's +z, and (here) inverted
    poses."""
    assert convention_warnings(_poses(_mistaken("z_up", _mounted(0, "corridor")))) == []
    assert convention_warnings(_poses(_mistaken("inverted", _mounted(0, "room")))) == []
    bar = [Mount(np.array([x, 2.0, 0.0]), _heading(d), 30.0).world_from_camera() for x, d in ((-1, -5), (1, 5))]
    assert convention_warnings(_poses(_mistaken("z_up", bar))) == []
    facing_back = [Mount(np.array([x, 2.0, 0.0]), _heading(180 + d), 30.0).world_from_camera() for x, d in ((-1, -5), (1, 5))]
    assert convention_warnings(_poses(_mistaken("z_up", facing_back))) != []  # facing rigcal −z they look up: told


def test_rigs_in_rigcal_axes_are_not_warned_about_unless_a_camera_looks_up():
    """Portrait, upside-down and straight-down cameras, alone, on one bar or in a ring: a rig calibrated on its floor
    looks down at it. A camera looking 20° up is told, whatever the rest: it sees little floor."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(2, 7))
        roll = rng.choice([0.0, 90.0, -90.0, 180.0], n) + rng.uniform(-3, 3, n)
        one_way = rng.random() < 0.5
        headings = rng.uniform(0, 360) + (rng.uniform(-15, 15, n) if one_way else rng.uniform(0, 360, n))
        pitch = rng.uniform(-15, 90, n)  # up to 15° above the horizon (a level camera still sees the floor)
        rig = [Mount(rng.normal(0, 2, 3), _heading(h), p, r).world_from_camera() for h, p, r in zip(headings, pitch, roll)]
        assert convention_warnings(_poses(rig)) == []
        rig[0] = Mount(np.zeros(3), _heading(0.0), -25.0).world_from_camera()
        assert "'cam0' looks 25° above the horizon" in convention_warnings(_poses(rig))[0]


def test_a_recording_is_told_what_its_transforms_must_be():
    """The MCAP reader turns every world from REP 103: the advice is about the recording's frames, not a turn."""
    read = [poses.RIGCAL_FROM_ROS @ p for p in _mounted(0, "room")]  # a world frame that was Y-up already
    (warning,) = convention_warnings(_poses(read), mcap=True, source="the poses the recording's transforms give")
    assert "Are the recording's transforms REP 103?" in warning and "--world-frame" in warning and "frame_id" in warning
    assert "--init" in warning and FILE_CAUSES not in warning


def test_each_camera_is_told_against_where_its_pose_came_from():
    """Poses from --init are read as a file's (rigcal's axes); the cameras --init has no pose for start from the
    input's, a recording's transforms here, and get the recording's advice."""
    from rigcal.io.calibration import Calibration

    looking_up = _mistaken("body", _mounted(0, "room"))  # every camera looks up
    recording = Dataset(None, {}, Path("r.mcap"), meta={"mcap": {}})  # only its kind matters here
    (alone,) = initial_pose_warnings(recording, _poses(looking_up))
    assert "in the poses the recording's transforms give cameras 'cam0', 'cam1', 'cam2', 'cam3'" in alone and "--world-frame" in alone
    init = Calibration(world_from_sensor={n: np.eye(4) for n in ("cam0", "cam1")}, reference="cam0", source=Path("part.json"))
    from_init, from_recording = initial_pose_warnings(recording, _poses(looking_up), init)
    assert "in the initial calibration part.json cameras 'cam0', 'cam1' look" in from_init and FILE_CAUSES in from_init
    assert "transforms give cameras 'cam2', 'cam3' look" in from_recording and "--world-frame" in from_recording


def _scene_as(mistake: str, width: int, height: int):
    from rigcal.synth import SynthConfig, generate

    scene = generate(SynthConfig(scene="furnished", width=width, height=height, frames=1, seed=0))
    names = scene.initial.names
    turned = dict(zip(names, _mistaken(mistake, [scene.initial.world_from_camera[n] for n in names])))
    return scene, Rig(scene.initial.sensors, turned, scene.initial.reference)


def test_refine_warns_of_a_z_up_world():
    """End to end on a scene whose poses were written in a Z-up world: the levelling stage takes a wall for
    the floor (nothing in the depth says otherwise), and the run's warnings say what the poses look like."""
    import rigcal

    scene, z_up = _scene_as("z_up", 640, 360)
    for rig, warned in ((scene.initial, False), (z_up, True)):
        result = rigcal.refine(Dataset(rig, scene.observations, Path("zup.h5")), stage="ground")
        said = [w for w in result.warnings if w.stage == "input" and "above the horizon" in w.message]
        assert bool(said) is warned


@pytest.mark.parametrize("world", ["z_up", "reference"])
def test_a_run_that_finds_no_floor_says_why_it_may_be(world):
    """At 320×180 the Z-up scene's walls are too small for a floor, and a world that is the reference camera's own
    frame (y down) has none: the error that ends the run says what the poses look like (else lost with the run)."""
    import rigcal
    from rigcal.errors import CalibrationError

    scene, turned = _scene_as(world, 320, 180)
    assert rigcal.refine(Dataset(scene.initial, scene.observations, Path("s.h5")), stage="ground").warnings == []
    with pytest.raises(CalibrationError, match="no camera sees a usable floor") as failed:
        rigcal.refine(Dataset(turned, scene.observations, Path("s.h5")), stage="ground")
    said = " ".join(failed.value.__notes__)  # a note: the stage's own message stays as its class writes it
    assert str(failed.value).startswith("no camera sees a usable floor") and "Perhaps why" not in str(failed.value)
    assert said.startswith("Perhaps why: in the input's world_from_camera camera") and "above the horizon" in said, said
    assert FILE_CAUSES in said


def test_inspect_says_it_too_and_a_failed_refine_prints_why(tmp_path, capsys):
    """`rigcal inspect` is where a user looks first: a Z-up file gets the same warning there; and `refine`'s one
    error line carries the note."""
    from rigcal.cli import main
    from rigcal.io.hdf5 import write_depth_file

    scene, z_up = _scene_as("z_up", 160, 90)
    for name, rig in (("plain.h5", scene.initial), ("zup.h5", z_up)):
        assert main(["inspect", str(write_depth_file(tmp_path / name, rig, scene.observations))]) == 0
        said = capsys.readouterr().out.replace("\n", " ")
        assert ("above the horizon" in said) is (name == "zup.h5"), said
    scene, reference = _scene_as("reference", 320, 180)
    path = write_depth_file(tmp_path / "reference.h5", reference, scene.observations)
    assert main(["refine", str(path), "--stage", "ground", "-q", "-o", str(tmp_path / "out")]) == 3
    said = capsys.readouterr()
    line = (said.out + said.err).replace("\n", " ")
    assert "error: no camera sees a usable floor" in line and "Perhaps why: in the input's world_from_camera" in line, line
