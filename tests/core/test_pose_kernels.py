"""The pose kernels (quaternions of rotations, local rotations of a world pose) against the
numpy reference in tests/core/reference: the same bits for the quaternions, to rounding for
the local rotations; any leading axes, dtype and layout taken."""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.kernels import pose as pose_kernels
from selfcontact_retarget.core.model.pose import BodyPose, local_from_world
from tests.core.reference import pose as reference
from tests.core.test_reconstruction import limb_pose
from tests.core.test_solver_fixtures import performer


@pytest.fixture(scope="module")
def user():
    return performer(np.random.default_rng(5))[0]


def test_quaternions_are_the_same_bits() -> None:
    rng = np.random.default_rng(21)
    m = tf.axis_angle_matrix(rng.normal(size=(400, 3)), rng.uniform(-4, 4, size=400))
    # each of Shepperd's branches and their ties, a NaN, an infinity
    m[0] = np.eye(3)
    m[1:4] = [np.diag(d) for d in ([1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0])]
    m[4] = np.diag([-1.0, -1.0, -1.0])
    m[5, 0, 0] = np.nan
    m[6, 1, 2] = np.inf
    for shape in ((400,), (20, 20), ()):
        rotations = m.reshape(*shape, 3, 3) if shape else m[7]
        out = []
        for function in (tf.quat_wxyz_from_matrix, reference.quat_wxyz_from_matrix):
            with np.errstate(invalid="ignore"):  # the NaN and infinite rows
                out.append(function(rotations))
        assert out[0].shape == out[1].shape == (*shape, 4)
        np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_local_rotations_match(user, batch) -> None:
    skeleton = user.body.skeleton
    truth = limb_pose(user, np.random.default_rng(22), frames=6, finger_flex=True)
    frames = {(): truth.frames[0], (5,): truth.frames[:5],
              (2, 3): truth.frames.reshape(2, 3, *truth.frames.shape[1:])}[batch]
    pose = BodyPose(truth.topology, frames, np.broadcast_to(skeleton.lengths,
                                                            frames.shape[:-2]))
    out = [local_from_world(skeleton, pose), reference.local_from_world(skeleton, pose)]
    for a, b in zip(out[0], out[1], strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert out[0][0].shape == (*batch, len(truth.topology.bones), 4)


def test_local_rotations_kernel_takes_the_identity_above_a_root() -> None:
    frames = np.broadcast_to(np.eye(4), (1, 2, 4, 4)).copy()
    frames[0, 0, :3, 3] = [1.0, 2.0, 3.0]
    quats, roots = np.empty((1, 2, 4)), np.empty((1, 3))
    pose_kernels.local_rotations_kernel(frames, np.array([-1, 0]),
                                        np.broadcast_to(np.eye(3), (2, 3, 3)).copy(), quats,
                                        roots)
    np.testing.assert_array_equal(quats[0], [[1.0, 0, 0, 0], [1.0, 0, 0, 0]])
    np.testing.assert_array_equal(roots[0], [1.0, 2.0, 3.0])


def test_quaternions_take_any_dtype_and_layout_and_refuse_other_shapes() -> None:
    rng = np.random.default_rng(23)
    m = tf.axis_angle_matrix(rng.normal(size=(6, 3)), rng.uniform(-3, 3, size=6))
    strided = np.repeat(m, 2, axis=0)[::2]
    strided.flags.writeable = False
    np.testing.assert_array_equal(tf.quat_wxyz_from_matrix(strided),
                                  reference.quat_wxyz_from_matrix(m))
    np.testing.assert_array_equal(tf.quat_wxyz_from_matrix(m.astype(np.float32)),
                                  reference.quat_wxyz_from_matrix(m.astype(np.float32)))
    assert tf.quat_wxyz_from_matrix(np.eye(3, dtype=int)).tolist() == [1.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        tf.quat_wxyz_from_matrix(np.eye(4))
