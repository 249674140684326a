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
