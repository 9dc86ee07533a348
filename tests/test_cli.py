"""The command line: one-line errors with exit status 2, never a traceback; inspect."""

import subprocess
import sys

import h5py
import numpy as np
import pytest

from rigcal.cli import main


def run(args, capsys):
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_inspect_lists_every_camera(rig_files, capsys):
    path, rig, observations, _ = rig_files
    code, out, err = run(["inspect", path], capsys)
    assert code == 0, err
    for name in rig.names:
        assert name in out
    assert "32×24" in out and "yes" in out
    valid = 100 * observations["cam0"].valid.mean()
    assert f"{valid:.1f} %" in out


def _bad_intrinsics(path):
    with h5py.File(path, "r+") as f:
        f["cameras/cam1/intrinsics"][0, 0] = np.nan


def _unknown_units(path):
    with h5py.File(path, "r+") as f:
        f["cameras/cam2"].attrs["depth_units"] = "inches"


def _no_pose(path):
    with h5py.File(path, "r+") as f:
        del f["cameras/cam1/world_from_camera"]


def _h5(change):
    """A corruption of the test file: ``change(f)`` on it opened for writing."""
    def corrupt(path):
        with h5py.File(path, "r+") as f:
            change(f)
    return corrupt


def _set_attr(where, key, value):
    return _h5(lambda f: f[where].attrs.__setitem__(key, value))


def _replace(where, data):
    def change(f):
        del f[where]
        f[where] = data
    return _h5(change)


def _no_frames(f):
    del f["cameras/cam1/pooled_depth"]
    raw = f["cameras/cam1/raw_frames"]
    for key in list(raw):
        del raw[key]
    raw["depth_map"] = np.zeros((0, 24, 32), dtype=np.float32)


def _damaged_chunk(path):
    """cam1's depth only in gzip-chunked raw frames, the first chunk's bytes flipped: HDF5's filter fails."""
    with h5py.File(path, "r+") as f:
        cam = f["cameras/cam1"]
        frames = cam["raw_frames/depth_map"][()]
        for key in ("pooled_depth", "pooled_confidence", "raw_frames/depth_map"):
            del cam[key]
        cam["raw_frames"].create_dataset("depth_map", data=frames, chunks=(1, 24, 32), compression="gzip")
        offset, size = cam["raw_frames/depth_map"].id.get_chunk_info(0).byte_offset, cam["raw_frames/depth_map"].id.get_chunk_info(0).size
    data = bytearray(path.read_bytes())
    data[offset + size // 2 : offset + size // 2 + 16] = bytes(b ^ 0xFF for b in data[offset + size // 2 : offset + size // 2 + 16])
    path.write_bytes(bytes(data))


K = np.array([[50.0, 0, 15.5], [0, 51.0, 11.5], [0, 0, 1]])


@pytest.mark.parametrize(
    "corrupt, args, expected",
    [
        # Values HDF5 holds but the reader cannot take: each once ended in a traceback or went through.
        (_set_attr("/", "rigcal_version", "abc"), ["inspect", "{path}"], ["rig.h5", "rigcal_version", "integer"]),
        (_set_attr("/", "rigcal_version", -3), ["inspect", "{path}"], ["rig.h5", "rigcal_version", "1 or more"]),
        (_set_attr("cameras/cam1", "baseline_m", "abc"), ["inspect", "{path}"], ["camera 'cam1'", "baseline_m", "number"]),
        (_set_attr("cameras/cam1", "baseline_m", np.nan), ["inspect", "{path}"], ["camera 'cam1'", "baseline_m", "positive"]),
        (_set_attr("cameras/cam1", "baseline_m", 0.0), ["inspect", "{path}"], ["camera 'cam1'", "baseline_m", "positive"]),
        (_set_attr("cameras/cam1", "width", 32.7), ["inspect", "{path}"], ["camera 'cam1'", "width", "integer"]),
        # Plausible values in another unit, or of nothing: a baseline in millimetres was used, a focal length of 1e300
        # and a confidence of NaN dropped the camera as one that "sees no usable floor".
        (_set_attr("cameras/cam1", "baseline_m", 120.0), ["inspect", "{path}"], ["camera 'cam1'", "baseline_m", "millimetres"]),
        (_replace("cameras/cam1/intrinsics", K * [[1e300, 1, 1], [1, 1, 1], [1, 1, 1]]), ["inspect", "{path}"], ["camera 'cam1'", "intrinsics", "focal"]),
        (_replace("cameras/cam1/intrinsics", K * [[1, 1, 1], [1, 50, 1], [1, 1, 1]]), ["inspect", "{path}"], ["camera 'cam1'", "intrinsics", "focal"]),
        (_replace("cameras/cam1/pooled_confidence", np.full((24, 32), np.nan, np.float32)), ["inspect", "{path}"],
         ["camera 'cam1'", "pooled_confidence", "NaN"]),
        (_h5(lambda f: f["cameras"].__setitem__("cam9", h5py.SoftLink("/nowhere"))), ["inspect", "{path}"], ["camera 'cam9'", "cannot be opened"]),
        (_replace("cameras/cam1/intrinsics", h5py.SoftLink("/nowhere")), ["inspect", "{path}"], ["camera 'cam1'", "intrinsics", "cannot be read"]),
        (_h5(_no_frames), ["inspect", "{path}"], ["camera 'cam1'", "raw_frames/depth_map", "no frames"]),
        (_damaged_chunk, ["inspect", "{path}"], ["camera 'cam1'", "raw_frames/depth_map", "cannot be read"]),
        (_replace("cameras/cam1/raw_frames/timestamp_ns", np.full(5, np.nan)), ["inspect", "{path}"],
         ["camera 'cam1'", "raw_frames/timestamp_ns", "NaN"]),
        (_replace("cameras/cam1/intrinsics", K * [[1], [1], [0]]), ["inspect", "{path}"], ["camera 'cam1'", "intrinsics", "[0, 0, 1]"]),
        (_replace("cameras/cam1/intrinsics", K + [[0, 0, 40], [0, 0, 0], [0, 0, 0]]), ["inspect", "{path}"], ["camera 'cam1'", "principal point"]),
        (_replace("cameras/cam1/world_from_camera", np.diag([1, 1, 1, 1.0]) + np.pad([[1e300], [0], [0]], ((0, 1), (3, 0)))),
         ["inspect", "{path}"], ["camera 'cam1'", "world_from_camera", "from the world origin"]),
        (None, ["refine", "{dir}/absent.h5"], ["absent.h5", "no such file"]),
        ("junk", ["refine", "{path}"], ["rig.h5", "HDF5"]),
        (_bad_intrinsics, ["refine", "{path}"], ["rig.h5", "camera 'cam1'", "intrinsics"]),
        (_unknown_units, ["inspect", "{path}"], ["rig.h5", "camera 'cam2'", "depth_units"]),
        (_no_pose, ["refine", "{path}", "--stage", "ground"], ["rig.h5", "camera 'cam1'", "world_from_camera"]),
        (None, ["refine", "{path}", "--reference", "nosuchcam"], ["rig.h5", "nosuchcam"]),
        (None, ["refine", "{path}", "--stage", "nosuchstage"], ["nosuchstage"]),
        (None, ["refine", "{path}", "--init", "{dir}/absent.json"], ["absent.json"]),
    ],
)
def test_bad_input_is_one_line_and_exit_2(rig_files, tmp_path, capsys, corrupt, args, expected):
    path = rig_files[0]
    if corrupt == "junk":
        path.write_bytes(b"not an hdf5 file")
    elif corrupt is not None:
        corrupt(path)
    before = path.read_bytes()
    outdir = tmp_path / "out"
    argv = [a.format(path=path, dir=tmp_path) for a in args] + ["-o", str(outdir)] * (args[0] == "refine")
    code, out, err = run(argv, capsys)
    assert code == 2
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1, err
    for word in expected:
        assert word in lines[0]
    assert not (tmp_path / "out").exists()  # told before the work: nothing written
    assert "Traceback" not in err + out
    assert path.read_bytes() == before  # inputs are never modified
    assert not (outdir / "calibration.json").exists()  # nothing that looks like a result


def test_no_traceback_in_a_real_process(tmp_path):
    junk = tmp_path / "x.h5"
    junk.write_text("nope")
    proc = subprocess.run([sys.executable, "-m", "rigcal.cli", "inspect", str(junk)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "x.h5" in proc.stderr


def test_help_explains_the_commands(capsys):
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    for command in ("refine", "validate", "synth", "inspect", "demo"):
        assert command in out


def test_stage_flags_reach_the_stage_config(monkeypatch, rig_files, tmp_path, capsys):
    """--icp-method, --icp-voxel-size and --band-height set real fields of the icp stage's Config."""
    from rigcal import cli
    from rigcal_icp import IcpStage

    seen = {}

    def fake_refine(input, stage, cfg, **kwargs):
        seen.update(cfg)
        raise cli.InputError("stop here")

    monkeypatch.setattr("rigcal.pipeline.refine", fake_refine)
    code = main(
        ["refine", str(rig_files[0]), "--icp-method", "gicp", "--icp-voxel-size", "0.05", "--band-height", "0.25",
         "--initial-rotation", "1", "--initial-translation", "0.025", "-o", str(tmp_path)]
    )
    assert code == 2
    config = IcpStage.Config(**seen["icp"])
    assert config.fine.method == "gicp" and config.band.voxel_size == 0.05 and config.band.band_height == 0.25
    assert config.coarse.initial_rotation_deg == 1.0 and config.coarse.initial_translation_m == 0.025


def test_a_flag_of_a_stage_the_run_does_not_reach_is_noted(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "s"), "--width", "320", "--height", "180", "--frames", "1"]) == 0
    code = main(["refine", str(tmp_path / "s" / "scene.h5"), "--stage", "ground", "--icp-method", "gicp", "-q", "-o", str(tmp_path / "o")])
    out = " ".join(capsys.readouterr().out.split())
    assert code == 0 and "--icp-method applies to the icp stage, which this run (--stage ground) does not reach" in out


def test_reading_an_hdf5_file_loads_no_mcap_code(rig_files):
    """Telling the input kind apart must not import the MCAP reader (mcap, protobuf, zstd: start-up time)."""
    path = rig_files[0]
    code = (
        "import sys; from rigcal.io import read_dataset; from rigcal.io.signature import is_mcap; "
        f"read_dataset({str(path)!r}); assert not is_mcap({str(path)!r}); "
        "loaded = sorted(m for m in sys.modules if m.startswith(('mcap', 'rigcal.io.mcap'))); assert not loaded, loaded"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize(
    "args, expected",
    [
        (["refine", "{path}", "--icp-method", "foo"], "--icp-method"),
        (["refine", "{path}", "--bogus"], "--bogus"),
        (["refine"], "input"),
        (["frobnicate"], "frobnicate"),
        (["synth", "{dir}/s", "--frames", "abc"], "--frames"),
    ],
)
def test_usage_errors_exit_2_without_a_traceback(rig_files, tmp_path, capsys, args, expected):
    """typer vendors its own click (typer._click), whose usage errors are not click's: they must still be
    click's short usage message and exit status 2, not a traceback."""
    code, out, err = run([a.format(path=rig_files[0], dir=tmp_path) for a in args], capsys)
    assert code == 2
    assert "Traceback" not in out + err and expected in err


@pytest.mark.parametrize(
    "args, expected",
    [
        (["synth", "{dir}/s", "--cameras", "1"], ["cameras", "greater than or equal to 2"]),
        (["synth", "{dir}/s", "--scene", "noise-free", "--noise", "strong"], ["--noise", "noise-free scene has no noise"]),
        (["refine", "{path}", "-o", "{dir}/afile"], ["afile", "not a directory"]),
        (["refine", "{path}", "-o", "{dir}/out", "--export-mcap", "{dir}"], ["--export-mcap", "is a directory"]),
        (["refine", "{path}", "-o", "{dir}/out", "--export-mcap", "{dir}/afile/x.mcap"], ["x.mcap", "afile", "not a directory"]),
        (["refine", "{path}", "-o", "{dir}/out", "--colmap-model", "{dir}/nosuch"], ["nosuch", "COLMAP model directory not found"]),
        (["refine", "{path}", "-o", "{dir}/afile/out"], ["afile", "not a directory", "--output"]),
        (["refine", "{path}", "-o", "{dir}/dangling"], ["dangling", "symbolic link to nothing"]),
        (["refine", "{path}", "-o", "{dir}/out", "--config", "{dir}"], ["is a directory", "JSON"]),
        (["refine", "{path}", "-o", "{dir}/out", "--config", "{dir}/latin1.json"], ["latin1.json", "not a text (UTF-8) file"]),
        (["validate", "{path}", "--calibration", "{dir}/cal.json", "-o", "{dir}/afile"], ["afile", "not a directory"]),
        (["synth", "{dir}/afile"], ["afile", "not a directory"]),
        # A flag's bad value is the flag's error (it named only icp.band.band_height).
        (["refine", "{path}", "-o", "{dir}/out", "--band-height", "-1"], ["--band-height", "greater than 0", "icp.band.band_height"]),
        (["synth", "{dir}/s", "--format", "mcap", "--dialect", "bogus"], ["--dialect", "bogus"]),
        (["synth", "{dir}/s", "--format", "mcap", "--knock-at", "2"], ["--knock-at", "[0, 1]"]),
    ],
)
def test_bad_options_are_one_line_and_exit_2(rig_files, tmp_path, capsys, args, expected):
    (tmp_path / "afile").write_text("")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "latin1.json").write_bytes('{"icp": {"é": 1}}'.encode("latin-1"))
    (tmp_path / "cal.json").write_text('{"format": "rigcal.calibration", "version": 1, "sensors": {"cam0": {"world_from_sensor": '
                                       '[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}')
    code, out, err = run([a.format(path=rig_files[0], dir=tmp_path) for a in args], capsys)
    assert code == 2
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and "Traceback" not in out + err, err
    for word in expected:
        assert word in lines[0]
    assert not (tmp_path / "out").exists()  # told before the work: nothing written


def test_calibration_json_is_strict_json():
    """A figure that could not be computed (an edge with no inlier has no RMS) is written as null, not NaN."""
    from rigcal.io.calibration import _finite

    doc = {"edges": [{"rmse_mm": float("nan"), "fitness": 0.0, "eig": [1.0, float("inf")]}], "n": 3, "name": "x"}
    assert _finite(doc) == {"edges": [{"rmse_mm": None, "fitness": 0.0, "eig": [1.0, None]}], "n": 3, "name": "x"}


def test_a_truth_without_every_camera_is_named(rig_files, tmp_path):
    """--truth naming fewer cameras than the input: one error naming the file and the cameras it lacks."""
    from types import SimpleNamespace

    from rigcal.cli import _truth_rig
    from rigcal.errors import InputError
    from rigcal.io.calibration import Calibration

    rig = rig_files[1]
    truth = Calibration(rig.reference, {rig.reference: np.eye(4)}, source=tmp_path / "truth.json")
    with pytest.raises(InputError) as info:
        _truth_rig(SimpleNamespace(rig=rig, initial_rig=rig), truth)
    assert "truth.json" in str(info.value) and all(n in str(info.value) for n in rig.names[1:])


def test_no_output_is_written_over_an_input(rig_files, tmp_path, capsys):
    """--export-mcap naming the input, -o the directory of the --init or --calibration file: refused before the work."""
    import hashlib

    path = rig_files[0]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    code, out, err = run(["refine", path, "-o", tmp_path / "out", "--export-mcap", path], capsys)
    assert code == 2 and "would overwrite the INPUT file" in err and "--export-mcap" in err and len(err.strip().splitlines()) == 1
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest and not (tmp_path / "out").exists()
    # An earlier run's outputs as this run's --init, written into the same directory.
    (tmp_path / "prev").mkdir()
    init = tmp_path / "prev" / "calibration.json"
    init.write_text('{"format": "rigcal.calibration", "version": 1, "sensors": {"cam0": {"world_from_sensor": '
                    '[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}')
    before = init.read_text()
    code, out, err = run(["refine", path, "--init", init, "-o", tmp_path / "prev"], capsys)
    assert code == 2 and "would overwrite the --init file" in err and init.read_text() == before
    # Nor may the export be one of the set written into -o.
    code, out, err = run(["refine", path, "-o", tmp_path / "out2", "--export-mcap", tmp_path / "out2" / "calibration.json"], capsys)
    assert code == 2 and "is one of the files written into" in err and not (tmp_path / "out2").exists()
    checked = init.rename(tmp_path / "prev" / "validation.json")
    code, out, err = run(["validate", path, "--calibration", checked, "-o", tmp_path / "prev"], capsys)
    assert code == 2 and "would overwrite the --calibration file" in err and checked.read_text() == before


def test_brackets_in_paths_and_messages_print_as_they_are(rig_files, tmp_path, capsys):
    """Text from the command line and from files is not rich markup: 'd[/x]' raised a MarkupError traceback, and
    's[v2].h5' was printed as 's.h5', another file's name."""
    odd = tmp_path / "d[" / "x]"  # "d[/x]"
    odd.mkdir(parents=True)
    bad = odd / "s[v2].h5"
    bad.write_bytes(b"not an hdf5 file")
    code, out, err = run(["refine", bad], capsys)
    assert code == 2 and "d[/x]" in err and "s[v2].h5" in err and len(err.strip().splitlines()) == 1, err
    code, out, err = run(["inspect", bad], capsys)
    assert code == 2 and "s[v2].h5" in err, err
    assert main(["synth", str(tmp_path / "s"), "--width", "320", "--height", "180", "--frames", "1"]) == 0
    code, out, err = run(["refine", tmp_path / "s" / "scene.h5", "--stage", "ground", "-q", "-o", tmp_path / "out[/x]"], capsys)
    assert code == 0 and "out[/x]" in " ".join(out.split()), out
    calibration = tmp_path / "out[" / "x]" / "calibration.json"
    code, out, err = run(["validate", tmp_path / "s" / "scene.h5", "--calibration", calibration, "--stage", "ground", "-q"], capsys)
    assert code in (0, 1) and "out[/x]" in " ".join(out.split()) and "Traceback" not in err, (out, err)


def test_a_camera_whose_confidence_leaves_no_pixel_is_told_so(tmp_path, capsys):
    """Every pixel above max_confidence: the camera 'sees no usable floor' said nothing of why."""
    assert main(["synth", str(tmp_path / "s"), "--width", "320", "--height", "180", "--frames", "1"]) == 0
    with h5py.File(tmp_path / "s" / "scene.h5", "r+") as f:
        f["cameras/cam1/pooled_confidence"][...] = 100.0
    code, out, err = run(["refine", tmp_path / "s" / "scene.h5", "--stage", "ground", "-o", tmp_path / "o"], capsys)
    text = " ".join(out.split())
    assert code == 0 and "camera 'cam1' sees no usable floor (every pixel with depth has a confidence above max_confidence 50" in text, text


def test_a_truth_without_every_camera_is_refused_before_the_work(rig_files, tmp_path, capsys, monkeypatch):
    """--truth naming fewer cameras than the input: refused once the input is read, before any stage runs (the
    whole refinement ran first, and was lost)."""
    from rigcal_ground import GroundStage

    def no_stage(*args, **kwargs):
        raise AssertionError("a stage ran")

    monkeypatch.setattr(GroundStage, "run", no_stage)
    truth = tmp_path / "truth.json"
    truth.write_text('{"format": "rigcal.calibration", "version": 1, "sensors": {"cam0": {"world_from_sensor": '
                     '[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}')
    code, out, err = run(["refine", rig_files[0], "-q", "-o", tmp_path / "out", "--truth", truth], capsys)
    assert code == 2 and "truth.json" in err and "--truth" in err and "cam1" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
