"""validate: a correct calibration holds, a knocked camera is named (HDF5 snapshot and MCAP replay)."""

import json

import numpy as np
import pytest

from rigcal import poses
from rigcal.cli import main
from rigcal.io.mcap import knock_pose, write_scene_mcap
from rigcal.synth import SynthConfig, generate, truth_json, write_scene

from conftest import damage_chunks, filter_mcap, message_span, strip_summary


@pytest.fixture(scope="module")
def scene():
    return generate(SynthConfig(scene="furnished", width=1280, height=720, frames=6, seed=2))


@pytest.fixture(scope="module")
def files(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("validate")
    paths = write_scene(scene, out)
    knocked = truth_json(scene)
    pose = np.array(knocked["sensors"]["cam1"]["world_from_sensor"])
    knocked["sensors"]["cam1"]["world_from_sensor"] = knock_pose(pose, 1.0, 0.02).tolist()
    (out / "knocked.json").write_text(json.dumps(knocked))
    return paths["depth"], paths["truth"], out / "knocked.json"


def test_true_calibration_holds(files, tmp_path, capsys):
    """... and says to within what where the data's 3σ is beyond the tolerance (here every camera's translation:
    σ 11 mm, 3σ 32-34 mm against 25 mm): a 27 mm knock had "held" with not a word."""
    depth, truth, _ = files
    assert main(["validate", str(depth), "--calibration", str(truth), "-o", str(tmp_path), "-q"]) == 0
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert doc["verdict"] == "holds" and doc["moved"] == []
    beyond = [n for n, c in doc["cameras"].items() if n != "cam0" and 3 * c["sigma_translation_mm"] > 25]
    assert beyond and "holds_within" not in doc["cameras"]["cam0"]
    for name in beyond:
        c = doc["cameras"][name]
        assert c["holds"] is True and c["holds_within"]["translation_mm"] == pytest.approx(3 * c["sigma_translation_mm"], abs=0.5)
        assert c["why"][0].startswith(f"holds to within {c['holds_within']['rotation_deg']:.2f}° / {c['holds_within']['translation_mm']:.0f} mm")


def test_a_snapshot_with_every_camera_but_the_reference_moved_says_the_reference_may_have(files, tmp_path, capsys):
    """The reference knocked by 1° / 2 cm: every other camera is named, as one check must (every pose is relative
    to the reference), and now a warning says that more likely the reference moved; it had said nothing."""
    depth, truth, _ = files
    doc = json.loads(truth.read_text())
    doc["sensors"]["cam0"]["world_from_sensor"] = knock_pose(np.array(doc["sensors"]["cam0"]["world_from_sensor"]), 1.0, 0.02).tolist()
    cal = tmp_path / "reference_knocked.json"
    cal.write_text(json.dumps(doc))
    assert main(["validate", str(depth), "--calibration", str(cal), "-o", str(tmp_path / "out"), "-q"]) == 1
    result = json.loads((tmp_path / "out" / "validation.json").read_text())
    assert result["moved"] == ["cam1", "cam2", "cam3"]
    assert any(w.startswith("every camera except the reference 'cam0' appears to have moved: more likely the reference camera "
                            "itself moved (one check cannot tell") for w in result["warnings"])


def test_a_snapshot_written_where_a_replay_was_leaves_no_plot_of_that_replay(files, tmp_path):
    depth, truth, _ = files
    (tmp_path / "validation.svg").write_text("<svg>an earlier replay's plot</svg>")
    assert main(["validate", str(depth), "--calibration", str(truth), "--stage", "ground", "-o", str(tmp_path), "-q"]) == 0
    assert (tmp_path / "validation.json").exists() and not (tmp_path / "validation.svg").exists()


def test_knocked_camera_is_named(files, tmp_path, capsys):
    depth, _, knocked = files
    assert main(["validate", str(depth), "--calibration", str(knocked), "-o", str(tmp_path), "-q"]) == 1
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert doc["moved"] == ["cam1"]
    cam1 = doc["cameras"]["cam1"]
    assert 0.6 < cam1["correction_rotation_deg"] < 1.4  # the knock was 1° of yaw and 2 cm
    assert "cam1" in capsys.readouterr().out


def test_the_ground_stage_alone_says_it_did_not_check_yaw_or_horizontal_position(files, tmp_path, capsys):
    """--stage ground levels on the floor only: a 1° / 2 cm knock of yaw and position "held", with not a word."""
    depth, _, knocked = files
    code = main(["validate", str(depth), "--calibration", str(knocked), "--stage", "ground", "-o", str(tmp_path), "-q"])
    out = " ".join(capsys.readouterr().out.split())
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert code == 0 and doc["cameras"]["cam1"]["unobserved"] == ["ry", "tx", "tz"] and "unobserved" not in doc["cameras"]["cam0"]
    assert "camera 'cam1' is not checked along ry, tx, tz: nothing in the data ties it to the reference there" in out


def test_replay_catches_a_knock_part_way_through(scene, tmp_path, capsys):
    rec = tmp_path / "knock.mcap"
    meta = write_scene_mcap(scene, rec, knock_camera="cam2", knock_at=0.5)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_json(scene)))
    code = main(["validate", str(rec), "--calibration", str(truth), "--windows", "2", "-o", str(tmp_path), "-q"])
    assert code == 1
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert list(doc["moved"]) == ["cam2"]
    assert doc["moved"]["cam2"]["since_s"] == pytest.approx(doc["windows"][1]["start_s"])
    # When: after the middle of the window that held, before the middle of the first that did not (pooled frames
    # show a move that covers most of a window; "moved at about" the second window's start said more than it knew).
    w0, w1 = doc["windows"]
    assert doc["moved"]["cam2"]["between_s"] == pytest.approx([(w0["start_s"] + w0["end_s"]) / 2, (w1["start_s"] + w1["end_s"]) / 2], abs=1e-3)
    assert doc["moved"]["cam2"]["correction_rotation_deg"] == w1["cameras"]["cam2"]["correction_rotation_deg"]
    out = " ".join(capsys.readouterr().out.split())
    # To as many decimals as the windows are short (0.2 s here; it said "between about 0.1 and 0.3 s").
    between = doc["moved"]["cam2"]["between_s"]
    assert f"camera 'cam2' moved between about {between[0]:.2f} and {between[1]:.2f} s" in out
    # By how much: the knock turned cam2 by 1° about its own centre and moved that centre by 20 mm
    # (the translation of now·first⁻¹ would add the turn's lever arm about the world origin).
    assert doc["moved"]["cam2"]["rotation_deg"] == pytest.approx(1.0, abs=0.3)
    assert doc["moved"]["cam2"]["translation_mm"] == pytest.approx(20.0, abs=6.0)
    svg = (tmp_path / "validation.svg").read_text()
    assert svg.startswith("<svg") and "correction limit 25 mm" in svg and "cam2 (moved)" in svg
    assert "<circle" in svg and "stroke='#b42318' stroke-width='2'/>" in svg  # the knocked window ringed in red
    assert meta["knock"]["camera"] == "cam2"


def test_replay_windows_cover_the_depth_frames_not_a_tf_static_logged_long_before(scene, tmp_path):
    """A /tf_static logged 100 s before the first depth frame: the windows spanned the whole recording, so the first
    held no depth and was skipped, the second pooled the frames before and after the knock together, and the knock
    of cam2 went unnamed."""
    from rigcal.io.mcap import recording_depth_span

    rec = tmp_path / "early_tf.mcap"
    meta = write_scene_mcap(scene, rec, knock_camera="cam2", knock_at=0.5, tf_lead_s=100.0)
    first, last, frames = recording_depth_span(rec)
    assert frames == 6
    stamps = [s for c in meta["cameras"].values() for s in c["stamps_ns"]]
    assert first == pytest.approx(100.002, abs=1e-6) and last == pytest.approx(100.002 + (max(stamps) - min(stamps)) / 1e9, abs=1e-6)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_json(scene)))
    code = main(["validate", str(rec), "--calibration", str(truth), "--windows", "2", "-o", str(tmp_path), "-q"])
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert code == 1 and list(doc["moved"]) == ["cam2"], doc["warnings"]
    w0, w1 = doc["windows"]
    assert w0["start_s"] == pytest.approx(first, abs=1e-3) and w1["end_s"] == pytest.approx(last, abs=1e-3)
    assert w0["start_s"] < meta["knock"]["time_s"] < w1["end_s"] and not any("skipped" in w for w in doc["warnings"])
    # The plot's time axis spans the windows, not the 100 s before them (they were squeezed into 1.5 px).
    svg = (tmp_path / "validation.svg").read_text()
    xs = [float(p.split(",")[0]) for line in svg.split("<polyline points='")[1:] for p in line.split("'")[0].split()]
    assert max(xs) - min(xs) > 200 and f"time (s), {w0['start_s']:.2f} →" in svg


@pytest.fixture(scope="module")
def late_knock(tmp_path_factory):
    """A 640×360 recording of 8 frames, cam2 knocked at 0.8 of it, and its calibration."""
    out = tmp_path_factory.mktemp("late")
    small = generate(SynthConfig(scene="furnished", width=640, height=360, frames=8, seed=2))
    meta = write_scene_mcap(small, out / "late.mcap", knock_camera="cam2", knock_at=0.8)
    (out / "truth.json").write_text(json.dumps(truth_json(small)))
    return out / "late.mcap", out / "truth.json", meta


def test_a_replay_whose_last_chunks_are_damaged_does_not_hold(late_knock, tmp_path, capsys):
    """The chunks holding the knocked frames damaged: the last window had no depth left and was skipped, and the
    replay said "holds", exit 0, with or without the file's index (without it, the damaged frames were not even
    in the depth span). Frames were lost there: the cameras are unchecked after the last window that checked them."""
    rec, truth, meta = late_knock
    bad, bare = tmp_path / "bad.mcap", tmp_path / "bare.mcap"
    assert damage_chunks(rec, bad, meta["knock"]["time_s"] - 0.01) >= 4
    strip_summary(bad, bare)
    for path in (bad, bare):
        code = main(["validate", str(path), "--calibration", str(truth), "--windows", "4", "-o", str(tmp_path / path.stem), "-q"])
        doc = json.loads((tmp_path / path.stem / "validation.json").read_text())
        assert code == 1 and doc["verdict"] == "unchecked" and set(doc["not_checked_after"]) == {"cam0", "cam1", "cam2", "cam3"}, path
        assert max(doc["not_checked_after"].values()) < meta["knock"]["time_s"] + 0.01
    assert "could not be checked" in " ".join(capsys.readouterr().out.split())


def test_replay_windows_are_at_most_as_long_as_asked_and_hold_a_frame_of_each_camera(late_knock, tmp_path):
    """--window-s 0.3 over 0.48 s of depth made one window (the count was rounded down), and the knock in it went
    unnamed; and windows shorter than the frames are apart parted one set of frames (a camera a few ms after the
    others alone in a window, never checked)."""
    from rigcal.io.calibration import read_calibration
    from rigcal.replay import replay_validate, time_windows

    assert len(time_windows(0.476, 0.3, 4)) == 2 and len(time_windows(1.0, 0.5, 4)) == 2 and len(time_windows(1.00001, 0.5, 4)) == 2
    rec, truth, _ = late_knock
    cal = read_calibration(truth)
    replay = replay_validate(rec, cal, window_s=0.3)
    assert len(replay.windows) == 2 and max(w["end_s"] - w["start_s"] for w in replay.windows) <= 0.3
    many = replay_validate(rec, cal, windows=20)
    assert len(many.windows) == 8 and any("the recording is replayed in 8" in w for w in many.warnings)
    assert all(len(w["cameras"]) == 4 for w in many.windows)


def test_replay_of_a_clean_recording_holds(scene, tmp_path):
    rec = tmp_path / "clean.mcap"
    write_scene_mcap(scene, rec)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_json(scene)))
    assert main(["validate", str(rec), "--calibration", str(truth), "--windows", "2", "-q"]) == 0


def test_replay_names_a_knocked_reference_camera(scene, tmp_path):
    rec = tmp_path / "ref.mcap"
    write_scene_mcap(scene, rec, knock_camera="cam0", knock_at=0.5)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps(truth_json(scene)))
    assert main(["validate", str(rec), "--calibration", str(truth), "--windows", "2", "-o", str(tmp_path), "-q"]) == 1
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert list(doc["moved"]) == ["cam0"] and "the reference moved" in doc["moved"]["cam0"]["why"][0]  # and no other
    # By how much: the others' common turn and shift (the knock was 1° of yaw and 20 mm); they were "shifted by 34 mm".
    assert doc["moved"]["cam0"]["rotation_deg"] == pytest.approx(1.0, abs=0.3)
    assert doc["moved"]["cam0"]["translation_mm"] == pytest.approx(20.0, abs=6.0)


def test_replay_names_a_reference_camera_shifted_without_turning(scene, tmp_path):
    """The reference shifted 3 cm sideways, not turned: the others all change alike, each by less than the median
    term excused, so the replay had named one of them (2 cm: said it holds). Their common shift names the
    reference, by about how much it moved."""
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    rec = tmp_path / "ref_shift.mcap"
    write_scene_mcap(scene, rec, knock_camera="cam0", knock_at=0.5, knock_yaw_deg=0.0, knock_translation_m=0.03)
    replay = replay_validate(rec, Calibration(scene.truth.reference, dict(scene.truth.world_from_camera)), windows=2)
    assert list(replay.moved) == ["cam0"]
    assert replay.moved["cam0"]["why"][0].startswith("the other cameras all shifted by about")
    assert replay.moved["cam0"]["translation_mm"] == pytest.approx(30.0, abs=8.0)
    assert replay.moved["cam0"]["rotation_deg"] < 0.2


def test_a_camera_the_data_cannot_check_does_not_hold(files, tmp_path, capsys):
    """cam1 sees no floor (a wall facing it): it is left where the calibration put it, and that is no evidence that it holds."""
    import shutil

    import h5py

    depth, truth, _ = files
    broken = tmp_path / "broken.h5"
    shutil.copy(depth, broken)
    with h5py.File(broken, "r+") as f:
        for key in list(f["cameras/cam1"]):
            if "depth" in key or key == "raw_frames":
                del f["cameras/cam1"][key]
        f["cameras/cam1"].create_dataset("pooled_depth", data=np.full((720, 1280), 2.0, dtype=np.float32))  # a wall facing it: no floor
    assert main(["validate", str(broken), "--calibration", str(truth), "-o", str(tmp_path), "-q"]) == 1
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert doc["verdict"] == "unchecked" and doc["unchecked"] == ["cam1"] and doc["moved"] == []
    assert doc["cameras"]["cam1"]["holds"] is None and all(doc["cameras"][n]["holds"] for n in ("cam0", "cam2", "cam3"))
    assert "could not check: cam1" in capsys.readouterr().out


def test_a_snapshot_says_the_calibrations_cameras_it_has_no_data_of_are_unchecked(files, tmp_path, capsys):
    """A camera of the calibration the data lacks was passed over in silence and the verdict "holds" (exit 0)."""
    depth, truth, _ = files
    doc = json.loads(truth.read_text())
    doc["sensors"]["cam9"] = doc["sensors"]["cam1"]
    (tmp_path / "more.json").write_text(json.dumps(doc))
    assert main(["validate", str(depth), "--calibration", str(tmp_path / "more.json"), "-o", str(tmp_path), "-q"]) == 1
    out = json.loads((tmp_path / "validation.json").read_text())
    assert out["verdict"] == "unchecked" and out["unchecked"] == ["cam9"] and out["moved"] == []
    assert out["cameras"]["cam9"] == {"holds": None, "why": ["no frames of it in the data"], "flags": []}
    assert "could not check: cam9" in capsys.readouterr().out


def test_intrinsics_that_are_not_the_calibrations_are_a_warning(files, tmp_path):
    """fx halved (another camera, or the calibration of another rig) passed without a word; the same camera at
    another resolution (every figure scaled with the image) is no mismatch."""
    from rigcal.io.calibration import read_calibration
    from rigcal.io.hdf5 import read_depth_file
    from rigcal.validate import intrinsics_mismatch

    depth, truth, _ = files
    dataset = read_depth_file(depth)
    assert intrinsics_mismatch(read_calibration(truth), dataset) == []
    doc = json.loads(truth.read_text())
    doc["sensors"]["cam2"]["intrinsics"]["fx"] /= 2
    for name in ("cam1", "cam3"):  # at half the resolution
        entry = doc["sensors"][name]
        entry["intrinsics"] = {k: v / 2 for k, v in entry["intrinsics"].items()}
        entry["width"], entry["height"] = entry["width"] // 2, entry["height"] // 2
    (tmp_path / "other.json").write_text(json.dumps(doc))
    warnings = intrinsics_mismatch(read_calibration(tmp_path / "other.json"), dataset)
    assert len(warnings) == 1 and warnings[0].startswith("camera 'cam2': the data's intrinsics (fx ") and "of this rig" in warnings[0]
    doc["sensors"]["cam2"]["intrinsics"]["fx"] *= 2
    doc["sensors"]["cam2"]["intrinsics"]["cy"] *= 0.8  # only cy differs: the figures shown must differ too
    (tmp_path / "other.json").write_text(json.dumps(doc))
    (warning,) = intrinsics_mismatch(read_calibration(tmp_path / "other.json"), dataset)
    ours, theirs = warning.split("intrinsics (")[1].split(") are not the calibration's (")
    assert ours != theirs.split(")")[0]


def test_a_calibration_without_every_camera_is_refused(files, tmp_path, capsys):
    depth, truth, _ = files
    doc = json.loads(truth.read_text())
    del doc["sensors"]["cam2"]
    (tmp_path / "partial.json").write_text(json.dumps(doc))
    assert main(["validate", str(depth), "--calibration", str(tmp_path / "partial.json"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "partial.json" in err and "cam2" in err and "Traceback" not in err


def test_replay_judges_a_camera_missing_from_some_windows_on_the_others(scene, tmp_path, capsys):
    """cam1 has no frames in the first half: those windows check the other cameras, the later ones cam1 too."""
    full = tmp_path / "full.mcap"
    write_scene_mcap(scene, full)
    middle = sum(message_span(full)) // 2
    late = tmp_path / "late.mcap"
    filter_mcap(full, late, lambda topic, t: not (topic.startswith("/cam1/") and "camera_info" not in topic and t < middle))
    truth = tmp_path / "truth.json"
    calibration = truth_json(scene)
    # A camera the recording does not have: nothing checks it, so the calibration cannot be said to hold for it
    # (it was passed over, and the verdict "holds" was exit 0, which says every camera holds).
    calibration["sensors"]["cam9"] = calibration["sensors"]["cam1"]
    truth.write_text(json.dumps(calibration))
    code = main(["validate", str(late), "--calibration", str(truth), "--windows", "4", "-o", str(tmp_path), "-q"])
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert code == 1 and doc["verdict"] == "unchecked" and doc["unchecked"] == ["cam9"] and not doc["moved"], doc["warnings"]
    assert len(doc["warnings"]) == len(set(doc["warnings"])) and [w for w in doc["warnings"] if "cam9" in w] == [
        "no window of the recording that could be checked has frames of camera(s) cam9 of the calibration: they are unchecked"]
    assert "camera 'cam9' could not be checked: no frames" in " ".join(capsys.readouterr().out.split())
    assert "cam1" not in doc["windows"][0]["cameras"] and "cam1" in doc["windows"][-1]["cameras"]
    assert any("no frames of camera(s) cam1" in w for w in doc["warnings"])
    assert (tmp_path / "validation.svg").read_text().startswith("<svg")


def test_a_change_along_what_a_camera_barely_sees_is_not_a_move():
    """Between windows the static bias cancels but the random part of a weakly seen axis does not: a far-side
    corridor camera's x wandered 25 mm (σ 57 mm) while its neighbours moved a few; a 1° turn is still a move."""
    from types import SimpleNamespace

    from rigcal import poses
    from rigcal.replay import FirstSeen, _moved_since_first
    from rigcal.validate import Tolerances

    def check(shifts, sigma_x, turned=None):
        refined = {n: poses.make_pose(poses.so3_exp([0, np.radians(1.0), 0]) if n == turned else np.eye(3), [dx, 0, 0])
                   for n, dx in shifts.items()}
        cameras = {n: {"sigma_axes": [0.07, 0.37, 0.07, sigma_x.get(n, 10.0), 10.0, 10.0]} for n in shifts}
        return SimpleNamespace(refined=refined, cameras=cameras, unchecked=[], floor_only=[])

    names = ["cam0", "cam1", "cam2", "cam3", "cam4", "cam5"]
    before = check(dict.fromkeys(names, 0.0), {})
    first = {n: FirstSeen(before.refined[n], 0.0, np.array(before.cameras[n]["sigma_axes"])) for n in names}
    wander = {"cam0": 0.0, "cam1": 0.0087, "cam2": -0.0002, "cam3": 0.0169, "cam4": 0.0029, "cam5": 0.0252}
    moved = _moved_since_first(first, check(wander, {"cam5": 57.0, "cam3": 36.0, "cam1": 43.0}), Tolerances(), "cam0")
    assert not any(c.moved for c in moved.values())
    # The same wander with the σ term left out is what used to be reported as a move.
    assert _moved_since_first(first, check(wander, {"cam5": 57.0}), Tolerances(change_sigma_share=0.0), "cam0")["cam5"].moved
    knocked = _moved_since_first(first, check(wander, {"cam5": 57.0, "cam3": 36.0, "cam1": 43.0}, turned="cam2"), Tolerances(), "cam0")
    assert [n for n, c in knocked.items() if c.moved] == ["cam2"]


def _turned(turns_deg: dict[str, float], unobserved: dict[str, list[str]] | None = None, sigma_ry: float = 0.05):
    """One window's check in which each camera turned about the vertical by ``turns_deg``."""
    from types import SimpleNamespace

    from rigcal import poses

    refined = {n: poses.make_pose(poses.so3_exp([0, np.radians(d), 0]), [0, 0, 0]) for n, d in turns_deg.items()}
    cameras = {n: {"sigma_axes": [0.07, sigma_ry, 0.07, 5.0, 5.0, 5.0], "unobserved": (unobserved or {}).get(n, [])} for n in turns_deg}
    return SimpleNamespace(refined=refined, cameras=cameras, unchecked=[], floor_only=[])


def _moved(turns_deg, **kw) -> dict:
    from rigcal.replay import _first_seen, _moved_since_first
    from rigcal.validate import Tolerances

    before = _turned(dict.fromkeys(turns_deg, 0.0), kw.get("unobserved"), kw.get("sigma_ry", 0.05))
    first = {n: _first_seen(before, n, 0.0) for n in turns_deg}
    return _moved_since_first(first, _turned(turns_deg, **kw), Tolerances(), "cam0")


def test_the_reference_moved_when_all_the_others_turned_together():
    moved = _moved({"cam0": 0.0, "cam1": -1.0, "cam2": -0.95, "cam3": -1.05})
    assert [n for n, c in moved.items() if c.moved] == ["cam0"]
    assert "turned by about -1.00° about ry" in moved["cam0"].why and "reference moved" in moved["cam0"].why
    # One of them wandering off does not hide it; two of three going their own ways is no common turn.
    assert _moved({"cam0": 0.0, "cam1": -1.0, "cam2": 0.1, "cam3": -1.05})["cam0"].moved
    assert not _moved({"cam0": 0.0, "cam1": -1.0, "cam2": 0.1, "cam3": 0.9})["cam0"].moved


def test_one_knocked_camera_of_a_three_camera_rig_is_not_a_reference_move():
    """The old rule took the median of the others' |turn|: with two others, one knocked by 1° made it 0.5°."""
    moved = _moved({"cam0": 0.0, "cam1": 1.0, "cam2": 0.02})
    assert not moved["cam0"].moved and moved["cam1"].moved


def test_cameras_not_tied_to_the_reference_turning_together_are_no_reference_move():
    """A 320×180 replay: cam1-cam3 are joined to each other, not to cam0, on yaw; they turned as one between windows
    (σ 1.2-1.6°) and the reference was called moved."""
    turns = {"cam0": 0.0, "cam1": -1.55, "cam2": -0.9, "cam3": -1.1}
    blind = {n: ["ry"] for n in ("cam1", "cam2", "cam3")}
    assert not any(c.moved for c in _moved(turns, unobserved=blind, sigma_ry=1.4).values())
    # Seen by the edges, the same turn is the reference's.
    assert _moved(turns, sigma_ry=0.05)["cam0"].moved


def test_a_calibration_whose_reference_is_not_in_the_data_names_the_calibration(rig_files, tmp_path):
    from rigcal.errors import InputError
    from rigcal.io import read_dataset
    from rigcal.io.calibration import Calibration
    from rigcal.validate import validate

    path, rig, _, _ = rig_files
    cal = Calibration("camZ", dict(rig.world_from_camera), source=tmp_path / "cal.json")
    with pytest.raises(InputError, match=r"cal\.json.*reference.*'camZ' is not in the data"):
        validate(read_dataset(path), cal)


@pytest.mark.parametrize("options, field", [({"windows": 0}, "--windows"), ({"windows": -1}, "--windows"),
                                            ({"window_s": -5.0}, "--window-s"), ({"window_s": 0.0}, "--window-s")])
def test_replay_windows_must_make_sense(tmp_path, options, field):
    from rigcal.errors import InputError
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    with pytest.raises(InputError, match=field):
        replay_validate(tmp_path / "rec.mcap", Calibration("cam0", {"cam0": np.eye(4)}), **options)


def test_a_camera_the_data_pins_down_too_loosely_is_not_said_to_hold(tmp_path, capsys):
    """320×180: the edges tie no camera's yaw to the reference (σ 1.7°, 130 mm); 3σ excused corrections up to
    5° / 390 mm, so even a knocked calibration "held". Now such a camera is unchecked, and the exit status says so."""
    tiny = generate(SynthConfig(scene="furnished", width=320, height=180, frames=2, seed=0))
    paths = write_scene(tiny, tmp_path)
    code = main(["validate", str(paths["depth"]), "--calibration", str(paths["truth"]), "-o", str(tmp_path), "-q"])
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert code == 1 and doc["verdict"] == "unchecked" and doc["moved"] == []
    assert doc["unchecked"] and "cam0" not in doc["unchecked"]
    assert all(doc["cameras"][n]["holds"] is None and "too loosely pinned down" in doc["cameras"][n]["why"][0] for n in doc["unchecked"])


def test_a_replay_window_no_camera_can_calibrate_is_skipped(tmp_path):
    """The first half of the recording has no valid depth from any camera: that window is skipped with a warning (it
    aborted the whole replay with exit 3 once a camera without depth stopped being an error)."""
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=4, seed=1))
    for raw in scene.raw_frames.values():
        raw["depth_map"][:2] = 0.0
    rec = tmp_path / "dark_start.mcap"
    write_scene_mcap(scene, rec)
    replay = replay_validate(rec, Calibration(scene.truth.reference, dict(scene.truth.world_from_camera)), windows=2)
    assert len(replay.windows) == 1 and any("cannot be checked and is skipped" in w and "has no valid depth" in w
                                            for w in replay.warnings)


def test_a_skipped_window_keeps_the_notes_of_its_error(tmp_path, monkeypatch):
    """A window whose refinement fails with a note on its error ("Perhaps why: ..." from the convention check) is
    skipped with the note in its warning: the warning had only the error's message."""
    import rigcal.replay as replay_module
    from rigcal.errors import CalibrationError
    from rigcal.io.calibration import Calibration

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=4, seed=1))
    rec = tmp_path / "r.mcap"
    write_scene_mcap(scene, rec)
    real, calls = replay_module.validate, []

    def first_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            exc = CalibrationError("no camera sees a usable floor")
            exc.add_note("Perhaps why: camera(s) cam1 look 80° up")
            raise exc
        return real(*args, **kwargs)

    monkeypatch.setattr(replay_module, "validate", first_fails)
    replay = replay_module.replay_validate(rec, Calibration(scene.truth.reference, dict(scene.truth.world_from_camera)), windows=2)
    skipped = [w for w in replay.warnings if "cannot be checked and is skipped" in w]
    assert len(replay.windows) == 1 and len(skipped) == 1
    assert skipped[0].endswith("no camera sees a usable floor Perhaps why: camera(s) cam1 look 80° up")


def test_a_replay_window_counts_the_floor_of_a_camera_otherwise_too_loosely_pinned_down(tmp_path):
    """320×180: the windows wander more than a knock moves a camera, so a camera is unchecked there by its yaw's σ,
    but its floor tilt is measured outright: a calibration with cam1 pitched 2° (its floor tilted 2.05° at σ 0.07°)
    had it "could not be checked"."""
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=4, seed=1))
    rec = tmp_path / "clean.mcap"
    write_scene_mcap(scene, rec)
    world_from_camera = dict(scene.truth.world_from_camera)
    pose = world_from_camera["cam1"]
    world_from_camera["cam1"] = poses.make_pose(poses.so3_exp([np.radians(2.0), 0.0, 0.0]) @ pose[:3, :3], pose[:3, 3])
    replay = replay_validate(rec, Calibration(scene.truth.reference, world_from_camera), windows=2)
    assert list(replay.moved) == ["cam1"] and replay.moved["cam1"]["why"][0].startswith("floor tilted by 2.0")
    assert all(w["cameras"][n]["holds"] is None for w in replay.windows for n in replay.unchecked)  # the others stay unchecked


def test_a_camera_judged_on_its_floor_alone_is_not_judged_on_its_wandering_pose(tmp_path):
    """Cameras judged on their floor alone in a replay window (320×180: their yaw's σ about 2°) are named for the
    floor only: with the change rule on their wandering poses as well, cam1 pitched 0.6° in a clean recording had
    "changed by 0.78° / 111 mm since 0.0 s". Three of them so named are no sign that the reference moved: each is
    levelled on its own floor, which a move of the reference does not tilt."""
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=6, seed=1))
    rec = tmp_path / "clean.mcap"
    write_scene_mcap(scene, rec)
    for pitched in (["cam1"], ["cam1", "cam2", "cam3"]):
        world_from_camera = dict(scene.truth.world_from_camera)
        for name in pitched:
            pose = world_from_camera[name]
            world_from_camera[name] = poses.make_pose(poses.so3_exp([np.radians(0.6), 0.0, 0.0]) @ pose[:3, :3], pose[:3, 3])
        replay = replay_validate(rec, Calibration(scene.truth.reference, world_from_camera), windows=3)
        assert sorted(replay.moved) == pitched
        for name, m in replay.moved.items():
            assert all(w.startswith("floor tilted by 0.") for w in m["why"]), (name, m["why"])
            assert m["between_s"][0] is None  # off from the first window, not moved during the recording
        assert not any("more likely the reference" in w for w in replay.warnings)


def test_a_two_camera_replay_says_it_cannot_tell_which_moved(tmp_path):
    """With one camera besides the reference, the one knocked is named and the warning says the data cannot tell it
    from the reference moving; it had said the reference more likely moved."""
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    scene = generate(SynthConfig(scene="furnished", cameras=2, width=1280, height=720, frames=4, seed=1))
    rec = tmp_path / "knock.mcap"
    write_scene_mcap(scene, rec, knock_camera="cam1", knock_at=0.5)
    replay = replay_validate(rec, Calibration(scene.truth.reference, dict(scene.truth.world_from_camera)), windows=2)
    assert list(replay.moved) == ["cam1"]
    assert "with one camera besides the reference the data cannot tell whether 'cam1' or the reference 'cam0' moved" in " ".join(replay.warnings)
    assert "more likely the reference" not in " ".join(replay.warnings)


def test_a_window_length_that_makes_too_many_windows_is_refused(tmp_path):
    from rigcal.errors import InputError
    from rigcal.io.calibration import Calibration
    from rigcal.replay import replay_validate

    scene = generate(SynthConfig(scene="furnished", width=160, height=90, frames=2, seed=1))
    rec = tmp_path / "r.mcap"
    write_scene_mcap(scene, rec)
    with pytest.raises(InputError, match="--window-s.*windows"):
        replay_validate(rec, Calibration("cam0", dict(scene.truth.world_from_camera)), window_s=1e-12)


def _reference_turned(centres: dict[str, list[float]], deg: float = -1.0):
    """Level cameras at ``centres`` (cam0 the reference), and where the data puts them after cam0 turned by ``-deg``
    about the vertical: every other camera turned by ``deg`` about cam0's centre."""
    from rigcal import poses

    before = {n: poses.make_pose(np.eye(3), c) for n, c in centres.items()}
    turn = poses.so3_exp([0, np.radians(deg), 0])
    after = {n: before[n] if n == "cam0" else poses.make_pose(turn, np.array(centres["cam0"]) + turn @ (np.array(c) - centres["cam0"]))
             for n, c in centres.items()}
    return before, after


def _knocked(pose: np.ndarray, deg: float = 1.0, dx: float = 0.02) -> np.ndarray:
    """``pose`` turned by ``deg`` more about the vertical and moved by ``dx`` along world x."""
    from rigcal import poses

    return poses.make_pose(poses.so3_exp([0, np.radians(deg), 0]) @ pose[:3, :3], pose[:3, 3] + [dx, 0, 0])


def _moved_between(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> dict:
    """``_moved_since_first`` from a window with the cameras at ``before`` to one with them at ``after``."""
    from types import SimpleNamespace

    from rigcal.replay import _first_seen, _moved_since_first
    from rigcal.validate import Tolerances

    def check(refined):
        return SimpleNamespace(refined=refined, unchecked=[], floor_only=[],
                               cameras={n: {"sigma_axes": [0.07, 0.2, 0.07, 10.0, 6.0, 10.0]} for n in refined})

    first = {n: _first_seen(check(before), n, 0.0) for n in before}
    return _moved_since_first(first, check(after), Tolerances(), "cam0")


def test_a_knocked_reference_does_not_name_the_others_it_turned():
    """The reference turned by 1°: the others turn about its centre with it, the far ones by a long lever arm
    (640×360: cam2 and cam3 were named moved, "shifted by 114 mm"). With the common turn taken out they hold."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0], "cam3": [2.0, 1.5, 7.0]}
    before, after = _reference_turned(centres)
    moved = _moved_between(before, after)
    assert [n for n, c in moved.items() if c.moved] == ["cam0"], {n: c.change.round(1) for n, c in moved.items()}
    # A camera knocked on top of the reference's turn (back against it) is still named.
    after["cam2"] = _knocked(after["cam2"])
    assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam0", "cam2"]


def test_two_cameras_knocked_alike_are_not_taken_for_the_reference():
    """Of three cameras besides the reference two knocked alike (1° / 2 cm each, as on one mount): they were taken
    for a common turn, the reference called moved, the untouched cam3 named "rotated by 0.88°, shifted by 81.6 mm"
    and the knocked cam2 said to hold. The reference's move would leave three cameras moved (cam3 turned, the two
    knocked ones off by their lever arms about it) against these two: the two are named. Where both explain the
    data with as many cameras, all are named, saying the data cannot tell which."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0], "cam3": [2.0, 1.5, 7.0]}
    before, _ = _reference_turned(centres)
    after = {**before, "cam1": _knocked(before["cam1"]), "cam2": _knocked(before["cam2"])}
    assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam1", "cam2"]
    # Knocked as about the reference's centre (no lever arm left once its turn is out): a tie.
    _, turned = _reference_turned(centres, 1.0)
    after = {**before, "cam1": turned["cam1"], "cam2": turned["cam2"]}
    moved = _moved_between(before, after)
    assert [n for n, c in moved.items() if c.moved] == ["cam0", "cam1", "cam2", "cam3"]
    assert moved["cam3"].why == "either cam1, cam2 moved since 0.0 s, or the reference cam0, cam3 did: the data cannot tell which"
    # Two of four besides the reference: no common turn, the two are named.
    centres["cam4"] = [4.0, 1.5, 3.0]
    before, _ = _reference_turned(centres)
    after = {**before, **{n: _knocked(before[n]) for n in ("cam1", "cam2")}}
    assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam1", "cam2"]


def test_a_camera_knocked_with_the_reference_of_a_three_camera_rig_is_not_missed():
    """With two cameras besides the reference, the reference's move taken out leaves each the other's mirror, and
    the rule of a multiple of the others' change excused a camera knocked with it. Which of the two moved the data
    cannot tell; that one did, it can, and both are named, saying so."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [3.0, 1.5, 0.5], "cam2": [1.0, 1.5, 4.0]}
    before, after = _reference_turned(centres)
    assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam0"]
    after["cam2"] = _knocked(after["cam2"], -1.0, 0.02)  # on top of the turn the reference gave it
    moved = _moved_between(before, after)
    assert [n for n, c in moved.items() if c.moved] == ["cam0", "cam1", "cam2"]
    assert "cam1 and cam2 still differ by 1.00° / " in moved["cam2"].why and "cannot tell which" in moved["cam1"].why
    assert "the mean of two cameras that disagree" in moved["cam0"].why
    # A wander within the change limit is no move.
    before, after = _reference_turned(centres)
    after["cam2"] = _knocked(after["cam2"], -0.1, 0.004)
    assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam0"]


def test_a_camera_first_checked_after_the_reference_moved_is_judged_on_its_own_change():
    """cam3 has frames only after the reference was knocked: its change since its own first window carries no
    move of the reference, so taking that move out of it named cam3 moved ("1.30° / 67.8 mm")."""
    from types import SimpleNamespace

    from rigcal import poses
    from rigcal.replay import FirstSeen, _moved_since_first
    from rigcal.validate import Tolerances

    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0], "cam3": [2.0, 1.5, 7.0]}
    before, after = _reference_turned(centres)
    sigma = np.array([0.07, 0.2, 0.07, 10.0, 6.0, 10.0])
    first = {n: FirstSeen(before[n], 0.0, sigma) for n in ("cam0", "cam1", "cam2")}
    first["cam3"] = FirstSeen(after["cam3"], 0.4, sigma)  # seen first after the knock
    now = SimpleNamespace(refined=after, unchecked=[], floor_only=[], cameras={n: {"sigma_axes": list(sigma)} for n in centres})
    assert [n for n, c in _moved_since_first(first, now, Tolerances(), "cam0").items() if c.moved] == ["cam0"]


def test_validate_says_when_the_calibrations_reference_has_no_depth(rig_files, tmp_path):
    """validate has no --reference: the line names the calibration's reference, not an option it does not have."""
    from rigcal.errors import InputError
    from rigcal.io import read_dataset
    from rigcal.io.calibration import Calibration
    from rigcal.validate import validate

    path, rig, _, _ = rig_files
    dataset = read_dataset(path)
    dataset.observations["cam0"].depth[:] = np.nan
    with pytest.raises(InputError, match="the calibration's reference camera 'cam0' has no valid depth") as info:
        validate(dataset, Calibration("cam0", dict(rig.world_from_camera)))
    assert "--reference" not in str(info.value)


def _replayed(monkeypatch, calibration_poses: dict[str, np.ndarray], windows: list, sigma_deg: float = 0.2, full: bool = False):
    """``replay_validate`` over windows in which the data put the cameras at ``windows[k]`` (no depth read); a window
    may be ``(poses, cameras)``, those cameras unchecked in it (as validate leaves a camera that saw no floor), or
    None, a window that cannot be checked at all."""
    from types import SimpleNamespace

    import rigcal.replay as replay_mod
    from rigcal import poses
    from rigcal.io.calibration import Calibration
    from rigcal.validate import Tolerances, moved_reasons

    calls = iter(windows)

    def fake_validate(dataset, calibration, tol, stage, snapshot):
        window = next(calls)
        if window is None:  # a window that cannot be checked (e.g. its reference camera is not in the data)
            from rigcal.errors import InputError

            raise InputError("reference camera 'cam0' is not in the data", file="rec.mcap")
        if window == "empty":  # no depth frames at all (lost in damaged chunks)
            from rigcal.errors import NoDepthInWindow

            raise NoDepthInWindow("no depth frames in the time window", file="rec.mcap")
        refined, blind = window if isinstance(window, tuple) else (window, set())
        cameras = {}
        for name, pose in refined.items():
            rotation, translation = poses.motion(calibration.world_from_sensor[name], pose)
            entry = {"correction_rotation_deg": rotation, "correction_translation_mm": translation, "sigma_rotation_deg": sigma_deg,
                     "sigma_translation_mm": 10.0, "sigma_axes": [0.07, sigma_deg, 0.07, 10.0, 6.0, 10.0]}
            entry["why"] = moved_reasons(entry, Tolerances())
            entry["holds"] = None if name in blind else not entry["why"]
            cameras[name] = entry
        return SimpleNamespace(refined=dict(refined), cameras=cameras, unchecked=sorted(blind), floor_only=[], warnings=[], pairs=[])

    monkeypatch.setattr(replay_mod, "recording_seconds", lambda path: 1.0)
    monkeypatch.setattr(replay_mod, "recording_depth_span", lambda path: replay_mod.DepthSpan(0.0, 1.0, 100))
    monkeypatch.setattr(replay_mod, "read_mcap", lambda *a, **k: SimpleNamespace(warnings=[]))
    monkeypatch.setattr(replay_mod, "validate", fake_validate)
    replay = replay_mod.replay_validate("rec.mcap", Calibration("cam0", dict(calibration_poses)), windows=len(windows))
    return replay if full else {name: round(m["since_s"], 2) for name, m in replay.moved.items()}


def test_a_camera_first_checked_later_is_judged_against_the_window_that_first_checked_it(monkeypatch):
    """cam3 has frames only from a later window on. Its change was judged with the reference's move taken out of a
    pose that did not carry it, and it was named (6050d53, and again after 7929626 where the window that first
    checked it found the move: "1.04° / 64.7 mm"); knocked itself after the reference, it was not named."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0], "cam3": [2.0, 1.5, 7.0]}
    before, after = _reference_turned(centres)
    _, after_again = _reference_turned(centres, -1.1)  # the move estimated a little differently in another window
    no3 = lambda d: {n: p for n, p in d.items() if n != "cam3"}  # noqa: E731
    knocked3 = {**after, "cam3": _knocked(after["cam3"])}
    cases = [
        ([no3(before), after], {"cam0": 0.5}),  # the reference knocked in window 2, cam3 first seen there
        ([no3(before), no3(after), after], {"cam0": 0.33}),  # ... cam3 first seen in window 3
        ([no3(before), after, after_again], {"cam0": 0.33}),
        ([no3(before), after, knocked3], {"cam0": 0.33, "cam3": 0.67}),  # cam3 knocked after the reference
        ([no3(before), before, after], {"cam0": 0.67}),  # cam3 first seen before the reference moved
        ([no3(before), before, knocked3], {"cam0": 0.67, "cam3": 0.67}),
        ([no3(before), after, before], {}),  # the reference moved, and back
        ([(before, {"cam0"}), before, before], {}),  # the reference saw no floor in window 1: a KeyError
        # cam3's first window could not estimate the reference's move (it, or all but one other, unchecked there):
        # cam3 was named with the reference's later knock in its change.
        ([no3(before), (before, {"cam0"}), after, after], {"cam0": 0.5}),
        ([no3(before), (before, {"cam1", "cam2"}), after, after], {"cam0": 0.5}),
        ([no3(before), (before, {"cam1", "cam2"}), after, knocked3], {"cam0": 0.5, "cam3": 0.75}),
    ]
    for windows, named in cases:
        assert _replayed(monkeypatch, before, windows) == named, (len(windows), named)


def test_two_cameras_wandering_within_the_change_floor_are_no_pair_move():
    """With the reference knocked, cam1 +10 mm and cam2 -10 mm (each within the 12 mm floor) differ by 20 mm: both
    were named. And the reference's why speaks of two cameras only where there are two."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [3.0, 1.5, 0.5], "cam2": [1.0, 1.5, 4.0]}
    before, after = _reference_turned(centres)
    after["cam1"], after["cam2"] = _knocked(after["cam1"], 0.0, 0.010), _knocked(after["cam2"], 0.0, -0.010)
    assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam0"]
    # Two floors missed cam2 knocked by 25 mm or 0.6° with the reference; their wanders add in quadrature.
    for deg, dx in ((0.0, 0.025), (-0.6, 0.0)):
        before, after = _reference_turned(centres)
        after["cam2"] = _knocked(after["cam2"], deg, dx)
        assert [n for n, c in _moved_between(before, after).items() if c.moved] == ["cam0", "cam1", "cam2"], (deg, dx)
    centres["cam3"] = [2.0, 1.5, 7.0]
    before, after = _reference_turned(centres)
    after["cam2"] = _knocked(after["cam2"])
    moved = _moved_between(before, after)
    assert [n for n, c in moved.items() if c.moved] == ["cam0", "cam2"] and "two cameras" not in moved["cam0"].why


def test_a_replay_says_which_axes_no_window_could_check(monkeypatch, tmp_path, capsys):
    """cam2's yaw is tied to the reference by no edge in the last window: only the initial calibration's prior holds
    it there, so "holds" is said of the other axes, and the axis is named (it was a plain "holds")."""
    from types import SimpleNamespace

    import rigcal.replay as replay_mod
    from rigcal.cli import _validate_replay
    from rigcal.io.calibration import Calibration

    blind_in = {0: ["ry", "tx"], 1: ["ry"]}  # per window; tx is seen in the last
    calls = iter(range(2))

    def fake_validate(dataset, calibration, tol, stage, snapshot):
        k = next(calls)
        cameras = {n: {"correction_rotation_deg": 0.01, "correction_translation_mm": 0.5, "holds": True, "why": [],
                       "sigma_axes": [0.05] * 3 + [3.0] * 3, **({"unobserved": blind_in[k]} if n == "cam2" else {})}
                   for n in ("cam0", "cam1", "cam2")}
        return SimpleNamespace(refined={n: np.eye(4) for n in cameras}, cameras=cameras, unchecked=[], floor_only=[], warnings=[], pairs=[])

    monkeypatch.setattr(replay_mod, "recording_seconds", lambda path: 1.0)
    monkeypatch.setattr(replay_mod, "recording_depth_span", lambda path: replay_mod.DepthSpan(0.0, 1.0, 100))
    monkeypatch.setattr(replay_mod, "read_mcap", lambda *a, **k: SimpleNamespace(warnings=[]))
    monkeypatch.setattr(replay_mod, "validate", fake_validate)
    calibration = Calibration("cam0", {n: np.eye(4) for n in ("cam0", "cam1", "cam2")})
    replay = replay_mod.replay_validate(tmp_path / "rec.mcap", calibration, windows=2)
    assert replay.holds and replay.blind == {"cam2": ["ry"]}
    assert replay.to_json()["not_checked_along"] == {"cam2": ["ry"]} and replay.to_json()["verdict"] == "holds"
    # Unseen in the last window only: a move along it would never be named (a move is named from some window to
    # the last), and it was not said.
    blind_in, calls = {0: [], 1: ["tz"]}, iter(range(2))
    assert replay_mod.replay_validate(tmp_path / "rec.mcap", calibration, windows=2).blind == {"cam2": ["tz"]}
    blind_in = {0: ["ry", "tx"], 1: ["ry"]}

    calls = iter(range(2))
    _validate_replay(tmp_path / "rec.mcap", calibration, None, "icp", 2, None, "map", True)
    out = " ".join(capsys.readouterr().out.split())
    assert "holds over the recording, up to about" in out and "camera 'cam2' is not checked along ry: nothing in the data ties it" in out
    assert "in the last window" in out


def test_a_replay_window_does_not_judge_a_camera_whose_windows_wander_more_than_a_knock():
    """At 320×180 (rotation σ 1.26-3.55°) clean cameras changed between windows by up to 5.2 times their limit and
    knocked ones by 0.2 times it: such a camera is unchecked in a window. A replay checks what a snapshot cannot
    (the static bias cancels between windows): 672×378's 0.80° / 119 mm is judged."""
    from rigcal.validate import Tolerances, unresolved

    coarse = {"sigma_rotation_deg": 1.26, "sigma_translation_mm": 75.0}
    vga = {"sigma_rotation_deg": 0.80, "sigma_translation_mm": 119.0}
    assert "between windows: σ 1.26°, beyond 2 times the tolerance" in unresolved(coarse, Tolerances(), snapshot=False)
    assert unresolved(vga, Tolerances(), snapshot=False) is None
    assert "(3σ) would not show" in unresolved(vga, Tolerances(), snapshot=True)
    assert unresolved(vga, Tolerances(change_resolution=1.5), snapshot=False) is not None


def test_a_camera_checked_in_one_window_only_is_judged_as_a_snapshot(monkeypatch):
    """Compared with no other window, a camera with a σ of 0.8° knocked by 2° in the calibration held (a snapshot
    says its 3σ of 2.4° would not show a move); with --windows 1 every camera is such a camera."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0]}
    truth, _ = _reference_turned(centres)
    calibration = {**truth, "cam2": _knocked(truth["cam2"], 2.0, 0.0)}
    replay = _replayed(monkeypatch, calibration, [truth], sigma_deg=0.8, full=True)
    assert replay.unchecked == ["cam1", "cam2"] and not replay.moved
    assert "(3σ) would not show" in replay.windows[0]["cameras"]["cam2"]["why"][0]
    # Pinned down well, the same knock is named (the calibration against the data, as a snapshot).
    assert list(_replayed(monkeypatch, calibration, [truth], sigma_deg=0.1)) == ["cam2"]


def test_in_a_replay_window_a_loosely_pinned_camera_is_unchecked_whatever_its_correction(monkeypatch, make_rig):
    """320×180, a clean recording: cam2 "rotated by 4.82°" at 3.03 σ (σ 1.59°) was named moved from the first window,
    where its σ already said the windows wander more than a knock moves it. A snapshot keeps the 3σ evidence."""
    from pathlib import Path
    from types import SimpleNamespace

    import rigcal.validate as validate_mod
    from rigcal.io.calibration import Calibration
    from rigcal.rig import Dataset
    from rigcal.stages import StageReport

    rig, observations, _ = make_rig(3)
    corrections = {"cam0": (0.0, 0.0), "cam1": (0.1, 5.0), "cam2": (4.82, 321.0)}
    sigma = {"cam1": 0.2, "cam2": 1.59}
    fake = SimpleNamespace(
        rig=rig, reports=[StageReport("ground"), StageReport("icp")], flags={}, warnings=[],
        uncertainty={n: {"rotation_deg": [0.05, s, 0.05], "translation_mm": [10.0, 5.0, 110.0]} for n, s in sigma.items()},
        correction=lambda name: corrections[name],
    )
    monkeypatch.setattr(validate_mod, "refine", lambda *a, **k: fake)
    calibration = Calibration("cam0", dict(rig.world_from_camera))
    window = validate_mod.validate(Dataset(rig, observations, Path("rec.mcap")), calibration, snapshot=False)
    assert window.moved == [] and window.unchecked == ["cam2"] and "too loosely pinned down" in window.cameras["cam2"]["why"][0]
    snapshot = validate_mod.validate(Dataset(rig, observations, Path("rig.h5")), calibration)
    assert snapshot.moved == ["cam2"] and snapshot.cameras["cam2"]["why"] == ["rotated by 4.82°"]


def test_a_camera_no_edge_ties_about_the_turn_does_not_make_the_reference_move_a_tie():
    """The reference turned 1°; cam3 is tied to it by no yaw edge (the prior holds it). _common_turn leaves it out,
    but the count of cameras moved under each explanation took it in: a tie named the untouched cam1 and cam2."""
    from types import SimpleNamespace

    from rigcal.replay import _first_seen, _moved_since_first
    from rigcal.validate import Tolerances

    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0], "cam3": [2.0, 1.5, 7.0]}
    before, after = _reference_turned(centres)
    after["cam3"] = before["cam3"]

    def check(refined):
        return SimpleNamespace(refined=refined, unchecked=[], floor_only=[], cameras={
            n: {"sigma_axes": [0.07, 0.2, 0.07, 10.0, 6.0, 10.0], "unobserved": ["ry"] if n == "cam3" else []} for n in refined})

    first = {n: _first_seen(check(before), n, 0.0) for n in before}
    moved = _moved_since_first(first, check(after), Tolerances(), "cam0")
    assert not moved["cam1"].moved and not moved["cam2"].moved and "the reference moved" in moved["cam0"].why


def test_a_tie_is_no_sign_of_another_rig_and_holds_says_up_to_when_every_camera_was_checked(monkeypatch):
    """A tie named every camera, and the replay also warned "every camera, the reference too, appears to have moved:
    is the calibration of this rig?". And a camera last checked in the first window (cam2: no floor after it) is
    unchecked after it, not part of a calibration that "holds up to about" a time: a move after that window would
    not show (the replay said "holds", exit 0, with the reference unplugged half-way and cam1 knocked after it)."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [6.0, 1.5, 1.0], "cam3": [2.0, 1.5, 7.0]}
    before, _ = _reference_turned(centres)
    _, turned = _reference_turned(centres, 1.0)
    replay = _replayed(monkeypatch, before, [before, {**before, "cam1": turned["cam1"], "cam2": turned["cam2"]}], full=True)
    assert sorted(replay.moved) == ["cam0", "cam1", "cam2", "cam3"]
    assert not any("of this rig" in w for w in replay.warnings), replay.warnings
    replay = _replayed(monkeypatch, before, [before, (before, {"cam2"}), (before, {"cam2"}), (before, {"cam2"})], full=True)
    assert not replay.holds and replay.unchecked == ["cam2"] and replay.not_checked_after == {"cam2": 0.25} and not replay.moved
    assert any("after 0.25 s for cam2 (of 1.00 s) could not be checked" in w for w in replay.warnings), replay.warnings
    # The others were checked in every window, to the last one's middle.
    assert replay.checked_to_s == pytest.approx(0.875, abs=1e-3) and replay.duration_s == pytest.approx(1.0, abs=1e-3)


def test_a_replay_whose_last_windows_cannot_be_checked_does_not_hold(monkeypatch):
    """The reference unplugged half-way: the windows after it are skipped, so a knock there would not show. Every
    camera is unchecked after the last window that checked it (the replay said "holds", exit 0, and missed a 1°
    knock of cam1 in the skipped half)."""
    centres = {"cam0": [0, 1.5, 0], "cam1": [1.0, 1.5, 0.5], "cam2": [3.0, 1.5, 1.0]}
    before, _ = _reference_turned(centres)
    replay = _replayed(monkeypatch, before, [before, before, None, None], full=True)
    assert not replay.holds and not replay.moved
    assert replay.not_checked_after == {"cam0": 0.5, "cam1": 0.5, "cam2": 0.5} and sorted(replay.unchecked) == ["cam0", "cam1", "cam2"]
    assert replay.to_json()["verdict"] == "unchecked"
    assert replay.to_json()["not_checked_after"] == {"cam0": 0.5, "cam1": 0.5, "cam2": 0.5}
    # A skipped window in the middle hides nothing: a move shows in every window after it.
    assert _replayed(monkeypatch, before, [before, None, before, before], full=True).holds
    # Nor does one without depth: the windows end at the last depth frame the file lists, so its frames were lost
    # (damaged chunks at the end hid a knock there, and the replay said "holds").
    assert not _replayed(monkeypatch, before, [before, before, "empty", "empty"], full=True).holds
    # With no window checked, the error said is the most telling: not "no depth frames" when a window had some.
    from rigcal.errors import InputError

    with pytest.raises(InputError, match="reference camera 'cam0' is not in the data"):
        _replayed(monkeypatch, before, ["empty", None], full=True)
