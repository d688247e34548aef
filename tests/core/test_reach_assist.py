"""The elbow's reach assist: the clavicle turn that puts the shoulder an upper arm from the
elbow's goal, the effector giving way to a forearm from the elbow target, and the two-bone
solve from the moved shoulder putting the elbow where neither alone could."""

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.retarget.ik import (
    CLAVICLE_TURN_CAP,
    clavicle_reach_turn,
    effector_given_way,
    elbow_goal,
    solve_two_bone,
)

RNG = np.random.default_rng(11)

HEAD = np.zeros(3)
SHOULDER = np.array([-0.17, 0.02, 0.01])  # a right clavicle, 17 cm, pointing outward (-X)
L1, L2 = 0.30, 0.25


def turn_angle(rotation: np.ndarray) -> np.ndarray:
    """Angle (...) of rotations (..., 3, 3)."""
    cos = (np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def shoulder_after(rotation: np.ndarray) -> np.ndarray:
    return HEAD + rotation @ (SHOULDER - HEAD)


def smallest_turn_by_search(goal: np.ndarray) -> float:
    """Ground truth: over many shoulder directions on the clavicle's sphere, the smallest
    angle from the rest direction among those an upper arm (within 0.2 mm) from ``goal``."""
    c = np.linalg.norm(SHOULDER - HEAD)
    u0 = (SHOULDER - HEAD) / c
    u = tf.normalized(RNG.normal(size=(400_000, 3)))
    ok = np.abs(np.linalg.norm(HEAD + c * u - goal, axis=-1) - L1) < 2e-4
    assert ok.sum() > 20, "the search found too few shoulders at the upper arm's length"
    return float(np.min(np.arccos(np.clip(u[ok] @ u0, -1.0, 1.0))))


def goal_from_turned_shoulder(axis: np.ndarray, angle: float) -> np.ndarray:
    """An elbow goal an upper arm from the shoulder turned by ``angle`` about ``axis`` (and
    not from the shoulder at rest): in front of and below it, as on a deeper chest."""
    shoulder = shoulder_after(tf.axis_angle_matrix(axis, angle))
    return shoulder + L1 * tf.normalized(np.array([0.35, -0.55, -0.75]))


def test_a_goal_reachable_only_with_the_clavicle_turned_is_reached_by_the_smallest_turn():
    for angle in np.radians([10.0, 15.0, 20.0]):
        goal = goal_from_turned_shoulder(np.array([0.0, 0.0, 1.0]), angle)
        assert abs(np.linalg.norm(SHOULDER - goal) - L1) > 0.01  # out of reach unturned
        turn = clavicle_reach_turn(HEAD, SHOULDER, goal, L1, 1.0)
        assert tf.is_rotation(turn)
        assert np.linalg.norm(shoulder_after(turn) - goal) == pytest.approx(L1, abs=1e-9)
        # the turn is the smallest that reaches: no larger than the one the goal was made
        # with, and what a brute-force search over the clavicle's sphere finds
        assert turn_angle(turn) <= angle + 1e-9
        assert turn_angle(turn) == pytest.approx(smallest_turn_by_search(goal), abs=2e-3)


def test_an_already_reachable_goal_leaves_the_clavicle_untouched():
    for _ in range(20):
        goal = SHOULDER + L1 * tf.normalized(RNG.normal(size=3))
        if np.linalg.norm(np.cross(SHOULDER - HEAD, goal - HEAD)) < 0.05 * L1:
            continue  # on the clavicle's line: the fade, tested below
        turn = clavicle_reach_turn(HEAD, SHOULDER, goal, L1, 1.0)
        np.testing.assert_allclose(turn, np.eye(3), atol=1e-9)


def test_the_turn_is_capped_smoothly_and_scaled_by_the_contact_weight():
    goals = [goal_from_turned_shoulder(np.array([0.0, 0.0, 1.0]), a)
             for a in np.radians(np.linspace(0.0, 80.0, 161))]
    turns = clavicle_reach_turn(HEAD, SHOULDER, np.array(goals), L1, 1.0)
    angles = turn_angle(turns)
    assert np.all(angles <= CLAVICLE_TURN_CAP + 1e-12)
    assert angles[-1] > 0.95 * CLAVICLE_TURN_CAP
    steps = np.diff(angles)
    assert np.all(steps >= -1e-12)  # a farther goal never turns less
    assert np.max(steps) <= np.radians(0.5) + 1e-12  # no jump: goals 0.5 degrees apart
    half = clavicle_reach_turn(HEAD, SHOULDER, goals[30], L1, 0.5)
    assert turn_angle(half) == pytest.approx(0.5 * angles[30], abs=1e-12)
    np.testing.assert_allclose(clavicle_reach_turn(HEAD, SHOULDER, goals[30], L1, 0.0),
                               np.eye(3), atol=1e-15)


def test_degenerate_goals_give_finite_turns_that_fade_on_the_clavicle_line():
    outward = tf.normalized(SHOULDER - HEAD)
    for goal in (HEAD, SHOULDER, HEAD + 0.5 * outward, HEAD + (0.5 + 1e-13) * outward,
                 HEAD - 0.2 * outward):
        turn = clavicle_reach_turn(HEAD, SHOULDER, goal, L1, 1.0)
        assert np.all(np.isfinite(turn))
        assert tf.is_rotation(turn)
    # on the line through the head and the goal the turn's direction is undefined: none
    np.testing.assert_allclose(clavicle_reach_turn(HEAD, SHOULDER, HEAD + 0.6 * outward, L1,
                                                   1.0), np.eye(3), atol=1e-12)


def test_the_effector_gives_way_by_its_share_and_the_elbow_goal_is_a_forearm_from_it():
    elbow = RNG.normal(scale=0.3, size=(50, 3))
    effector = elbow + RNG.uniform(0.05, 0.5, size=(50, 1)) * tf.normalized(
        RNG.normal(size=(50, 3)))
    moved = effector_given_way(effector, elbow, L2, 1.0)
    np.testing.assert_allclose(np.linalg.norm(moved - elbow, axis=-1), L2, atol=1e-12)
    np.testing.assert_allclose(tf.normalized(moved - elbow), tf.normalized(effector - elbow),
                               atol=1e-12)
    np.testing.assert_array_equal(effector_given_way(effector, elbow, L2, 0.0), effector)
    share = RNG.uniform(size=50)
    part = effector_given_way(effector, elbow, L2, share)
    np.testing.assert_allclose(part, effector + share[:, None] * (moved - effector),
                               atol=1e-12)
    np.testing.assert_array_equal(effector_given_way(elbow, elbow, L2, 1.0), elbow)
    goal = elbow_goal(effector, elbow, L2)
    np.testing.assert_allclose(np.linalg.norm(goal - effector, axis=-1), L2, atol=1e-12)
    np.testing.assert_allclose(elbow_goal(moved, elbow, L2), elbow, atol=1e-12)


def test_the_elbow_lands_on_a_target_only_the_turned_clavicle_and_the_effector_reach():
    """The whole assist: an elbow target too far from the shoulder and not a forearm from the
    hand target. Unassisted the elbow misses by centimetres; assisted it is on target."""
    elbow = goal_from_turned_shoulder(np.array([0.2, 0.0, 1.0]), np.radians(15.0))
    hand = elbow + (L2 + 0.03) * tf.normalized(np.array([0.9, 0.1, 0.5]))
    upper = np.eye(3)
    plain = solve_two_bone(SHOULDER, upper, L1, L2, hand, elbow, np.array([1.0, 0.0, 0.0]))
    assert np.linalg.norm(plain.middle - elbow) > 0.03
    effector = effector_given_way(hand, elbow, L2, 1.0)
    turn = clavicle_reach_turn(HEAD, SHOULDER, elbow_goal(effector, elbow, L2), L1, 1.0)
    assert turn_angle(turn) < CLAVICLE_TURN_CAP
    sol = solve_two_bone(shoulder_after(turn), upper, L1, L2, effector, elbow,
                         np.array([1.0, 0.0, 0.0]))
    assert np.linalg.norm(sol.middle - elbow) < 1e-9
    np.testing.assert_allclose(sol.effector, effector, atol=1e-9)
    assert np.linalg.norm(effector - hand) == pytest.approx(0.03, abs=1e-12)
