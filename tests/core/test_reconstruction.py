"""Reconstruction of the performer from trackers: exact on exact input, holds on bad input."""

import logging

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import TRACKER_ROLES
from selfcontact_retarget.core.formats.profiles import UserProfile
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, finger_bone_name
from selfcontact_retarget.core.model.pose import BodyPose, rest_pose, world_from_local
from selfcontact_retarget.core.retarget.reconstruction import (
    HoldState,
    TrackerArrays,
    UserRig,
    reconstruct,
    usable_poses,
)
from tests.core.test_solver_fixtures import performer, tracker_arrays

RNG = np.random.default_rng(11)


def limb_pose(user: UserProfile, rng: np.random.Generator, frames: int = 4,
              finger_flex: bool = False, min_flex: float = 0.0) -> BodyPose:
    """True poses the tracker model can represent exactly: the whole body moved rigidly, free
    upper arms, thighs, hands and feet, hinge-only elbows and knees, a straight spine, and
    (optionally) fingers flexed equally at their two distal joints. Elbows and knees flex by at
    least ``min_flex`` radians."""
    topo = user.body.topology
    n = len(topo.bones)
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (frames, n, 1))

    def set_rot(bone: str, rot: np.ndarray) -> None:
        quats[:, topo.bone_index[bone]] = tf.quat_wxyz_from_matrix(rot)

    set_rot("pelvis", tf.axis_angle_matrix([0, 0, 1], rng.uniform(-3, 3, size=frames)))
    for s in SIDES:
        for bone in (f"upperarm_{s}", f"thigh_{s}", f"hand_{s}", f"foot_{s}"):
            set_rot(bone, tf.axis_angle_matrix(rng.normal(size=(frames, 3)),
                                               rng.uniform(0, 0.8, size=frames)))
        for bone in (f"forearm_{s}", f"shin_{s}"):
            set_rot(bone, tf.axis_angle_matrix([1.0, 0, 0],
                                               rng.uniform(min_flex, 1.8, size=frames)))
        if finger_flex:
            for finger in FINGERS[1:]:
                alpha = rng.uniform(0, 1.0, size=frames)
                for seg in ("02", "03"):
                    set_rot(finger_bone_name(finger, seg, s),
                            tf.axis_angle_matrix([1.0, 0, 0], alpha))
    root = rng.normal(scale=0.5, size=(frames, 3)) * [1, 1, 0] + user.body.skeleton.frame(
        "pelvis")[:3, 3]
    return world_from_local(user.body.skeleton, quats, root)


@pytest.fixture(scope="module")
def setup() -> tuple[UserProfile, dict, UserRig]:
    user, offsets = performer(np.random.default_rng(3))
    return user, offsets, UserRig.build(user)


def test_rest_pose_comes_back_exactly(setup) -> None:
    user, offsets, rig = setup
    rest = rest_pose(user.body.skeleton)
    batch = BodyPose(rest.topology, rest.frames[None], rest.lengths[None])
    out = reconstruct(rig, tracker_arrays(batch, offsets)).pose
    np.testing.assert_allclose(out.frames, batch.frames, atol=1e-12)
    np.testing.assert_allclose(out.lengths, batch.lengths, atol=1e-12)


def test_limbs_hands_feet_and_fingers_come_back_exactly(setup) -> None:
    user, offsets, rig = setup
    truth = limb_pose(user, RNG, finger_flex=True)
    out = reconstruct(rig, tracker_arrays(truth, offsets)).pose
    np.testing.assert_allclose(out.frames, truth.frames, atol=1e-9)
    np.testing.assert_allclose(out.joint_positions(), truth.joint_positions(), atol=1e-9)


def test_rescaled_bones_join_when_trackers_disagree(setup) -> None:
    user, offsets, rig = setup
    truth = limb_pose(user, RNG)
    data = tracker_arrays(truth, offsets)
    r = TRACKER_ROLES.index("hand_l")
    data.poses[:, r, :3, 3] += [0.02, -0.01, 0.015]  # the hand tracker slid on the wrist
    pose = reconstruct(rig, data).pose
    topo = user.body.topology
    ua, fa, hand = (topo.bone_index[b] for b in ("upperarm_l", "forearm_l", "hand_l"))
    np.testing.assert_allclose(pose.tails()[:, ua], pose.heads()[:, fa], atol=1e-12)
    np.testing.assert_allclose(pose.tails()[:, fa], pose.heads()[:, hand], atol=1e-12)
    # the effector follows its own tracker only
    np.testing.assert_allclose(pose.heads()[:, hand], truth.heads()[:, hand]
                               + [0.02, -0.01, 0.015], atol=1e-12)


def test_a_uniformly_bent_spine_comes_back(setup) -> None:
    # the true spine: every vertebra turned by the same rotation (forward, sideways and a
    # twist), as a performer bending over; reconstruction finds it from the HMD and shoulders
    user, offsets, rig = setup
    topo = user.body.topology
    rest = user.body.skeleton.rest_frames
    n = len(topo.bones)
    bend = np.array([0.6, -0.2, 0.25])
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (1, n, 1))
    spine = [topo.bone_index[b] for b in topo.spine_bone_names]
    for i in spine:
        local = tf.axis_angle_matrix(rest[i, :3, :3].T @ bend, np.linalg.norm(bend) / len(spine))
        quats[0, i] = tf.quat_wxyz_from_matrix(local)
    truth = world_from_local(user.body.skeleton, quats, rest[0, :3, 3][None])
    out = reconstruct(rig, tracker_arrays(truth, offsets))
    np.testing.assert_allclose(out.spine_bend[0], bend, atol=1e-5)
    np.testing.assert_allclose(out.pose.frames[0, spine], truth.frames[0, spine], atol=1e-5)
    # and the spine joins the skull base exactly
    np.testing.assert_allclose(out.pose.tails()[0, spine[-1]],
                               truth.bone_frame("head")[0, :3, 3], atol=1e-12)


def test_a_spine_that_cannot_reach_is_rescaled_to_join(setup) -> None:
    user, offsets, rig = setup
    rest = rest_pose(user.body.skeleton)
    frames = rest.frames.copy()
    ih = user.body.topology.bone_index["head"]
    frames[ih, :3, 3] += [0.0, 0.0, 0.05]  # the HMD 5 cm higher than the spine reaches
    lifted = BodyPose(rest.topology, frames[None], rest.lengths[None])
    pose = reconstruct(rig, tracker_arrays(lifted, offsets)).pose
    spine = [user.body.topology.bone_index[b] for b in user.body.topology.spine_bone_names]
    np.testing.assert_allclose(pose.tails()[0, spine[-1]], frames[ih, :3, 3], atol=1e-9)
    np.testing.assert_allclose(pose.tails()[0, spine[:-1]], pose.heads()[0, spine[1:]],
                               atol=1e-12)
    assert pose.lengths[0, spine].sum() > rest.lengths[spine].sum() + 0.04


def test_missing_and_nan_trackers_are_held_with_a_warning(setup, caplog) -> None:
    user, offsets, rig = setup
    truth = limb_pose(user, RNG, frames=10)
    data = tracker_arrays(truth, offsets)
    hand = TRACKER_ROLES.index("hand_l")
    foot = TRACKER_ROLES.index("foot_r")
    data.pose_valid[5:8, hand] = False
    data.poses[3, foot, 0, 0] = np.nan
    state = HoldState.empty()
    with caplog.at_level(logging.WARNING):
        out = reconstruct(rig, data, state).pose
        # the first loss is said at once, the second folded into the window's count (a
        # warning too), said when the window closes: here, the end of the take
        state.events.flush()
    assert np.all(np.isfinite(out.frames))
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "hand_l" in messages and "foot_r" in messages
    assert len(caplog.records) == 2
    # held: the hand keeps its frame-4 tracker pose while lost
    clean = reconstruct(rig, tracker_arrays(truth, offsets)).pose
    ih = user.body.topology.bone_index["hand_l"]
    for k in (5, 6, 7):
        np.testing.assert_allclose(out.frames[k, ih, :3, :3], clean.frames[4, ih, :3, :3],
                                   atol=1e-12)
    np.testing.assert_allclose(out.frames[8:], clean.frames[8:], atol=1e-12)


def test_a_role_never_seen_is_placed_from_the_rest_pose(setup) -> None:
    user, offsets, rig = setup
    truth = limb_pose(user, RNG, frames=3)
    data = tracker_arrays(truth, offsets)
    data.pose_valid[:, TRACKER_ROLES.index("upperarm_r")] = False
    out = reconstruct(rig, data).pose
    assert np.all(np.isfinite(out.frames)) and np.all(out.lengths > 0)


def test_usable_poses_refuses_non_rigid_matrices() -> None:
    poses = np.broadcast_to(np.eye(4), (1, 4, 4, 4)).copy()
    poses[0, 1, 0, 1] = 0.5  # sheared
    poses[0, 2, 3, 0] = 1.0  # bad last row
    poses[0, 3, 2, 2] = np.inf
    np.testing.assert_array_equal(usable_poses(poses, np.ones((1, 4), dtype=bool)),
                                  [[True, False, False, False]])


def test_frame_by_frame_equals_the_whole_batch(setup) -> None:
    user, offsets, rig = setup
    truth = limb_pose(user, RNG, frames=8, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    data.pose_valid[2:5, TRACKER_ROLES.index("thigh_l")] = False
    data.marker_valid[3:6, 2] = False
    batch = reconstruct(rig, data).pose
    state = HoldState.empty()
    for k in range(8):
        piece = TrackerArrays(data.times[k:k + 1], data.poses[k:k + 1],
                              data.pose_valid[k:k + 1], data.markers[k:k + 1],
                              data.marker_valid[k:k + 1], data.curls[k:k + 1])
        one = reconstruct(rig, piece, state).pose
        np.testing.assert_allclose(one.frames[0], batch.frames[k], atol=1e-12)
