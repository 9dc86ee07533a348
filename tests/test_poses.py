"""Property tests of the pose algebra: a_from_b naming, inverses, quaternions, exp/log."""

import numpy as np
import pycolmap
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rigcal import poses

finite = st.floats(-5, 5, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
rotvec = st.tuples(*(st.floats(-3.1, 3.1, allow_nan=False),) * 3).map(np.array).filter(lambda w: np.linalg.norm(w) < 3.1)


@st.composite
def rigid(draw):
    return poses.make_pose(poses.so3_exp(draw(rotvec)), draw(vec3))


@given(rigid())
def test_inverse_composes_to_identity(a_from_b):
    np.testing.assert_allclose(poses.invert(a_from_b) @ a_from_b, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(a_from_b @ poses.invert(a_from_b), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(poses.invert(a_from_b), np.linalg.inv(a_from_b), atol=1e-9)


@given(rigid(), rigid(), st.lists(vec3, min_size=1, max_size=5))
def test_compose_maps_points_through_frames(a_from_b, b_from_c, pts):
    p_c = np.array(pts)
    direct = poses.transform_points(poses.compose(a_from_b, b_from_c), p_c)
    stepwise = poses.transform_points(a_from_b, poses.transform_points(b_from_c, p_c))
    np.testing.assert_allclose(direct, stepwise, atol=1e-9)


@given(rigid())
def test_results_are_rigid(pose):
    assert poses.is_rigid(pose)
    assert poses.is_rigid(poses.invert(pose))


@given(rotvec)
def test_so3_log_inverts_exp(w):
    np.testing.assert_allclose(poses.so3_log(poses.so3_exp(w)), w, atol=1e-7)


def test_so3_log_near_pi():
    for axis in np.eye(3):
        w = axis * (np.pi - 1e-6)
        np.testing.assert_allclose(poses.so3_log(poses.so3_exp(w)), w, atol=1e-5)


@given(st.tuples(*(finite,) * 6).map(np.array).filter(lambda x: np.linalg.norm(x[:3]) < 3.0))
def test_se3_log_inverts_exp(xi):
    np.testing.assert_allclose(poses.se3_log(poses.se3_exp(xi)), xi, atol=1e-7)


@given(rigid())
def test_quaternion_round_trips_and_orders(pose):
    r = pose[:3, :3]
    wxyz = poses.quat_wxyz_from_matrix(r)
    assert wxyz[0] >= 0 and abs(np.linalg.norm(wxyz) - 1) < 1e-12
    np.testing.assert_allclose(poses.matrix_from_quat_wxyz(wxyz), r, atol=1e-9)
    xyzw = poses.quat_xyzw_from_matrix(r)
    np.testing.assert_allclose(xyzw, np.r_[wxyz[1:], wxyz[0]])
    # pycolmap's Rotation3d takes [x, y, z, w] and agrees on the matrix.
    np.testing.assert_allclose(pycolmap.Rotation3d(xyzw).matrix(), r, atol=1e-9)


@given(rigid())
def test_pycolmap_rigid3d_matches_the_matrix(cam_from_rig):
    from rigcal.io.colmap import pose_of_rigid3d, rigid3d

    np.testing.assert_allclose(pose_of_rigid3d(rigid3d(cam_from_rig)), cam_from_rig, atol=1e-9)
    np.testing.assert_allclose(pose_of_rigid3d(rigid3d(cam_from_rig).inverse()), poses.invert(cam_from_rig), atol=1e-9)


@given(rigid(), rigid(), rigid())
def test_cam_from_rig_is_colmap_convention(world_from_cam, world_from_ref, rig_from_world_pose):
    # cam_from_world = cam_from_rig · rig_from_world with the rig frame = the reference camera.
    cam_from_rig = poses.cam_from_rig(world_from_cam, world_from_ref)
    np.testing.assert_allclose(
        cam_from_rig @ poses.invert(world_from_ref), poses.invert(world_from_cam), atol=1e-9
    )
    np.testing.assert_allclose(poses.cam_from_rig(world_from_ref, world_from_ref), np.eye(4), atol=1e-12)


@given(rotvec, st.floats(1e-7, 1.0))
def test_tilt_measures_only_gravity(w, small):
    pose = poses.make_pose(poses.so3_exp(w), [0, 0, 0])
    yawed = poses.make_pose(poses.so3_exp([0.0, 0.7, 0.0]), [0, 0, 0]) @ pose
    assert poses.tilt_deg(yawed, pose) < 1e-6  # yaw about world +Y does not change gravity
    tilted = poses.make_pose(poses.so3_exp([small, 0.0, 0.0]), [0, 0, 0]) @ pose
    assert abs(poses.tilt_deg(tilted, pose) - np.degrees(small)) < 1e-6


@settings(max_examples=50)
@given(st.tuples(*(st.floats(-1, 1),) * 9).map(lambda v: np.array(v).reshape(3, 3)).filter(lambda m: abs(np.linalg.det(m)) > 1e-2))
def test_nearest_rotation_is_a_rotation(m):
    r = poses.nearest_rotation(m)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
    assert abs(np.linalg.det(r) - 1) < 1e-9


small_rotvec = st.tuples(*(st.floats(-0.05, 0.05, allow_nan=False),) * 3).map(np.array)


@given(rigid(), rigid(), rigid(), small_rotvec, vec3)
@settings(max_examples=50, deadline=None)
def test_axis_errors_read_back_a_perturbation_about_the_camera_centre(world_shift, ref_pose, cam_pose, r, t):
    """An estimate whose whole world is moved, and one camera turned by ``r`` about its centre and shifted by
    ``t``, has exactly that error along the axes its uncertainty is reported on."""
    from rigcal.evaluate import axis_errors
    from rigcal.rig import Intrinsics, Rig, Sensor

    sensors = {n: Sensor(n, Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)) for n in ("ref", "cam")}
    truth = Rig(sensors, {"ref": ref_pose, "cam": cam_pose}, "ref")
    moved = poses.make_pose(poses.so3_exp(r) @ cam_pose[:3, :3], cam_pose[:3, 3] + t)
    estimate = Rig(sensors, {"ref": world_shift @ ref_pose, "cam": world_shift @ moved}, "ref")
    errors = axis_errors(estimate, truth)
    np.testing.assert_allclose(errors["cam"], np.r_[np.degrees(r), 1000.0 * t], atol=1e-6)
    np.testing.assert_allclose(errors["ref"], 0.0, atol=1e-6)


@given(rigid(), rotvec, vec3)
def test_motion_is_the_turn_and_the_centre_displacement(before, w, shift):
    """A camera turned by |w| about its own centre and moved by ``shift``: motion says exactly that, wherever it
    stands (no lever arm about the world origin), and the same backwards."""
    turned = poses.make_pose(poses.so3_exp(w) @ before[:3, :3], before[:3, 3] + shift)
    rotation_deg, translation_mm = poses.motion(before, turned)
    assert rotation_deg == pytest.approx(np.degrees(np.linalg.norm(w)), abs=1e-6)
    assert translation_mm == pytest.approx(1000.0 * np.linalg.norm(shift), abs=1e-6)
    assert poses.motion(turned, before) == pytest.approx((rotation_deg, translation_mm), abs=1e-6)


small_rotvec = st.tuples(*(st.floats(-0.05, 0.05, allow_nan=False),) * 3).map(np.array)


@given(rigid(), small_rotvec, vec3)
def test_mean_pose_of_a_symmetric_spread_is_its_centre(centre, w, shift):
    """Poses turned by ±w about the centre camera's own axes and moved by ±shift average back to it exactly."""
    plus = poses.make_pose(centre[:3, :3] @ poses.so3_exp(w), centre[:3, 3] + shift)
    minus = poses.make_pose(centre[:3, :3] @ poses.so3_exp(-w), centre[:3, 3] - shift)
    np.testing.assert_allclose(poses.mean_pose([plus, minus]), centre, atol=1e-9)
    np.testing.assert_allclose(poses.mean_pose([centre]), centre, atol=1e-12)


@given(st.lists(rigid(), min_size=2, max_size=4), rigid())
def test_mean_pose_is_rigid_and_moves_with_the_frame(samples, world_from_other):
    """The mean is a rigid pose, and the mean of poses given in another world frame is the same mean given there."""
    mean = poses.mean_pose(samples)
    assert poses.is_rigid(mean)
    moved = poses.mean_pose([world_from_other @ p for p in samples])
    if np.linalg.svd(np.sum([p[:3, :3] for p in samples], axis=0))[1][-1] > 1e-3:  # a unique chordal mean
        np.testing.assert_allclose(moved, world_from_other @ mean, atol=1e-6)
