"""report.html: self-contained, says what a person must check, and renders in a real browser."""

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import rigcal
import rigcal.report
from rigcal import poses
from rigcal.pipeline import write_outputs
from rigcal.rig import Dataset
from rigcal.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    scene = generate(SynthConfig(scene="furnished", width=480, height=270, frames=2, seed=5))
    observations = dict(scene.observations)
    observations["cam3"].depth = np.full_like(observations["cam3"].depth, np.nan)  # a camera that sees nothing
    observations["cam3"].depth[:4, :4] = 2.0
    result = rigcal.refine(Dataset(scene.initial, observations, Path("synthetic.h5")), stage="ground")
    out = tmp_path_factory.mktemp("report")
    return write_outputs(result, out)["report"], result


def test_residual_histograms_show_the_refinement_helped():
    """At the refined poses the pairs' residuals are smaller than at the initial ones."""
    from rigcal.report import _band_cloud, pair_distances, residual_histograms
    from rigcal.stages import StageReport

    scene = generate(SynthConfig(scene="furnished", width=640, height=360, frames=2, seed=5))
    result = rigcal.refine(Dataset(scene.initial, scene.observations, Path("synthetic.h5")), stage="icp")
    # A plugin stage after icp that registers no pair: the histograms are still icp's pairs'.
    result.reports.append(StageReport("after_icp"))
    figures = residual_histograms(result)
    assert "<svg" in figures and "No camera pairs were registered" not in figures
    initial = {n: _band_cloud(result, result.initial_rig, n) for n in result.rig.names}
    refined = {n: _band_cloud(result, result.rig, n) for n in result.rig.names}
    before = pair_distances(initial, "cam0", "cam1")
    after = pair_distances(refined, "cam0", "cam1")
    assert len(after) > 500
    assert np.median(after) < 0.6 * np.median(before)
    assert "cam0 → cam1" in rigcal.report.residual_histograms(result)
    # The same rig in a map's coordinates, 50 km out: the same residuals (small_gicp's voxel keys ran out there,
    # and the figures were lost to a stream of warnings).
    far = {n: poses.make_pose(np.eye(3), [5e4, 0.0, -3e4]) @ p for n, p in result.rig.world_from_camera.items()}
    moved = {n: _band_cloud(result, result.rig.with_poses(far), n) for n in result.rig.names}
    np.testing.assert_allclose(pair_distances(moved, "cam0", "cam1"), after, atol=1e-6)


def test_report_says_what_to_check(report):
    path, result = report
    html = path.read_text()
    assert "cam3" in html and "could not be calibrated" in html
    # What became of it, not a blanket "left unchanged": it moved with the levelled reference (in the marker world
    # beside it, it was 0.41° / 51 mm from its initial pose relative to the rig, "left unchanged").
    assert "cam3 (no_floor, kept at its initial pose relative to the reference)" in html
    assert "Every camera was calibrated" not in html
    assert "sees no usable floor" in html  # the warning in plain words
    for name in result.rig.names:
        assert name in html
    assert html.count("<svg") == 2  # before and after
    assert rigcal.__version__ in html and "synthetic.h5" in html
    assert "min_depth_m" in html  # the parameters
    assert "Residuals per camera pair" in html
    # Self-contained: nothing fetched from elsewhere.
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:|//)", html)


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed (make test installs it as root)")
def test_report_renders_in_headless_chromium(report, tmp_path):
    import open3d as o3d

    path, _ = report
    shot = tmp_path / "shot.png"
    subprocess.run(
        ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", f"--screenshot={shot}",
         "--window-size=1200,2400", path.as_uri()],
        check=True, capture_output=True, timeout=120,
    )
    image = np.asarray(o3d.io.read_image(str(shot)))[..., :3].astype(int)
    assert image.shape[0] == 2400 and image.shape[1] == 1200
    assert (image.std(axis=(0, 1)) > 10).all()  # not a blank page
    # The top-down views drew every camera's colour (#1f77b4 blue, #d62728 red, #2ca02c green).
    for rgb in ((0x1F, 0x77, 0xB4), (0xD6, 0x27, 0x28), (0x2C, 0xA0, 0x2C)):
        close = np.all(np.abs(image - np.array(rgb)) < 40, axis=-1)
        assert close.sum() > 30, rgb
    # The verdict in red (#b42318) is visible.
    assert np.all(np.abs(image - np.array((0xB4, 0x23, 0x18))) < 30, axis=-1).sum() > 50


def test_a_ground_only_run_says_it_levelled_and_did_not_align():
    from rigcal.report import render_report

    scene = generate(SynthConfig(scene="furnished", width=320, height=180, frames=1, seed=5))
    result = rigcal.refine(Dataset(scene.initial, scene.observations, Path("synthetic.h5")), stage="ground")
    html = render_report(result)
    assert "Every camera was calibrated" not in html and "levelled on the floor" in html and "Yaw and horizontal" in html


def test_edge_table_names_its_units_and_reads_the_nested_figures():
    from rigcal.report import edge_table

    edge = {"source": "cam0", "target": "cam1", "status": "rejected", "reason": "moved 1166 mm", "fitness": 0.33, "rmse_mm": 15.6,
            "overlap": 0.65, "observable": ["rx", "ty"], "eigenvalues": [3.0, 1.0],
            "information_std": {"rotation_deg": [0.8, 1.2, 0.5], "translation_mm": [None, 52.6, 23.4]},  # tx unseen
            "correction": {"rotation_deg": 7.7, "translation_mm": 1166.1}, "graph_weight": 0.0, "innovation": None}
    html = edge_table([edge])
    for header in ("inlier RMS (mm)", "σ worst rotation (°)", "σ worst translation (mm)", "correction (mm)", "innovation"):
        assert f">{header}<" in html
    assert ">1.200<" in html and ">52.600<" in html and ">1166.100<" in html and ">rx, ty<" in html
    assert "eigenvalues" not in html  # the raw information's eigenvalues (mixed units) stay in calibration.json
    assert "99.9 %" in html


def test_another_stages_edges_keep_their_own_keys():
    from rigcal.report import edge_table

    html = edge_table([{"source": "a", "target": "b", "score": 3.5, "information_std": [1, 2]}], stage="mystage")
    assert ">score<" in html and ">3.500<" in html and "inlier RMS" not in html
