import numpy as np
import pytest

from gsrealblur.geometry import camera_center, look_at, project, quat_to_rotmat, rotmat_to_quat, so3_exp, so3_log


def random_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return quat_to_rotmat(q)


def test_quaternion_round_trip_and_sign():
    rots = random_rotations(50)
    q = rotmat_to_quat(rots)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(quat_to_rotmat(q), rots, atol=1e-12)
    for r in rots:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_quaternion_matches_axis_angle():
    # 90 degrees about z: q = (cos 45, 0, 0, sin 45); R maps x to y.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(quat_to_rotmat(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(so3_exp(np.array([0, 0, np.pi / 2])), quat_to_rotmat(q), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.0, np.pi - 1e-3])
def test_so3_exp_log_inverse(angle):
    axis = np.array([0.3, -0.5, 0.8])
    omega = angle * axis / np.linalg.norm(axis)
    rot = so3_exp(omega)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(so3_log(rot), omega, atol=1e-7)


def test_look_at_projects_target_to_principal_point_and_is_upright():
    eye, target = np.array([1.0, -0.5, -2.0]), np.array([0.2, 0.1, 4.0])
    rot, t = look_at(eye, target)
    np.testing.assert_allclose(camera_center(rot, t), eye, atol=1e-12)
    uv, z = project(np.array([target, target + [0, -1.0, 0]]), rot, t, 300, 300, 160, 120)
    np.testing.assert_allclose(uv[0], [160, 120], atol=1e-9)
    assert z[0] == pytest.approx(np.linalg.norm(target - eye))
    assert uv[1, 1] < 120  # world up (-y) appears up in the image (smaller v)


def test_look_at_is_a_proper_rotation():
    rot, _ = look_at(np.array([0.0, 0, 0]), np.array([0.0, 0, 1]))
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-12)  # looking along +z with -y up: identity
    rot, _ = look_at(np.array([0.3, 0.2, 0]), np.array([-1.0, 0.5, 3]))
    assert np.linalg.det(rot) == pytest.approx(1.0)


def test_umeyama_recovers_a_known_similarity_and_pose_transform():
    from gsrealblur.geometry import Sim3, rotation_error_deg, umeyama

    rng = np.random.default_rng(1)
    pts = rng.normal(size=(20, 3))
    true = Sim3(2.5, so3_exp(np.array([0.3, -1.0, 0.5])), np.array([1.0, -2.0, 0.5]))
    est = umeyama(pts, true.apply(pts))
    assert est.scale == pytest.approx(2.5)
    np.testing.assert_allclose(est.rotation, true.rotation, atol=1e-10)
    np.testing.assert_allclose(est.translation, true.translation, atol=1e-10)
    # a camera in frame A, moved into frame B, still sees the (moved) points at the same pixels
    rot, t = look_at(np.array([0.0, 0, -5]), np.zeros(3))
    rot_b, t_b = true.transform_pose(rot, t)
    uv_a, _ = project(pts, rot, t, 100, 100, 50, 50)
    uv_b, _ = project(true.apply(pts), rot_b, t_b, 100, 100, 50, 50)
    np.testing.assert_allclose(uv_a, uv_b, atol=1e-9)
    assert rotation_error_deg(so3_exp(np.array([0, 0, np.radians(3.0)])), np.eye(3)) == pytest.approx(3.0)


def test_align_trajectory_recovers_similarity_from_a_straight_path():
    """A straight camera path leaves Umeyama's rotation about the path free; orientations fix it."""
    from gsrealblur.geometry import Sim3, align_trajectory, camera_center

    true = Sim3(0.7, so3_exp(np.array([0.2, 0.4, -0.1])), np.array([3.0, 0.0, -1.0]))
    rots, centres, rots_b, centres_b = [], [], [], []
    for x in np.linspace(-1, 1, 15):
        rot, t = look_at(np.array([x, 0.0, 0.0]), np.array([0.5 * x, 0.2, 5.0]))
        rb, tb = true.transform_pose(rot, t)
        rots.append(rot), centres.append(camera_center(rot, t)), rots_b.append(rb), centres_b.append(camera_center(rb, tb))
    est = align_trajectory(np.array(centres), np.array(centres_b), np.array(rots), np.array(rots_b))
    assert est.scale == pytest.approx(0.7)
    np.testing.assert_allclose(est.rotation, true.rotation, atol=1e-10)
    np.testing.assert_allclose(est.translation, true.translation, atol=1e-10)
