"""The reconstruction's kernels (the production code) against the numpy reference in
tests/core/reference: the same poses, bends and hold state to 1e-9 on seeded inputs, one frame
and whole takes in chunks, with the optional trackers worn or not, joints left uncalibrated,
roles never seen, broken poses, lost markers and curls held and fading over frames."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from selfcontact_retarget.core import compiled as compiled_kernels
from selfcontact_retarget.core.formats.frame import STANDARD_ROLES, TRACKER_ROLES
from selfcontact_retarget.core.formats.profiles import UserProfile
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.kernels import reconstruction as reconstruction_kernels
from selfcontact_retarget.core.retarget import reconstruction
from selfcontact_retarget.core.retarget.reconstruction import (
    HoldState,
    TrackerArrays,
    UserRig,
    join_spine,
    reconstruct,
    usable_poses,
)
from tests.core.reference import reconstruction as reference
from tests.core.test_ik_kernels import rotations, spine_case
from tests.core.test_reconstruction import limb_pose
from tests.core.test_reconstruction_fade import calibrated, messy_take
from tests.core.test_solver_fixtures import performer, tracker_arrays

TOL = 1e-9
STATE_FIELDS = ("poses", "has_pose", "markers_local", "has_marker", "marker_times", "curls")


def piece(data: TrackerArrays, a: int, b: int) -> TrackerArrays:
    return TrackerArrays(data.times[a:b], data.poses[a:b], data.pose_valid[a:b],
                         data.markers[a:b], data.marker_valid[a:b], data.curls[a:b])


def chunked(rig: UserRig, data: TrackerArrays, size: int, compiled: bool
            ) -> tuple[list[reconstruction.UserPose], HoldState]:
    """``data`` reconstructed ``size`` frames a call, one hold state throughout, by the kernels
    (``compiled``) or the reference."""
    function = reconstruct if compiled else reference.reconstruct
    state = HoldState.empty()
    out = [function(rig, piece(data, k, min(len(data), k + size)), state)
           for k in range(0, len(data), size)]
    return out, state


def assert_paths_agree(rig: UserRig, data: TrackerArrays, sizes: tuple[int, ...],
                       tol: float = TOL) -> None:
    """Both paths, chunk by chunk, to ``tol``: the poses, lengths, bends and the state left
    behind."""
    for size in sizes:
        compiled, compiled_state = chunked(rig, data, size, True)
        numpy, numpy_state = chunked(rig, data, size, False)
        for a, b in zip(compiled, numpy, strict=True):
            assert a.pose.frames.shape == b.pose.frames.shape
            np.testing.assert_allclose(a.pose.frames, b.pose.frames, rtol=0, atol=tol)
            np.testing.assert_allclose(a.pose.lengths, b.pose.lengths, rtol=0, atol=tol)
            np.testing.assert_allclose(a.spine_bend, b.spine_bend, rtol=0, atol=tol)
        for name in STATE_FIELDS:
            np.testing.assert_allclose(getattr(compiled_state, name),
                                       getattr(numpy_state, name), rtol=0, atol=tol)
        assert compiled_state.reported == numpy_state.reported


def messy(user: UserProfile, offsets: dict) -> TrackerArrays:
    """``messy_take`` with curls short of a fist: a fist curls the glove's tip estimate behind
    the finger's base, where the target's yaw is atan2 of a rounding residue (see
    test_ik_kernels' messy take), so the last bit decides it on either path alike."""
    data = messy_take(user, offsets)
    data.curls[:] = np.minimum(data.curls, 0.6)
    return data


@pytest.fixture(scope="module")
def users() -> dict[str, tuple[UserProfile, dict]]:
    standard = performer(np.random.default_rng(5))
    every = performer(np.random.default_rng(6), roles=TRACKER_ROLES)
    return {"standard": standard, "every": every}


@pytest.mark.parametrize("roles", ["standard", "every"])
def test_a_moving_performer_matches(users, roles) -> None:
    user, offsets = users[roles]
    rig = UserRig.build(user)
    truth = limb_pose(user, np.random.default_rng(11), frames=12, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    # the compiled pose is the true one where the tracker model is exact
    pose = reconstruct(rig, data).pose
    np.testing.assert_allclose(pose.frames, truth.frames, atol=1e-6)
    # trackers slid off their calibrated places: bones rescaled to join, the spine bent
    slid = data.poses[..., :3, 3]
    slid += np.random.default_rng(12).normal(scale=0.02, size=slid.shape)
    assert_paths_agree(rig, data, (1, 5, 12))


@pytest.mark.parametrize("roles", ["standard", "every"])
def test_messy_input_matches(users, roles) -> None:
    user, offsets = users[roles]
    rig = UserRig.build(calibrated(user, skip=("ring_r",)))
    data = messy(user, offsets)
    r = TRACKER_ROLES.index
    data.pose_valid[:, r("thigh_l")] = False  # never seen: placed from the rest pose
    data.poses[6, r("foot_r")] = np.nan  # valid, but not finite
    data.poses[7, r("hand_l"), :3, :3] *= 1.1  # valid, but not a rotation
    data.poses[8, r("shin_r"), 3, 0] = 0.5  # valid, but not rigid (where worn)
    data.markers[14, 2] = np.inf
    data.curls[3, :] = np.inf
    assert_paths_agree(rig, data, (1, 3, len(data)))


def test_a_held_root_and_head_match(users) -> None:
    # The root held still (and the head, once) while the body turns on: the skull base is far
    # from any bent spine's reach, where the bend's Gauss-Newton amplifies the last bits (as
    # test_ik_kernels' spine bend where no bend fits), into the bend and the spine's bones:
    # to 1e-7 here.
    user, offsets = users["standard"]
    rig = UserRig.build(calibrated(user))
    data = messy(user, offsets)
    data.pose_valid[2:5, TRACKER_ROLES.index("root")] = False
    data.poses[8, TRACKER_ROLES.index("hmd"), 3, 0] = 0.5  # valid, but not rigid
    assert np.linalg.norm(reference.reconstruct(rig, data).spine_bend, axis=-1).max() > 0.5
    assert_paths_agree(rig, data, (1, len(data)), tol=1e-7)


def test_roles_never_seen_take_the_rest_pose_alike(users) -> None:
    user, offsets = users["every"]
    rig = UserRig.build(user)
    truth = limb_pose(user, np.random.default_rng(16), frames=5, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    data.pose_valid[:, [TRACKER_ROLES.index(x) for x in ("root", "hand_l", "forearm_r")]] = False
    # (the root's rest placement leaves the skull base out of the spine's reach: see above)
    assert_paths_agree(rig, data, (1, 5), tol=1e-7)


def test_uncalibrated_joints_fall_back_alike(users) -> None:
    user, offsets = users["every"]
    drop = {"hip_l", "skull_base", "shoulder_r", "elbow_l", "knee_r", "wrist_r", "ankle_l"}
    mounts = tuple(dataclasses.replace(m, joints={j: p for j, p in m.joints.items()
                                                  if j not in drop})
                   for m in user.trackers)
    # the left forearm tracker sees no elbow: the elbow is the upper arm's estimate alone
    mounts = tuple(dataclasses.replace(m, joints={}) if m.role == "forearm_l" else m
                   for m in mounts)
    rig = UserRig.build(dataclasses.replace(user, trackers=mounts))
    assert rig.kernel_layout.trunk_joints.min() == -1  # some trunk joints not calibrated
    truth = limb_pose(user, np.random.default_rng(13), frames=6, finger_flex=True)
    assert_paths_agree(rig, tracker_arrays(truth, offsets), (1, 6))


def test_a_bone_of_coincident_joints_matches() -> None:
    # head == tail: the rest length kept, the axis along the hint's normal
    rng = np.random.default_rng(3)
    head = rng.normal(size=(1, 1, 3))
    hint = tf.normalized(rng.normal(size=(1, 1, 3)))
    rot_n, org_n, len_n = np.zeros((1, 4, 3, 3)), np.zeros((1, 4, 3)), np.full((1, 4), 0.3)
    reference._place(rot_n, org_n, len_n, np.array([2]), head, head.copy(), hint)
    frame, lengths = np.eye(4), np.full(4, 0.3)
    reconstruction_kernels._place(frame, lengths, 2, head[0, 0], head[0, 0].copy(),
                                  hint[0, 0], np.empty(3), np.empty(3))
    np.testing.assert_allclose(frame[:3, :3], rot_n[0, 2], rtol=0, atol=TOL)
    np.testing.assert_allclose(frame[:3, 3], org_n[0, 2], rtol=0, atol=TOL)
    assert lengths[2] == len_n[0, 2] == 0.3


def test_held_state_carries_over_alike(users) -> None:
    # a state left by one path continues on the other: the arrays mean the same
    user, offsets = users["standard"]
    rig = UserRig.build(calibrated(user))
    data = messy(user, offsets)
    state = HoldState.empty()
    reference.reconstruct(rig, piece(data, 0, 10), state)
    twin = dataclasses.replace(state, **{n: getattr(state, n).copy() for n in STATE_FIELDS},
                               reported=set(state.reported))
    numpy = reference.reconstruct(rig, piece(data, 10, len(data)), state)
    compiled = reconstruct(rig, piece(data, 10, len(data)), twin)
    np.testing.assert_allclose(compiled.pose.frames, numpy.pose.frames, rtol=0, atol=TOL)


def test_read_only_and_strided_input_is_taken_as_is(users) -> None:
    user, offsets = users["standard"]
    rig = UserRig.build(user)
    truth = limb_pose(user, np.random.default_rng(14), frames=8, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    plain = reconstruct(rig, data).pose
    every_other = TrackerArrays(*(np.repeat(a, 2, axis=0)[::2] for a in (
        data.times, data.poses, data.pose_valid, data.markers, data.marker_valid, data.curls)))
    for a in (every_other.poses, every_other.markers):
        a.flags.writeable = False
    assert not every_other.poses.flags.c_contiguous
    np.testing.assert_array_equal(reconstruct(rig, every_other).pose.frames, plain.frames)


def test_losses_are_reported_once_alike(users, caplog) -> None:
    user, offsets = users["standard"]
    rig = UserRig.build(user)
    truth = limb_pose(user, np.random.default_rng(15), frames=6)
    data = tracker_arrays(truth, offsets)
    data.pose_valid[2:4, TRACKER_ROLES.index("foot_l")] = False
    messages = []
    for compiled in (True, False):
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="selfcontact_retarget"):
            _, state = chunked(rig, data, 1, compiled)
            state.events.flush()  # the take ends: its folded events counted
        messages.append([r.getMessage() for r in caplog.records])
    # lost, then its return folded into the count when the window closes
    assert messages[0] == messages[1] and len(messages[0]) == 2
    assert "foot_l" in messages[0][0] and "back 1: foot_l" in messages[0][1]


def test_the_layout_names_every_standard_role(users) -> None:
    user, _ = users["standard"]
    roles = UserRig.build(user).kernel_layout.roles
    assert {TRACKER_ROLES[r] for r in roles} <= set(STANDARD_ROLES)


def test_usable_poses_match() -> None:
    rng = np.random.default_rng(18)
    poses = tf.rigid_from_rotation_translation(rotations(rng, 4, 6), rng.normal(size=(4, 6, 3)))
    poses[0, 1, 2, 3] = np.nan
    poses[1, 2, 0, 0] = np.inf
    poses[1, 3, 3, 1] = 1e-6                   # a bottom row that is not 0 0 0 1
    poses[2, 0, :3, :3] *= 1.01                # a scaled rotation
    poses[2, 1, :3, 0] *= -1.0                 # a reflection
    poses[3, 2, :3, :3] += 1e-5                # orthonormal within 1e-3: usable
    valid = rng.uniform(size=(4, 6)) > 0.2
    compiled = usable_poses(poses, valid)
    np.testing.assert_array_equal(compiled, reference.usable_poses(poses, valid))
    assert compiled.shape == (4, 6) and compiled[3, 2] == valid[3, 2] and not compiled[2, 1]


@pytest.mark.parametrize("frames", [1, 9])
def test_joined_spine_matches(frames: int) -> None:
    from selfcontact_retarget.core.retarget import ik

    rng = np.random.default_rng(16)
    rest, lengths, delta, root, bend = spine_case(rng, frames)
    per_frame = np.broadcast_to(lengths, (frames, len(lengths))) * rng.uniform(0.9, 1.1)
    world, joints = ik.bent_spine(delta, root, rest, per_frame, bend)
    end = joints[:, -1] + rng.normal(scale=0.05, size=(frames, 3))
    end[0] = joints[0, 0] - (joints[0, -1] - joints[0, 0])  # straight back: a half turn
    for a, b in zip(join_spine(world, joints, end), reference.join_spine(world, joints, end),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=TOL)


def test_the_fade_weight_matches() -> None:
    elapsed = np.array([[0.0, 0.01, 0.25, 1.0], [1e6, -0.1, np.nan, np.inf]])
    np.testing.assert_allclose(reconstruction.marker_fade_weight(elapsed),
                               reference.marker_fade_weight(elapsed), rtol=0, atol=1e-15)


@pytest.mark.skipif(not compiled_kernels.AVAILABLE, reason="numba is not installed")
def test_the_kernels_run_as_plain_python_alike(users) -> None:
    """As where numba is not installed: the same kernels, run as Python, give the same poses and
    hold state."""
    user, offsets = users["standard"]
    rig = UserRig.build(calibrated(user))
    data = piece(messy(user, offsets), 8, 12)
    want, want_state = chunked(rig, data, 2, True)
    compiled_kernels.use_kernels(False)
    try:
        got, got_state = chunked(rig, data, 2, True)
    finally:
        compiled_kernels.use_kernels(True)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a.pose.frames, b.pose.frames, rtol=0, atol=TOL)
        np.testing.assert_allclose(a.spine_bend, b.spine_bend, rtol=0, atol=TOL)
    for name in STATE_FIELDS:
        np.testing.assert_allclose(getattr(got_state, name), getattr(want_state, name),
                                   rtol=0, atol=TOL)
