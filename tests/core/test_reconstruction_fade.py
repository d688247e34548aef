"""Lost fingertip markers: held in the hand frame, fading to the glove's curl estimate."""

import copy
import dataclasses

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import (
    FINGER_CHANNELS,
    FINGERTIP_MARKERS,
    TRACKER_ROLES,
    MarkerPoint,
    RigidPose,
    TrackerFrame,
)
from selfcontact_retarget.core.formats.profiles import CurlCalibration, UserProfile
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.retarget.reconstruction import (
    MARKER_FADE_TIME,
    HoldState,
    TrackerArrays,
    UserRig,
    marker_fade_weight,
    reconstruct,
)
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from tests.core.reference import reconstruction as reference
from tests.core.test_reconstruction import limb_pose
from tests.core.test_solver_fixtures import avatar, performer, tracker_arrays

TAU = MARKER_FADE_TIME
LAST_SEEN = 9  # the frame each lost marker was last seen in
# seconds after the last sighting of the lost frames: one frame, one, two, five and 20 time
# constants (exp(-20) ~ 2e-9: the curl estimate to far better than 1e-6)
ELAPSED = np.array([0.01, TAU, 2 * TAU, 5 * TAU, 20 * TAU])
LOST = (2, 7)  # middle_l, middle_r
READING = 0.5  # half-way between open and fist: 0.7 rad, unlike the markers' flexion


def calibrated(user: UserProfile, skip: tuple[str, ...] = ()) -> UserProfile:
    """``user`` with every glove channel (but ``skip``) calibrated: open 0, fist 1, 1.4 rad."""
    return dataclasses.replace(user, curls=tuple(CurlCalibration(c, 0.0, 1.0, 1.4)
                                                 for c in FINGER_CHANNELS if c not in skip))


@pytest.fixture(scope="module")
def users() -> tuple[UserProfile, UserProfile, dict]:
    user, offsets = performer(np.random.default_rng(5))
    return user, calibrated(user), offsets


def still_take(user: UserProfile, offsets: dict) -> TrackerArrays:
    """One flexed pose held still: frames 0..9 at 100 Hz with every marker seen, then the
    markers :data:`LOST` lost at :data:`ELAPSED` after frame 9, then seen again; every glove
    channel reads :data:`READING` throughout."""
    one = limb_pose(user, np.random.default_rng(9), frames=1, finger_flex=True)
    times = np.concatenate([np.arange(LAST_SEEN + 1) / 100.0,
                            LAST_SEEN / 100.0 + ELAPSED, [LAST_SEEN / 100.0 + 21 * TAU]])
    f = len(times)
    truth = BodyPose(one.topology, np.repeat(one.frames, f, axis=0),
                     np.repeat(one.lengths, f, axis=0))
    data = tracker_arrays(truth, offsets, times=times)
    data.marker_valid[LAST_SEEN + 1:-1, list(LOST)] = False
    data.curls[:] = READING
    return data


def targets_of(monkeypatch, rig: UserRig, data: TrackerArrays,
               state: HoldState | None = None) -> tuple[np.ndarray, BodyPose]:
    """The fingertip targets (F, 10, 3) the reconstruction solves the fingers onto, and the
    pose, from the numpy reference (whose steps can be watched); the kernels' pose (from the
    same state) is checked to be the same."""
    seen: list[np.ndarray] = []
    solve = reference.solve_fingers

    def spy(chains, metacarpals, bases, targets):
        seen.append(targets.copy())
        return solve(chains, metacarpals, bases, targets)

    twin_state = copy.deepcopy(state)
    monkeypatch.setattr(reference, "solve_fingers", spy)
    try:
        pose = reference.reconstruct(rig, data, state).pose
    finally:
        monkeypatch.setattr(reference, "solve_fingers", solve)
    twin = reconstruct(rig, data, twin_state).pose
    np.testing.assert_allclose(twin.frames, pose.frames, rtol=0, atol=1e-9)
    np.testing.assert_allclose(twin.lengths, pose.lengths, rtol=0, atol=1e-9)
    return np.concatenate(seen), pose


def phalanges(user: UserProfile, fingers: tuple[int, ...]) -> list[int]:
    topo = user.body.topology
    return [topo.bone_index[m.replace("_tip_", f"_{seg}_")]
            for m in (FINGERTIP_MARKERS[k] for k in fingers) for seg in ("01", "02", "03")]


def test_fade_weight_follows_the_formula() -> None:
    elapsed = np.array([0.0, 0.01, TAU, 4 * TAU, 1e6, -0.1, np.nan, np.inf])
    w = marker_fade_weight(elapsed)
    np.testing.assert_allclose(w[:5], 1.0 - np.exp(-elapsed[:5] / TAU), rtol=1e-12, atol=0)
    assert w[0] == 0.0 and w[4] == 1.0
    np.testing.assert_allclose(w[2], 1.0 - np.exp(-1.0), rtol=1e-12)
    # time running backwards or a bad clock: the held position stays
    np.testing.assert_array_equal(w[5:], 0.0)


def test_a_lost_marker_fades_to_the_curl_estimate(users, monkeypatch) -> None:
    user, user_c, offsets = users
    rig = UserRig.build(user_c)
    data = still_take(user, offsets)
    targets, pose = targets_of(monkeypatch, rig, data)
    # the curl estimate: the same take with no marker ever seen
    no_markers = dataclasses.replace(data, marker_valid=np.zeros_like(data.marker_valid))
    curl_targets, curl_pose = targets_of(monkeypatch, rig, no_markers)
    lost = list(LOST)
    held = data.markers[LAST_SEEN, lost]
    curl = curl_targets[LAST_SEEN + 1, lost]
    assert np.all(np.linalg.norm(curl - held, axis=-1) > 0.005)  # a fade worth testing
    for k, elapsed in enumerate(ELAPSED):
        w = 1.0 - np.exp(-elapsed / TAU)
        np.testing.assert_allclose(targets[LAST_SEEN + 1 + k, lost], held + w * (curl - held),
                                   atol=1e-9)
    # partway at one time constant: 1 - 1/e of the way
    np.testing.assert_allclose(targets[LAST_SEEN + 2, lost],
                               held + (1.0 - np.exp(-1.0)) * (curl - held), atol=1e-9)
    # after 20 time constants the target is the curl estimate, and so is the finger
    np.testing.assert_allclose(targets[-2, lost], curl, atol=1e-6)
    bones = phalanges(user, LOST)
    np.testing.assert_allclose(pose.frames[-2][bones], curl_pose.frames[-2][bones], atol=1e-6)
    # the fingers whose markers are seen stay on their markers throughout
    others = [k for k in range(10) if k not in LOST]
    np.testing.assert_allclose(targets[:, others], data.markers[:, others], atol=1e-12)


def test_a_returning_marker_is_used_at_once(users, monkeypatch) -> None:
    user, user_c, offsets = users
    rig = UserRig.build(user_c)
    data = still_take(user, offsets)
    targets, pose = targets_of(monkeypatch, rig, data)
    # the last frame sees the markers again after 21 time constants on the curl estimate
    # (to round-off: the markers pass through the hand frame), not faded back in
    np.testing.assert_allclose(targets[-1], data.markers[-1], atol=1e-12)
    lost = list(LOST)
    assert np.all(np.linalg.norm(targets[-2, lost] - data.markers[-1, lost], axis=-1) > 0.005)
    # and the finger is back where the markers had it before they were lost
    bones = phalanges(user, LOST)
    np.testing.assert_allclose(pose.frames[-1][bones], pose.frames[0][bones], atol=1e-12)


@pytest.mark.parametrize("why", ["uncalibrated", "no_reading"])
def test_without_a_curl_the_held_position_stays(users, monkeypatch, why) -> None:
    user, user_c, offsets = users
    data = still_take(user, offsets)
    if why == "uncalibrated":
        lost_channels = tuple(FINGER_CHANNELS[k] for k in LOST)
        rig = UserRig.build(calibrated(user, skip=lost_channels))
    else:
        rig = UserRig.build(user_c)
        data.curls[:, list(LOST)] = np.nan
    targets, _ = targets_of(monkeypatch, rig, data)
    lost = list(LOST)
    for k in range(len(ELAPSED)):
        np.testing.assert_allclose(targets[LAST_SEEN + 1 + k, lost],
                                   data.markers[LAST_SEEN, lost], atol=1e-12)


def test_the_held_position_moves_with_the_hand_while_fading(users, monkeypatch) -> None:
    # the hand turns while the marker is lost: the held target is in the hand frame
    user, user_c, offsets = users
    rig = UserRig.build(user_c)
    truth = limb_pose(user, np.random.default_rng(4), frames=6, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    data.marker_valid[1:, 2] = False
    targets, _ = targets_of(monkeypatch, rig, data)  # no curls: held exactly
    hand = truth.bone_frame("hand_l")
    local = np.linalg.solve(hand[0], np.append(data.markers[0, 2], 1.0))
    np.testing.assert_allclose(targets[1:, 2], (hand[1:] @ local)[:, :3], atol=1e-9)


def messy_take(user: UserProfile, offsets: dict, frames: int = 24) -> TrackerArrays:
    """A moving performer with markers lost over different spans (some for good, some coming
    back), glove curls that move, drop out and read NaN, and a NaN marker seen as valid."""
    rng = np.random.default_rng(17)
    truth = limb_pose(user, rng, frames=frames, finger_flex=True)
    times = np.cumsum(rng.uniform(0.02, 0.12, size=frames))
    data = tracker_arrays(truth, offsets, times=times)
    data.marker_valid[3:11, 1] = False
    data.marker_valid[5:, 4] = False
    data.marker_valid[0:7, 6] = False
    data.marker_valid[2:4, 9] = False
    data.marker_valid[8:20, 9] = False
    data.markers[12, 3] = np.nan
    data.curls[:] = rng.uniform(-0.2, 1.2, size=data.curls.shape)
    data.curls[4:9, 4] = np.nan
    data.curls[:6, 1] = np.nan
    data.curls[:, 6] = np.nan
    data.pose_valid[10:13, TRACKER_ROLES.index("hand_r")] = False
    return data


def test_never_nan(users) -> None:
    user, _, offsets = users
    rig = UserRig.build(calibrated(user, skip=("ring_r",)))
    data = messy_take(user, offsets)
    data.curls[7, :] = np.inf
    data.markers[15, :, 0] = np.inf
    out = reconstruct(rig, data).pose
    assert np.all(np.isfinite(out.frames)) and np.all(np.isfinite(out.lengths))


def test_live_frames_and_chunks_equal_the_batch(users) -> None:
    user, _, offsets = users
    rig = UserRig.build(calibrated(user, skip=("ring_r",)))
    data = messy_take(user, offsets)
    batch = reconstruct(rig, data).pose
    for size in (1, 5):
        state = HoldState.empty()
        for k in range(0, len(data), size):
            end = min(len(data), k + size)
            piece = TrackerArrays(data.times[k:end], data.poses[k:end],
                                  data.pose_valid[k:end], data.markers[k:end],
                                  data.marker_valid[k:end], data.curls[k:end])
            out = reconstruct(rig, piece, state).pose
            np.testing.assert_allclose(out.frames, batch.frames[k:end], atol=1e-12)


def test_live_steps_equal_the_batch_solve_with_curls(users) -> None:
    user, _, offsets = users
    user_c = calibrated(user, skip=("ring_r",))
    data = messy_take(user, offsets)
    batch = RetargetSolver(user_c, avatar(1.3, vertebrae=4, clavicle=3), chunk=5).solve(data)
    live = RetargetSolver(user_c, avatar(1.3, vertebrae=4, clavicle=3))
    for k in range(len(data)):
        frame = TrackerFrame(
            data.times[k],
            {role: RigidPose(data.poses[k, r], bool(data.pose_valid[k, r]))
             for r, role in enumerate(TRACKER_ROLES) if role in offsets},
            {m: MarkerPoint(data.markers[k, i], bool(data.marker_valid[k, i]))
             for i, m in enumerate(FINGERTIP_MARKERS)},
            {c: float(data.curls[k, i]) for i, c in enumerate(FINGER_CHANNELS)
             if np.isfinite(data.curls[k, i])})
        quats, root = live.step(frame)
        np.testing.assert_allclose(quats, batch.local_quats[k], atol=1e-9)
        np.testing.assert_allclose(root, batch.root[k], atol=1e-9)
    assert np.all(np.isfinite(batch.local_quats))


def test_a_glove_curl_swept_to_a_fist_turns_the_fingers_smoothly(users) -> None:
    """Glove curls alone, open to a full fist (1.4 rad at every joint, the base included) in
    100 steps. Past about half the curl the tip estimate passes under the finger's base and
    behind it, where the tip's yaw was read from the whole circle: it flipped to either
    +-15 degree cap, and the pitch folded back, twisting every finger by up to 180 degrees
    between two steps. Now every phalanx turns by at most 4 degrees a step (each joint
    flexes 0.8 degrees a step), the four fingers' yaw (their hinge's turn about the palm
    normal) stays 0, and the open hand is the rest pose."""
    user, user_c, offsets = users
    rig = UserRig.build(user_c)
    one = limb_pose(user, np.random.default_rng(9), frames=1)
    steps = 101
    truth = BodyPose(one.topology, np.repeat(one.frames, steps, axis=0),
                     np.repeat(one.lengths, steps, axis=0))
    data = tracker_arrays(truth, offsets, times=np.arange(steps) / 100.0)
    data.marker_valid[:] = False
    data.curls[:] = np.linspace(0.0, 1.0, steps)[:, None]
    frames = reconstruct(rig, data).pose.frames
    fingers = rig.stacked_fingers
    meta = frames[:, fingers.metacarpals, :3, :3]  # (S, 10, 3, 3)
    phalanx = frames[:, fingers.phalanges, :3, :3]  # (S, 10, 3, 3, 3)
    assert np.all(np.isfinite(phalanx))
    turn = np.swapaxes(phalanx[:-1], -1, -2) @ phalanx[1:]
    cos = (np.trace(turn, axis1=-2, axis2=-1) - 1.0) / 2.0
    assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max() < 4.0
    # the first phalanx in its rest frame (the measurement frame of the four fingers)
    local = np.swapaxes(meta @ fingers.chains.measure, -1, -2) @ phalanx[:, :, 0]
    hinge = local[..., :, 0]
    yaw = np.arctan2(-hinge[..., 2], hinge[..., 0])
    four = [k for k in range(10) if k not in (0, 5)]  # the thumbs yaw as they curl
    np.testing.assert_allclose(yaw[:, four], 0.0, atol=1e-9)
    rest = fingers.chains.rest_local[:, 0]
    np.testing.assert_allclose(np.swapaxes(meta[0], -1, -2) @ phalanx[0, :, 0], rest,
                               atol=1e-9)
