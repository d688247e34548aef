"""Arm contacts on constructed cases: a hand giving way to its elbow moves no further than its
touching fingertips can follow, and the fingers an elbow rests on are held only while that elbow
is on its target."""

import numpy as np
import pytest

from selfcontact_retarget.core.model.humanoid import FINGERS
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.retarget.arm_contacts import (
    ELBOW_MISS_FROM,
    ELBOW_MISSED,
    FINGERTIP_FOLLOW,
    FingersUnderElbow,
    held_by_fingertips,
)
from selfcontact_retarget.core.retarget.ik import finger_rotations, solve_fingers
from selfcontact_retarget.core.retarget.solid import pushed_out
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from tests.core.reference.ik import yaw_pitch_matrix
from tests.core.test_solver_fixtures import avatar, performer

INDEX = 1


@pytest.fixture(scope="module")
def hand():
    """The right hand of a test avatar at rest: its fingers, limb, rest pose (one frame) and
    the index finger's base, measurement frame and straight length."""
    user, _ = performer(np.random.default_rng(4))
    profile = avatar(1.75)
    rig = RetargetSolver(user, profile)._avatar
    fingers, limb = rig.fingers["r"], rig.limbs["r"][0]
    sk = profile.body.skeleton
    pose = BodyPose(profile.body.topology, sk.rest_frames[None], sk.lengths[None])
    base = pose.frames[0, fingers.phalanges[INDEX, 0], :3, 3]
    measure = pose.frames[0, fingers.metacarpals[INDEX], :3, :3] @ fingers.chains.measure[INDEX]
    return fingers, limb, pose, base, measure, fingers.chains.lengths[INDEX].sum()


def index_touching(hand, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decoded targets (1, P, 3) with the index tip's at ``target`` and the nearness (1, P) of
    a performer whose index tip alone touches something."""
    fingers, limb = hand[:2]
    p = int(max(fingers.tip_targets.max(), limb.frame_targets.max())) + 1
    decoded = np.zeros((1, p, 3))
    decoded[0, fingers.tip_targets[INDEX]] = target
    near = np.ones((1, p))
    near[0, fingers.tip_targets[INDEX]] = 0.0
    return decoded, near


def index_miss(hand, origin: np.ndarray, decoded: np.ndarray) -> float:
    """How far the index tip misses its target with the hand (unturned) at ``origin``."""
    fingers, limb, pose, *_ = hand
    shift = origin - pose.frames[0, limb.effector, :3, 3]
    bases = pose.frames[:, fingers.phalanges[:, 0]][..., :3, 3] + shift
    _, tips = solve_fingers(fingers.chains, pose.frames[:, fingers.metacarpals, :3, :3], bases,
                            decoded[:, fingers.tip_targets])
    return float(np.linalg.norm(tips[0, INDEX] - decoded[0, fingers.tip_targets[INDEX]]))


def test_a_hand_moves_no_further_than_a_fingertip_at_its_caps_can_follow(hand) -> None:
    """The index tip target straight out at 80 degrees of flexion (the cap is 85): reached from
    where the hand is. Giving way 3 cm toward the fingers would put the target behind the
    base, out of reach; the hand goes FINGERTIP_FOLLOW / (the miss that adds) of the way,
    which adds at most FINGERTIP_FOLLOW to the miss."""
    fingers, limb, pose, base, measure, straight = hand
    direction = measure @ yaw_pitch_matrix(np.array(0.0), np.radians(80.0))[:, 2]
    decoded, near = index_touching(hand, base + straight * direction)
    before = pose.frames[:, limb.effector, :3, 3]
    after = before + 0.03 * pose.frames[:, limb.effector, :3, 2]
    assert index_miss(hand, before[0], decoded) < 1e-3
    assert index_miss(hand, after[0], decoded) > 1.5 * FINGERTIP_FOLLOW
    rot = pose.frames[:, limb.effector, :3, :3]
    held = held_by_fingertips(fingers, limb, pose, decoded, near, rot, before, after)
    whole = index_miss(hand, after[0], decoded) - index_miss(hand, before[0], decoded)
    np.testing.assert_allclose(held, before + FINGERTIP_FOLLOW / whole * (after - before),
                               atol=1e-9)
    added = index_miss(hand, held[0], decoded) - index_miss(hand, before[0], decoded)
    assert added <= FINGERTIP_FOLLOW


def test_a_hand_goes_the_whole_way_where_its_fingertips_follow_or_none_touches(hand) -> None:
    """A tip target half curled in front of the hand stays reachable as the hand gives way
    1 cm: the hand goes the whole way; and a hand whose fingertips touch nothing always does."""
    fingers, limb, pose, base, measure, straight = hand
    direction = measure @ yaw_pitch_matrix(np.array(0.0), np.radians(40.0))[:, 2]
    decoded, near = index_touching(hand, base + 0.8 * straight * direction)
    before = pose.frames[:, limb.effector, :3, 3]
    after = before + 0.01 * pose.frames[:, limb.effector, :3, 2]
    rot = pose.frames[:, limb.effector, :3, :3]
    assert index_miss(hand, after[0], decoded) < 1e-3
    np.testing.assert_allclose(
        held_by_fingertips(fingers, limb, pose, decoded, near, rot, before, after), after)
    far = np.ones_like(near)
    out_of_reach = before + 0.2 * pose.frames[:, limb.effector, :3, 2]
    np.testing.assert_allclose(
        held_by_fingertips(fingers, limb, pose, decoded, far, rot, before, out_of_reach),
        out_of_reach)


def test_fingers_under_an_elbow_follow_the_arm_once_the_elbow_missed_its_target() -> None:
    """Finger 0 is touched by the other elbow only, finger 1 also by the other hand's
    fingertip, finger 2 by nothing of the other arm; every tip touches the other arm."""
    again = FingersUnderElbow(touch=np.ones((1, 3)), held=np.array([[0.0, 1.0, 0.0]]),
                              under_elbow=np.array([[1.0, 1.0, 0.0]]))
    misses = np.linspace(0.0, 0.03, 31)
    weights = np.concatenate([again.weight(np.array([m])) for m in misses])
    # the elbow on its target holds its finger; one that missed by ELBOW_MISSED does not
    assert weights[misses <= ELBOW_MISS_FROM, 0] == pytest.approx(0.0)
    assert weights[misses >= ELBOW_MISSED, 0] == pytest.approx(1.0)
    assert np.all(np.diff(weights[:, 0]) >= 0.0)
    # a fingertip of the other hand holds its finger however far the elbow missed
    assert weights[:, 1] == pytest.approx(0.0)
    # a finger nothing of the other arm touches is decoded again whatever the elbow did
    assert weights[:, 2] == pytest.approx(1.0)


def test_first_hand_fingertips_keep_out_of_the_unplaced_other_arm_by_its_share() -> None:
    """The left hand is solved before the right arm is placed: its index tip target decoded
    inside the raw pose's right upper arm is pushed out of it only by that arm's share of the
    performer's tip contacts (a tip on the chest 5 mm off, 2 cm from the arm, stays nearly
    where it was decoded; one on the arm is pushed out), and its middle tip target inside the
    left thigh is pushed out of it whatever the share."""
    user, _ = performer(np.random.default_rng(4))
    profile = avatar(1.75)
    solver = RetargetSolver(user, profile)
    ego = solver.ego
    sk = profile.body.skeleton
    pose = BodyPose(profile.body.topology, sk.rest_frames[None], sk.lengths[None])
    names = [t.name for t in ego.targets]
    index, middle = names.index("index_tip_l"), names.index("middle_tip_l")
    arm = ego.names.index("upperarm_r")
    torso = np.flatnonzero(ego.torso_faces)
    bone = profile.body.topology.bone_index["upperarm_r"]
    frame = pose.frames[0, bone]
    unpushed = ego.destination_targets.positions(pose).copy()
    # 3 mm off the right upper arm's axis, half way down it (inside its capsule); the same in
    # the left thigh
    unpushed[0, index] = frame[:3, 3] + 0.5 * sk.lengths[bone] * frame[:3, 2] \
        + 0.003 * frame[:3, 0]
    thigh = profile.body.topology.bone_index["thigh_l"]
    unpushed[0, middle] = pose.frames[0, thigh, :3, 3] + 0.5 * sk.lengths[thigh] \
        * pose.frames[0, thigh, :3, 2] + 0.003 * pose.frames[0, thigh, :3, 0]
    allowed = np.zeros((1, len(names)))
    pushed = pushed_out(ego, solver._solid, unpushed, pose, allowed)
    depth = -ego.destination_elements.at_pose(pose).closest(
        unpushed[:, index:index + 1]).distances[0, 0, arm]
    assert depth > 0.02  # well inside the arm: pushed out by that much
    assert np.linalg.norm(pushed[0, index] - unpushed[0, index]) == pytest.approx(depth, 1e-6)
    assert np.linalg.norm(pushed[0, middle] - unpushed[0, middle]) > 0.02

    def kept_out(to_arm: float, to_chest: float) -> np.ndarray:
        distances = np.ones((1, len(names), len(ego.names)))
        distances[0, [index, middle], arm] = -to_arm
        distances[0, [index, middle], torso[0]] = to_chest
        decoded = pushed.copy()
        solver._first_tips_kept_out(decoded, unpushed, pose, allowed, distances)
        return decoded

    on_chest = kept_out(0.02, 0.005)
    share = 0.005 ** 2 / (0.005 ** 2 + 0.02 ** 2)
    np.testing.assert_allclose(on_chest[0, index],
                               unpushed[0, index] + share * (pushed[0, index] - unpushed[0, index]),
                               atol=1e-9)
    on_arm = kept_out(0.005, 0.02)
    np.testing.assert_allclose(on_arm[0, index], unpushed[0, index]
                               + (1.0 - share) * (pushed[0, index] - unpushed[0, index]),
                               atol=1e-9)
    # out of the thigh wholly either way, as the full push put it
    np.testing.assert_allclose(on_chest[0, middle], pushed[0, middle], atol=1e-9)
    np.testing.assert_allclose(on_arm[0, middle], pushed[0, middle], atol=1e-9)
    # every other target as the full push put it
    others = np.setdiff1d(np.arange(len(names)), [index, middle])
    np.testing.assert_array_equal(on_chest[0, others], pushed[0, others])


def test_a_fingertip_at_its_yaw_cap_is_kept_out_of_a_solid_by_the_cap_giving_way() -> None:
    """The right pinky aimed 20 degrees past its yaw cap, its hand placed so the tip it reaches
    sinks 6 mm into the right thigh, pushed out along the way the cap stops it: aimed again at
    its pushed-out tip with its own caps it stays in (the cap holds it where it was); the
    solver's keep-out lets the cap give way by up to PRESSED_YAW_GIVE and the tip comes out."""
    user, _ = performer(np.random.default_rng(4))
    profile = avatar(1.75)
    solver = RetargetSolver(user, profile)
    fingers = solver._avatar.fingers["r"]
    chains, pinky = fingers.chains, FINGERS.index("pinky")
    sk = profile.body.skeleton
    pose = BodyPose(profile.body.topology, sk.rest_frames[None], sk.lengths[None])
    meta = pose.frames[:, fingers.metacarpals, :3, :3]
    bases = pose.frames[:, fingers.phalanges[:, 0]][..., :3, 3].copy()
    measure = meta[0, pinky] @ chains.measure[pinky]
    yaw = chains.yaw_sign[pinky] * (chains.limits[pinky, 1] + np.radians(20.0))
    aim = yaw_pitch_matrix(np.array(yaw), np.array(0.0)) @ np.array([0.0, 0.0, 1.0])
    targets = bases + 0.0
    targets[0, pinky] = bases[0, pinky] + 0.99 * chains.lengths[pinky].sum() * (measure @ aim)
    _, tips = solve_fingers(chains, meta, bases, targets)
    # the thigh's outward normal there: the way the capped yaw would carry the tip on
    thigh = profile.body.topology.bone_index["thigh_r"]
    axis = pose.frames[0, thigh, :3, 2]
    side = measure[:, 0] * np.sign(yaw)
    normal = side - (side @ axis) * axis
    normal /= np.linalg.norm(normal)
    centre = pose.frames[0, thigh, :3, 3] + 0.5 * sk.lengths[thigh] * axis
    ego = solver.ego
    element = ego.names.index("thigh_r")
    posed = ego.destination_elements.at_pose(pose)
    radius = -posed.closest(centre[None, None]).distances[0, 0, element]
    shift = centre + (radius - 0.006) * normal - tips[0, pinky]
    bases, tips = bases + shift, tips + shift

    def depth(rot: np.ndarray) -> float:
        z = rot[0, fingers.phalanges[pinky], :, 2]
        reached = bases[0, pinky] + chains.lengths[pinky] @ z
        return -float(posed.closest(reached[None, None]).distances[0, 0, element])

    idx, sub, solid = solver._fingertips["r"]
    allowed = np.zeros((1, len(ego.targets)))
    out = pushed_out(sub, solid, tips, pose, allowed[:, idx])
    assert np.linalg.norm(out[0, pinky] - tips[0, pinky]) == pytest.approx(0.006, abs=1e-4)
    capped = pose.frames[..., :3, :3].copy()
    capped[:, fingers.phalanges.reshape(-1)] = finger_rotations(
        chains, meta, bases, out).reshape(1, -1, 3, 3)
    assert depth(capped) > 0.004  # the cap holds the tip in
    rot = pose.frames[..., :3, :3].copy()
    solver._tips_kept_out("r", rot, pose, allowed, tips, meta, bases, np.array([0]))
    assert depth(rot) < 0.0005
