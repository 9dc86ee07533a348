"""synth → refine → outputs, through the command line, as a user runs it."""

import json

import numpy as np
import pycolmap
import pytest

from rigcal.cli import main
from rigcal.evaluate import camera_errors
from rigcal.io.calibration import read_calibration
from rigcal.io.hdf5 import read_depth_file
from rigcal.rig import Rig


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    assert main(["synth", str(out), "--scene", "furnished", "--frames", "3", "--seed", "4"]) == 0  # HD720, as a ZED records
    return out


def _errors(out, scene_dir):
    sensors = read_depth_file(scene_dir / "scene.h5").rig.sensors
    truth = read_calibration(scene_dir / "truth.json")
    est = read_calibration(out / "calibration.json")
    return camera_errors(Rig(sensors, est.world_from_sensor, truth.reference), Rig(sensors, truth.world_from_sensor, truth.reference))


@pytest.mark.parametrize("stage", ["ground", "icp"])
def test_refine_writes_every_output(scene_dir, tmp_path, capsys, stage):
    before = (scene_dir / "scene.h5").read_bytes()
    out = tmp_path / "out"
    code = main(["refine", str(scene_dir / "scene.h5"), "--stage", stage, "-o", str(out), "--truth", str(scene_dir / "truth.json")])
    printed = capsys.readouterr().out
    assert code == 0
    assert (scene_dir / "scene.h5").read_bytes() == before
    doc = json.loads((out / "calibration.json").read_text())
    assert [s["name"] for s in doc["stages"]] == (["ground"] if stage == "ground" else ["ground", "icp"])
    assert set(doc["sensors"]) == {"cam0", "cam1", "cam2", "cam3"}
    rigs = pycolmap.read_rig_config(str(out / "rig_config.json"))
    assert sum(c.ref_sensor for c in rigs[0].cameras) == 1
    html = (out / "report.html").read_text()
    assert "cam3" in html and "<svg" in html and "rigcal calibration report" in html
    assert "refined error against truth" in printed
    errors = _errors(out, scene_dir)
    assert max(e.gravity_deg for e in errors.values()) < 0.15  # limited by the synthetic depth bias (~0.13° here)
    assert max(e.height_mm for e in errors.values()) < 5
    if stage == "icp":
        # From ~1.5° / 100 mm to the accuracy the static depth bias allows (~0.2° / 25 mm, see docs/BENCHMARKS.md).
        assert max(e.rotation_deg for e in errors.values()) < 0.3
        assert max(e.translation_mm for e in errors.values()) < 30


def test_reference_option_changes_the_rig_frame(scene_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["refine", str(scene_dir / "scene.h5"), "--stage", "ground", "--reference", "cam2", "-o", str(out), "-q"]) == 0
    rigs = pycolmap.read_rig_config(str(out / "rig_config.json"))
    ref = [c.image_prefix for c in rigs[0].cameras if c.ref_sensor]
    assert ref == ["cam2/"]
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["reference"] == "cam2"
    np.testing.assert_allclose(np.array(doc["sensors"]["cam2"]["cam_from_rig"]), np.eye(4), atol=1e-12)


def test_a_run_started_at_the_truth_counts_its_changes_from_the_initial_calibration(scene_dir, tmp_path, capsys):
    """``--start-from`` moves where the registration starts, not the initial calibration: every camera's
    correction is still counted from the file's poses (here about their error against the truth, the
    reference's levelling aside), and the result is as accurate as from the file's poses."""
    out = tmp_path / "out"
    truth = scene_dir / "truth.json"
    assert main(["refine", str(scene_dir / "scene.h5"), "--start-from", str(truth), "-o", str(out), "-q"]) == 0
    doc = json.loads((out / "calibration.json").read_text())
    initial, true = read_depth_file(scene_dir / "scene.h5").rig.world_from_camera, read_calibration(truth).world_from_sensor
    off = {n: 1000 * np.linalg.norm(initial[n][:3, 3] - true[n][:3, 3]) for n in initial}  # each camera's own, in the world
    for name, mm in off.items():  # 25-84 mm here; the refined cameras are within 30 mm of the truth
        assert abs(doc["sensors"][name]["correction"]["translation_mm"] - mm) < 35, name
    assert max(off.values()) > 70
    errors = _errors(out, scene_dir)
    assert max(e.rotation_deg for e in errors.values()) < 0.3 and max(e.translation_mm for e in errors.values()) < 30


def test_a_start_naming_no_camera_of_the_input_is_refused(scene_dir, tmp_path, capsys):
    other = tmp_path / "other.json"
    doc = json.loads((scene_dir / "truth.json").read_text())
    doc["sensors"] = {f"x{n}": s for n, s in doc["sensors"].items()}
    doc["reference"] = "xcam0"
    other.write_text(json.dumps(doc))
    assert main(["refine", str(scene_dir / "scene.h5"), "--start-from", str(other), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    assert f"{other}: sensors: names no camera of the input" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("turn_deg, shift_m", [(90.0, 0.0), (0.0, 5.0)])
def test_a_start_in_another_world_frame_is_refused(scene_dir, tmp_path, capsys, turn_deg, shift_m):
    """A start turned 90° or shifted 5 m was refined into its own world with exit 0 and no word (the relative
    poses fine, every world pose and the reported corrections 90° / 5 m off)."""
    a = np.radians(turn_deg)
    world = np.array([[np.cos(a), 0, np.sin(a), shift_m], [0, 1, 0, 0], [-np.sin(a), 0, np.cos(a), 0], [0, 0, 0, 1]])
    doc = json.loads((scene_dir / "truth.json").read_text())
    for sensor in doc["sensors"].values():
        sensor["world_from_sensor"] = (world @ np.array(sensor["world_from_sensor"])).tolist()
    other = tmp_path / "other.json"
    other.write_text(json.dumps(doc))
    assert main(["refine", str(scene_dir / "scene.h5"), "--start-from", str(other), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{other}: camera 'cam0': world_from_sensor: is " in err and "another world frame" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_run_started_from_an_earlier_one_keeps_its_reference_and_says_where_it_started(scene_dir, tmp_path, capsys):
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["refine", str(scene_dir / "scene.h5"), "--stage", "ground", "--reference", "cam2", "-o", str(first), "-q"]) == 0
    start = first / "calibration.json"
    assert main(["refine", str(scene_dir / "scene.h5"), "--stage", "ground", "--start-from", str(start), "-o", str(second), "-q"]) == 0
    doc = json.loads((second / "calibration.json").read_text())
    assert doc["reference"] == "cam2" and doc["start_from"] == str(start) and "init" not in doc
    assert f"started from {start}" in (second / "report.html").read_text()
    partial = tmp_path / "partial.json"  # a start without cam3: it starts from the initial calibration, and is told so
    started = json.loads(start.read_text())
    del started["sensors"]["cam3"]
    partial.write_text(json.dumps(started))
    assert main(["refine", str(scene_dir / "scene.h5"), "--stage", "ground", "--start-from", str(partial), "-o", str(tmp_path / "third"), "-q"]) == 0
    warnings = json.loads((tmp_path / "third" / "calibration.json").read_text())["warnings"]
    assert any(f"{partial} has no pose for camera(s) cam3" in w["message"] for w in warnings)


def test_a_camera_no_edge_ties_stays_at_its_initial_calibration_in_a_run_started_elsewhere(scene_dir, tmp_path, capsys):
    """What no edge sees stays where the initial calibration puts it relative to the reference, as the prior
    holds it: a camera with no depth came out at its pose in the start file (here the truth), 'moved by 2.18° /
    81 mm'. Relative to the reference it now sits as in a run from the initial calibration."""
    import h5py

    blind = tmp_path / "blind.h5"
    blind.write_bytes((scene_dir / "scene.h5").read_bytes())
    with h5py.File(blind, "r+") as f:
        f["cameras/cam3/pooled_depth"][...] = 0.0
        f["cameras/cam3/raw_frames/depth_map"][...] = 0.0
    out, plain = tmp_path / "out", tmp_path / "plain"
    assert main(["refine", str(blind), "--start-from", str(scene_dir / "truth.json"), "-o", str(out), "-q"]) == 0
    assert main(["refine", str(blind), "-o", str(plain), "-q"]) == 0
    doc, alone = (json.loads((d / "calibration.json").read_text()) for d in (out, plain))
    np.testing.assert_allclose(np.array(doc["sensors"]["cam3"]["cam_from_rig"]), np.array(alone["sensors"]["cam3"]["cam_from_rig"]), atol=1e-6)
    true = read_calibration(scene_dir / "truth.json").world_from_sensor
    truth_from_rig = np.linalg.inv(true["cam3"]) @ true["cam0"]
    assert np.abs(np.array(doc["sensors"]["cam3"]["cam_from_rig"]) - truth_from_rig).max() > 0.01  # not the start's
    assert any("cam3" in w["message"] and "where its initial calibration puts it" in w["message"] for w in doc["warnings"])


def test_a_refinement_with_another_reference_is_a_valid_start(tmp_path):
    """The check of the start's world allows for the earlier run having held another camera as its reference:
    a 6-camera corridor refined with cam0 as the reference, the accuracy stated as 1°/2.5 cm, and started from
    with cam4 as the reference, was refused ("cam4 is 0.5° / 171 mm from the initial calibration, more than the
    3.0° / 75 mm ...")."""
    stated = ["--initial-rotation", "1", "--initial-translation", "0.025"]
    scene = tmp_path / "scene"
    assert main(["synth", str(scene), "--scene", "corridor", "--seed", "1", "--frames", "2", "--width", "640"]) == 0
    assert main(["refine", str(scene / "scene.h5"), "-o", str(tmp_path / "first"), "-q", *stated]) == 0
    again = ["refine", str(scene / "scene.h5"), "-o", str(tmp_path / "again"), "-q", *stated, "--reference", "cam4"]
    assert main([*again, "--start-from", str(tmp_path / "first" / "calibration.json")]) == 0


def test_refine_does_not_load_open3d(scene_dir, tmp_path):
    """Open3D's import alone takes 0.4-2.4 s on the 2-core machine, a tenth of a 4-camera run or more:
    ``rigcal refine`` (every stage and the report) must not need it."""
    import subprocess
    import sys

    probe = (
        "import sys; from rigcal.cli import main; "
        f"code = main(['refine', {str(scene_dir / 'scene.h5')!r}, '--stage', 'icp', '-q', '-o', {str(tmp_path / 'out')!r}]); "
        "print('loaded:', code, sorted(m for m in sys.modules if m.split('.')[0] == 'open3d'))"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=600)
    assert run.stdout.strip().splitlines()[-1] == "loaded: 0 []", run.stdout[-500:] + run.stderr[-2000:]
