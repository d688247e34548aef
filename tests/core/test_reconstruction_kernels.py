"""The compiled reconstruction (and local rotations, quaternions) against the numpy code it
mirrors: the same poses, bends and hold state to 1e-9 on seeded inputs, one frame and whole
takes in chunks, with the optional trackers worn or not, joints left uncalibrated, roles
never seen, broken poses, lost markers and curls held and fading over frames."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import STANDARD_ROLES, TRACKER_ROLES
from selfcontact_retarget.core.formats.profiles import UserProfile
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.kernels import ik as ik_kernels
from selfcontact_retarget.core.kernels import pose as pose_kernels
from selfcontact_retarget.core.kernels import reconstruction as reconstruction_kernels
from selfcontact_retarget.core.model.pose import BodyPose, local_from_world
from selfcontact_retarget.core.retarget import reconstruction
from selfcontact_retarget.core.retarget.reconstruction import (
    HoldState,
    TrackerArrays,
    UserRig,
    reconstruct,
)
from tests.core.test_reconstruction import limb_pose
from tests.core.test_reconstruction_fade import calibrated, messy_take
from tests.core.test_solver_fixtures import performer, tracker_arrays

pytestmark = pytest.mark.skipif(not ik_kernels.AVAILABLE, reason="numba is not installed")

TOL = 1e-9
STATE_FIELDS = ("poses", "has_pose", "markers_local", "has_marker", "marker_times", "curls")


@pytest.fixture(autouse=True)
def _restore_switch() -> Iterator[None]:
    before = ik_kernels.compiled()
    yield
    ik_kernels.use_compiled(before)


def piece(data: TrackerArrays, a: int, b: int) -> TrackerArrays:
    return TrackerArrays(data.times[a:b], data.poses[a:b], data.pose_valid[a:b],
                         data.markers[a:b], data.marker_valid[a:b], data.curls[a:b])


def chunked(rig: UserRig, data: TrackerArrays, size: int, compiled: bool
            ) -> tuple[list[reconstruction.UserPose], HoldState]:
    """``data`` reconstructed ``size`` frames a call, one hold state throughout."""
    ik_kernels.use_compiled(compiled)
    state = HoldState.empty()
    out = [reconstruct(rig, piece(data, k, min(len(data), k + size)), state)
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
    ik_kernels.use_compiled(True)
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
    ik_kernels.use_compiled(False)
    assert np.linalg.norm(reconstruct(rig, data).spine_bend, axis=-1).max() > 0.5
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
    reconstruction._place(rot_n, org_n, len_n, np.array([2]), head, head.copy(), hint)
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
    ik_kernels.use_compiled(False)
    state = HoldState.empty()
    reconstruct(rig, piece(data, 0, 10), state)
    twin = dataclasses.replace(state, **{n: getattr(state, n).copy() for n in STATE_FIELDS},
                               reported=set(state.reported))
    numpy = reconstruct(rig, piece(data, 10, len(data)), state)
    ik_kernels.use_compiled(True)
    compiled = reconstruct(rig, piece(data, 10, len(data)), twin)
    np.testing.assert_allclose(compiled.pose.frames, numpy.pose.frames, rtol=0, atol=TOL)


def test_read_only_and_strided_input_is_taken_as_is(users) -> None:
    user, offsets = users["standard"]
    rig = UserRig.build(user)
    truth = limb_pose(user, np.random.default_rng(14), frames=8, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    ik_kernels.use_compiled(True)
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
            chunked(rig, data, 1, compiled)
        messages.append([r.getMessage() for r in caplog.records])
    assert messages[0] == messages[1] and len(messages[0]) == 2  # lost, then back


def test_the_fade_time_is_the_modules_own() -> None:
    assert reconstruction_kernels.MARKER_FADE_TIME == reconstruction.MARKER_FADE_TIME


def test_the_layout_names_every_standard_role(users) -> None:
    user, _ = users["standard"]
    roles = UserRig.build(user).kernel_layout.roles
    assert {TRACKER_ROLES[r] for r in roles} <= set(STANDARD_ROLES)


# ------------------------------------------------------------- quaternions, local rotations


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
        for compiled in (True, False):
            ik_kernels.use_compiled(compiled)
            with np.errstate(invalid="ignore"):  # the NaN and infinite rows
                out.append(tf.quat_wxyz_from_matrix(rotations))
        assert out[0].shape == out[1].shape == (*shape, 4)
        np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_local_rotations_match(users, batch) -> None:
    user, _ = users["standard"]
    skeleton = user.body.skeleton
    truth = limb_pose(user, np.random.default_rng(22), frames=6, finger_flex=True)
    frames = {(): truth.frames[0], (5,): truth.frames[:5],
              (2, 3): truth.frames.reshape(2, 3, *truth.frames.shape[1:])}[batch]
    pose = BodyPose(truth.topology, frames, np.broadcast_to(skeleton.lengths,
                                                            frames.shape[:-2]))
    out = []
    for compiled in (True, False):
        ik_kernels.use_compiled(compiled)
        out.append(local_from_world(skeleton, pose))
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
