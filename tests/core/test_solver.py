"""RetargetSolver: live equals batch, exact ground truths on related bodies, bad input held."""

import logging

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import (
    FINGERTIP_MARKERS,
    TRACKER_ROLES,
    MarkerPoint,
    RigidPose,
    TrackerFrame,
)
from selfcontact_retarget.core.model.body_model import BodyModel
from selfcontact_retarget.core.retarget.metrics import penetration_depths, source_penetration_depths
from selfcontact_retarget.core.retarget.reconstruction import TrackerArrays
from selfcontact_retarget.core.retarget.solver import SKIN_GIVE, RetargetSolver
from tests.core.test_egocentric import scaled_body
from tests.core.test_reconstruction import limb_pose
from tests.core.test_solver_fixtures import avatar, avatar_profile, performer, tracker_arrays

RNG = np.random.default_rng(21)


@pytest.fixture(scope="module")
def user_and_offsets():
    return performer(np.random.default_rng(8))


def frames_of(data: TrackerArrays) -> list[TrackerFrame]:
    out = []
    for k in range(len(data)):
        poses = {role: RigidPose(data.poses[k, r], bool(data.pose_valid[k, r]))
                 for r, role in enumerate(TRACKER_ROLES) if data.pose_valid[k, r]
                 or not np.allclose(data.poses[k, r], np.eye(4))}
        markers = {m: MarkerPoint(data.markers[k, i], bool(data.marker_valid[k, i]))
                   for i, m in enumerate(FINGERTIP_MARKERS)}
        out.append(TrackerFrame(data.times[k], poses, markers))
    return out


def test_live_steps_equal_the_batch_solve(user_and_offsets, caplog) -> None:
    user, offsets = user_and_offsets
    truth = limb_pose(user, RNG, frames=12, finger_flex=True)
    data = tracker_arrays(truth, offsets)
    # bad input mixed in: a lost hand, a NaN foot, a lost marker
    data.pose_valid[3:6, TRACKER_ROLES.index("hand_r")] = False
    data.poses[7, TRACKER_ROLES.index("foot_l"), 1, 1] = np.nan
    data.marker_valid[2:9, 4] = False
    solver = RetargetSolver(user, avatar(1.3, vertebrae=4, clavicle=3), chunk=5)
    with caplog.at_level(logging.WARNING):
        batch = solver.solve(data)
        live = RetargetSolver(user, avatar(1.3, vertebrae=4, clavicle=3))
        steps = [live.step(frame) for frame in frames_of(data)]
    assert "hand_r" in caplog.text and "foot_l" in caplog.text
    for k, (quats, root) in enumerate(steps):
        np.testing.assert_allclose(quats, batch.local_quats[k], atol=1e-9)
        np.testing.assert_allclose(root, batch.root[k], atol=1e-9)
    assert np.all(np.isfinite(batch.local_quats)) and not batch.held.any()


def test_the_performers_own_body_gets_the_performers_pose(user_and_offsets) -> None:
    # elbows and knees bent beyond the softened last 2 % of their reach (ik.soft_reach)
    user, offsets = user_and_offsets
    truth = limb_pose(user, RNG, frames=6, finger_flex=True, min_flex=0.5)
    solver = RetargetSolver(user, avatar_profile(user.body))
    _, details = solver.solve_with_detail(tracker_arrays(truth, offsets))
    d = details[0]
    # where a target of the random pose sinks into the body deeper than skin gives, it is
    # pushed out toward that depth; everywhere else the pose is the performer's own
    sinks = source_penetration_depths(solver.ego, d.user, d.user_targets)
    kept = sinks <= SKIN_GIVE
    assert kept.sum() >= 3
    np.testing.assert_allclose(d.avatar.joint_positions()[kept], d.user.joint_positions()[kept],
                               atol=1e-9)
    np.testing.assert_allclose(d.decoded[kept], d.user_targets[kept], atol=1e-12)
    assert np.all(penetration_depths(solver.ego, d.avatar)[~kept] < sinks[~kept])


def test_a_uniformly_scaled_avatar_gets_the_scaled_pose(user_and_offsets) -> None:
    user, offsets = user_and_offsets
    k = 0.7
    truth = limb_pose(user, RNG, frames=6, finger_flex=True, min_flex=0.5)
    solver = RetargetSolver(user, avatar_profile(scaled_body(user.body, k)))
    _, details = solver.solve_with_detail(tracker_arrays(truth, offsets))
    d = details[0]
    np.testing.assert_allclose(d.avatar.joint_positions(), k * d.user.joint_positions(),
                               atol=1e-9)


def test_bad_input_never_gives_nan_or_raises(user_and_offsets, caplog) -> None:
    user, offsets = user_and_offsets
    body = user.body
    # an avatar with no skull sphere and very short arms (targets out of reach)
    short = scaled_body(body, 0.5)
    no_skull = BodyModel(short.skeleton, short.capsules, (), short.meshes)
    with caplog.at_level(logging.WARNING):
        solver = RetargetSolver(user, avatar_profile(no_skull))
    assert "skull" in caplog.text
    truth = limb_pose(user, RNG, frames=6)
    data = tracker_arrays(truth, offsets)
    data.pose_valid[:, TRACKER_ROLES.index("upperarm_l")] = False  # never seen
    data.poses[2, TRACKER_ROLES.index("root")] = np.nan
    data.markers[4] = np.nan
    out = solver.solve(data)
    assert np.all(np.isfinite(out.local_quats)) and np.all(np.isfinite(out.root))
    np.testing.assert_allclose(np.linalg.norm(out.local_quats, axis=-1), 1.0, atol=1e-9)
    # a frame with nothing in it at all, live
    quats, root = solver.step(TrackerFrame(1.0))
    assert np.all(np.isfinite(quats)) and np.all(np.isfinite(root))


def test_empty_take_and_progress(user_and_offsets) -> None:
    user, offsets = user_and_offsets
    solver = RetargetSolver(user, avatar(1.5), chunk=4)
    truth = limb_pose(user, RNG, frames=10)
    seen = []
    out = solver.solve(tracker_arrays(truth, offsets), progress=lambda d, t: seen.append((d, t)))
    assert seen == [(4, 10), (8, 10), (10, 10)] and out.local_quats.shape[0] == 10
    empty = solver.solve(tracker_arrays(truth, offsets).__class__(
        np.zeros(0), np.zeros((0, 14, 4, 4)), np.zeros((0, 14), bool), np.zeros((0, 10, 3)),
        np.zeros((0, 10), bool), np.zeros((0, 10))))
    assert empty.local_quats.shape == (0, len(solver.bone_names), 4)


def test_a_profile_without_a_standard_mount_is_refused() -> None:
    user, _ = performer(np.random.default_rng(1))
    partial = user.__class__(user.body, user.trackers[1:], user.sacrum_height)
    with pytest.raises(ValueError, match="no tracker mount"):
        RetargetSolver(partial, avatar(1.5))


def test_an_avatar_without_fingers(user_and_offsets) -> None:
    from selfcontact_retarget.core.model.humanoid import Topology
    from tests.core.test_solver_fixtures import hinge_body

    user, offsets = user_and_offsets
    body = hinge_body(Topology(vertebrae=6, clavicle_vertebra=4, fingers=False), 1.5)
    solver = RetargetSolver(user, avatar_profile(body))
    names = [t.name for t in solver.ego.targets]
    assert "hand_end_l" in names and "index_tip_l" not in names
    out = solver.solve(tracker_arrays(limb_pose(user, RNG, frames=4), offsets))
    assert out.local_quats.shape == (4, len(body.topology.bones), 4)
    assert np.all(np.isfinite(out.local_quats))


def test_nearness_filter_is_the_recurrence_in_any_blocks() -> None:
    """The contact nearness filter: batch, blocks of the chunk size and one frame at a time
    all give the one-pole recurrence y_t = a_t y_(t-1) + (1 - a_t) x_t, uneven frame times
    and non-finite input (held as far) included; a step settles as exp(-t / tau)."""
    from selfcontact_retarget.core.retarget.live_state import LiveState
    from selfcontact_retarget.core.retarget.nearness import (
        NEARNESS_FAR,
        NEARNESS_SMOOTHING,
        nearness,
    )

    def smoothed_nearness(near: np.ndarray, times: np.ndarray, state: LiveState) -> np.ndarray:
        # each target's one element it may touch, at the distance ``near``
        return nearness(np.ones((near.shape[1], 1), dtype=bool), near[..., None], times, state)

    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.005, 0.02, 150))
    near = rng.uniform(0.0, 0.05, (150, 4))
    near[40, 1] = np.inf
    x = np.where(np.isfinite(near), near, NEARNESS_FAR)
    expected = np.empty_like(x)
    expected[0] = x[0]
    for t in range(1, len(times)):
        a = np.exp(-(times[t] - times[t - 1]) / NEARNESS_SMOOTHING)
        expected[t] = a * expected[t - 1] + (1.0 - a) * x[t]
    np.testing.assert_allclose(smoothed_nearness(near, times, LiveState()), expected,
                               rtol=0, atol=1e-12)
    state = LiveState()
    one = np.concatenate([smoothed_nearness(near[t:t + 1], times[t:t + 1], state)
                          for t in range(len(times))])
    np.testing.assert_allclose(one, expected, rtol=0, atol=1e-12)
    step = smoothed_nearness(np.r_[np.zeros((1, 1)), np.ones((9, 1))],
                             np.arange(10) * 0.01, LiveState())
    np.testing.assert_allclose(step[1:, 0], 1.0 - np.exp(-np.arange(1, 10) * 0.01
                                                         / NEARNESS_SMOOTHING), atol=1e-12)
