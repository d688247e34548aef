"""B-bone maths against answers known by construction (Blender's own matrices are the check in
``tests/blender/test_skin_rig.py``), and the skin rig's constraint evaluation."""

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms
from selfcontact_retarget.core.geometry.bbones import (
    HANDLE_AUTO,
    BBone,
    deform_matrices,
    roll_frames,
    roll_of,
    segment_blend,
)
from selfcontact_retarget.core.model.skin_rig import (
    COPY_TRANSFORMS,
    DAMPED_TRACK,
    RigConstraint,
    SkinRig,
)

LENGTH = 0.3
SEGMENTS = 6


def _bone(ease=(1.0, 1.0), **kw) -> BBone:
    return BBone(SEGMENTS, LENGTH, (HANDLE_AUTO, HANDLE_AUTO), (False, False), (0.2, 0.2),
                 ease=ease, rest_ease=ease, **kw)


def _matrix(rotation=None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.eye(3) if rotation is None else rotation
    m[:3, 3] = translation
    return m


def _chain() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A bone along +Y from (0.1, 0.2, 0.3), its parent ending at its head and its child
    starting at its tail, all in line (rest matrices)."""
    head = np.array([0.1, 0.2, 0.3])
    bone = _matrix(translation=head)
    prev = _matrix(translation=head - np.array([0.0, 0.2, 0.0]))
    next_ = _matrix(translation=head + np.array([0.0, LENGTH, 0.0]))
    return bone, prev, next_


def test_a_straight_unposed_bbone_deforms_nothing() -> None:
    bone, prev, next_ = _chain()
    b = _bone()
    rest = b.boundaries(bone, prev, next_, prev, next_, rest=True)
    pose = b.boundaries(bone, prev, next_, prev, next_)
    mats = deform_matrices(b, bone, bone, pose, rest)
    np.testing.assert_allclose(mats, np.broadcast_to(np.eye(4), mats.shape), atol=1e-12)


def test_handles_in_line_give_equal_straight_segments() -> None:
    bone, prev, next_ = _chain()
    for ease in ((0.0, 0.0), (1.0, 1.0), (0.3, 1.7)):
        frames = _bone(ease).boundaries(bone, prev, next_, prev, next_)
        want_y = LENGTH * np.arange(SEGMENTS + 1) / SEGMENTS
        np.testing.assert_allclose(frames[:, :3, 3], np.column_stack(
            [np.zeros(SEGMENTS + 1), want_y, np.zeros(SEGMENTS + 1)]), atol=1e-3 * LENGTH)
        np.testing.assert_allclose(frames[:, :3, :3], np.broadcast_to(np.eye(3), (7, 3, 3)),
                                   atol=1e-9)
    # the boundaries' spacing is by the 32-step polyline, the parameter interpolated linearly
    # within a step: equal to a part in a thousand, exact at the ends
        np.testing.assert_allclose(frames[[0, 6], :3, 3], [(0, 0, 0), (0, LENGTH, 0)],
                                   atol=1e-12)


def test_a_rigid_motion_of_the_bone_and_its_handles_moves_every_segment_rigidly() -> None:
    bone, prev, next_ = _chain()
    rng = np.random.default_rng(3)
    motion = _matrix(transforms.axis_angle_matrix(rng.normal(size=3), 1.1), rng.normal(size=3))
    b = _bone(curve=(0.01, -0.02, 0.03, 0.0), rest_curve=(0.01, -0.02, 0.03, 0.0))
    rest = b.boundaries(bone, prev, next_, prev, next_, rest=True)
    pose = b.boundaries(motion @ bone, motion @ prev, motion @ next_, prev, next_)
    mats = deform_matrices(b, motion @ bone, bone, pose, rest)
    np.testing.assert_allclose(mats, np.broadcast_to(motion, mats.shape), atol=1e-9)


def test_a_bent_child_turns_the_end_of_the_spline_to_its_direction() -> None:
    bone, _, _ = _chain()
    turn = transforms.axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.pi / 3)
    next_ = _matrix(turn, bone[:3, 3] + np.array([0.0, LENGTH, 0.0]))
    frames = _bone().boundaries(bone, None, next_)
    np.testing.assert_allclose(frames[-1, :3, 1], turn[:, 1], atol=1e-9)
    np.testing.assert_allclose(frames[0, :3, :3], np.eye(3), atol=1e-9)  # no start handle
    np.testing.assert_allclose(frames[-1, :3, 3], (0.0, LENGTH, 0.0), atol=1e-12)
    # the tail stays on the bone's axis, so the curve swings out the other way first (an S)
    angles = np.arctan2(-frames[:, 0, 1], frames[:, 1, 1])
    assert angles[1] < 0 < angles[-2] and angles[-1] == pytest.approx(np.pi / 3)


def test_a_child_rolled_about_the_bone_rolls_its_end_by_as_much() -> None:
    bone, _, _ = _chain()
    roll = 0.4
    next_ = _matrix(transforms.axis_angle_matrix(np.array([0.0, 1.0, 0.0]), roll),
                    bone[:3, 3] + np.array([0.0, LENGTH, 0.0]))
    frames = _bone().boundaries(bone, None, next_)
    rolls = np.arctan2(frames[:, 0, 2], frames[:, 2, 2])
    np.testing.assert_allclose(rolls, roll * np.arange(SEGMENTS + 1) / SEGMENTS, atol=1e-9)


def test_roll_frames_and_roll_of_are_inverse() -> None:
    rng = np.random.default_rng(5)
    axis = transforms.normalized(rng.normal(size=(20, 3)))
    roll = rng.uniform(-3.0, 3.0, size=20)
    frames = roll_frames(axis, roll)
    np.testing.assert_allclose(frames[:, :, 1], axis, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    np.testing.assert_allclose(roll_of(frames, axis), roll, atol=1e-9)
    np.testing.assert_allclose(roll_frames(np.array([0.0, 1.0, 0.0]), 0.0), np.eye(3))
    np.testing.assert_allclose(roll_frames(np.array([0.0, -1.0, 0.0]), 0.0),
                               np.diag([-1.0, -1.0, 1.0]))


def test_segment_blend_maps_height_along_the_bone() -> None:
    bone, _, _ = _chain()
    heights = np.array([-0.1, 0.0, 0.25, 1.5, 5.99, 6.0, 7.0]) * LENGTH / SEGMENTS
    points = bone[:3, 3] + np.column_stack([np.full(7, 0.05), heights, np.zeros(7)])
    index, blend = segment_blend(_bone(), bone, points)
    np.testing.assert_array_equal(index, [0, 0, 0, 1, 5, 5, 5])
    np.testing.assert_allclose(blend, [0.0, 0.0, 0.25, 0.5, 0.99, 1.0, 1.0], atol=1e-9)


def test_bad_bbone_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 2 segments"):
        BBone(1, LENGTH, (HANDLE_AUTO, HANDLE_AUTO), (False, False))


def _two_bone_rig(influence: float) -> SkinRig:
    """Bone 0 follows canonical bone 0, bone 1 canonical bone 1; bone 2 copies bone 0, then
    bone 1 with ``influence``, then tracks bone 1's head."""
    rest = np.stack([_matrix(translation=(0.0, 0.0, 0.0)), _matrix(translation=(0.0, 1.0, 0.0)),
                     _matrix(translation=(0.0, 0.0, 0.0))])
    cons = ((), (), (RigConstraint(COPY_TRANSFORMS, 0), RigConstraint(COPY_TRANSFORMS, 1,
                                                                       influence),
                     RigConstraint(DAMPED_TRACK, 1)))
    return SkinRig(("a", "b", "c"), rest, np.ones(3), np.array([0, 1, -1]),
                   np.array([-1, -1, -1]), np.broadcast_to(np.eye(4), (3, 4, 4)).copy(), cons,
                   np.eye(4))


def test_the_skin_rig_blends_copied_transforms_by_slerp_and_tracks() -> None:
    twist = _matrix(transforms.axis_angle_matrix(np.array([0.0, 1.0, 0.0]), 1.0))
    motions = np.stack([np.eye(4), twist, np.eye(4)])[None]  # bone b twists about its axis
    poses = _two_bone_rig(0.5).poses(motions)[0]
    # halfway between a (no turn, at the origin) and b (a turn of 1 rad about Y, at y = 1):
    # half the twist, halfway up; the track towards b's head keeps Y on the axis
    np.testing.assert_allclose(poses[2, :3, :3], transforms.axis_angle_matrix(
        np.array([0.0, 1.0, 0.0]), 0.5), atol=1e-12)
    np.testing.assert_allclose(poses[2, :3, 3], (0.0, 0.5, 0.0), atol=1e-12)


def test_a_rig_that_reads_a_later_bone_is_refused() -> None:
    rig = _two_bone_rig(1.0)
    with pytest.raises(ValueError, match="dependency order"):
        SkinRig(rig.names, rig.rest, rig.lengths, rig.follow, rig.parent, rig.basis,
                ((RigConstraint(COPY_TRANSFORMS, 2),), (), ()), rig.armature)
