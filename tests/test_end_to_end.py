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
