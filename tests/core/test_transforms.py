"""Batch transforms against scipy and against their own single-item twins."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from selfcontact_retarget.core.geometry import transforms as tf

RNG = np.random.default_rng(1234)


def random_rotations(n: int) -> np.ndarray:
    return Rotation.random(n, random_state=7).as_matrix()


def test_quat_from_matrix_matches_scipy_up_to_sign() -> None:
    r = random_rotations(500)
    q = tf.quat_wxyz_from_matrix(r)
    xyzw = Rotation.from_matrix(r).as_quat()
    expected = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    expected *= np.sign(expected[:, :1])
    np.testing.assert_allclose(q, expected, atol=1e-12)
    assert np.all(q[:, 0] >= 0)


def test_quat_from_matrix_all_shepperd_branches() -> None:
    # 180-degree turns about each axis exercise the x, y and z branches, identity the w branch
    for axis in np.eye(3):
        r = tf.axis_angle_matrix(axis, np.pi * 0.999)
        q = tf.quat_wxyz_from_matrix(r)
        np.testing.assert_allclose(tf.matrix_from_quat_wxyz(q), r, atol=1e-12)
    np.testing.assert_allclose(tf.quat_wxyz_from_matrix(np.eye(3)), [1, 0, 0, 0])


def test_matrix_from_quat_matches_scipy() -> None:
    q = RNG.normal(size=(300, 4))
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(tf.matrix_from_quat_wxyz(q), expected, atol=1e-12)


def test_quat_multiply_composes_like_matrices() -> None:
    a, b = random_rotations(100), random_rotations(100)[::-1]
    qa, qb = tf.quat_wxyz_from_matrix(a), tf.quat_wxyz_from_matrix(b)
    np.testing.assert_allclose(tf.matrix_from_quat_wxyz(tf.quat_wxyz_multiply(qa, qb)), a @ b,
                               atol=1e-12)
    inverse = tf.matrix_from_quat_wxyz(tf.quat_wxyz_conjugate(qa))
    np.testing.assert_allclose(inverse, np.swapaxes(a, -1, -2), atol=1e-12)


def test_axis_angle_matches_scipy_rotvec_and_single_items() -> None:
    axes = tf.normalized(RNG.normal(size=(50, 3)))
    angles = RNG.uniform(-np.pi, np.pi, size=50)
    batch = tf.axis_angle_matrix(axes, angles)
    expected = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    np.testing.assert_allclose(batch, expected, atol=1e-12)
    for i in range(5):
        np.testing.assert_allclose(tf.axis_angle_matrix(axes[i], angles[i]), batch[i], atol=1e-15)


@pytest.mark.parametrize("flip", [False, True])
def test_rotation_between_maps_directions(flip: bool) -> None:
    a = tf.normalized(RNG.normal(size=(100, 3)))
    b = -a if flip else tf.normalized(RNG.normal(size=(100, 3)))
    r = tf.rotation_between(a, b)
    np.testing.assert_allclose(tf.rotate_vectors(r, a), b, atol=1e-9)
    assert np.all(tf.is_rotation(r))


def test_rotation_from_axes_zx_is_right_handed_with_exact_z() -> None:
    z = RNG.normal(size=(100, 3))
    x = RNG.normal(size=(100, 3))
    r = tf.rotation_from_axes_zx(z, x)
    assert np.all(tf.is_rotation(r, 1e-12))
    np.testing.assert_allclose(r[..., 2], tf.normalized(z), atol=1e-12)
    assert np.all(np.sum(r[..., 0] * x, axis=-1) > 0)


def test_rigid_inverse_and_points() -> None:
    r = random_rotations(20)
    t = RNG.normal(size=(20, 3))
    f = tf.rigid_from_rotation_translation(r, t)
    np.testing.assert_allclose(f @ tf.rigid_inverse(f), np.broadcast_to(np.eye(4), f.shape),
                               atol=1e-12)
    p = RNG.normal(size=(20, 3))
    np.testing.assert_allclose(tf.transform_points(f, p),
                               np.einsum("nij,nj->ni", r, p) + t, atol=1e-12)
    pos, q = tf.position_quat_wxyz_from_rigid(f)
    np.testing.assert_allclose(tf.rigid_from_position_quat_wxyz(pos, q), f, atol=1e-12)


def test_orthonormalized_and_is_rotation() -> None:
    r = random_rotations(10)
    noisy = r + RNG.normal(scale=1e-3, size=r.shape)
    assert not np.any(tf.is_rotation(noisy))
    fixed = tf.orthonormalized(noisy)
    assert np.all(tf.is_rotation(fixed, 1e-12))
    np.testing.assert_allclose(fixed, r, atol=5e-3)
    reflection = np.diag([1.0, 1.0, -1.0])
    assert not tf.is_rotation(reflection)
    assert not tf.is_rotation(np.full((3, 3), np.nan))


def test_quat_angle_matches_scipy_and_is_exact_near_zero() -> None:
    quat_wxyz_angle = tf.quat_wxyz_angle
    r = Rotation.random(40, random_state=3)
    q = r.as_quat(scalar_first=True)
    want = np.array([[(r[i].inv() * r[j]).magnitude() for j in range(40)] for i in range(40)])
    np.testing.assert_allclose(quat_wxyz_angle(q[:, None], q[None]), want, atol=1e-9)
    assert quat_wxyz_angle(q[0], q[0]) == 0.0 and quat_wxyz_angle(q[0], -q[0]) == 0.0
    tiny = Rotation.from_rotvec([1e-9, 0.0, 0.0]).as_quat(scalar_first=True)
    assert abs(quat_wxyz_angle(np.array([1.0, 0, 0, 0]), tiny) - 1e-9) < 1e-15
