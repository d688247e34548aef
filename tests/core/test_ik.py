"""IK: Eq. 3's root and limits, Eq. 5-8, two-bone solutions, fingers, rigid fits, the spine."""

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.retarget.ik import (
    FINGER_FLEXION_CAP,
    FINGER_LIMITS,
    THUMB_LIMITS,
    FingerChains,
    FingerLimits,
    bent_spine,
    finger_flexion_from_distance,
    finger_tips_from_flexion,
    rigid_fit,
    rotation_about,
    soft_reach,
    solve_fingers,
    solve_spine_bend,
    solve_two_bone,
    swivel_blend,
    two_bone_flexion,
)
from tests.core.reference.ik import finger_eq3_roots, signed_angle_about

RNG = np.random.default_rng(5)


def planar_tip_distance(l1: float, l2: float, l3: float, alpha: float) -> float:
    """Base-to-tip distance of a planar finger with both distal joints flexed by alpha."""
    p = np.array([l1, 0.0])
    p = p + l2 * np.array([np.cos(alpha), np.sin(alpha)])
    p = p + l3 * np.array([np.cos(2 * alpha), np.sin(2 * alpha)])
    return float(np.linalg.norm(p))


def test_eq3_extended_finger_is_the_smaller_root_at_minus_one_and_gives_zero() -> None:
    for _ in range(20):
        l1, l2, l3 = RNG.uniform(0.01, 0.05, size=3)
        small, large = finger_eq3_roots(l1, l2, l3, l1 + l2 + l3)
        assert small == pytest.approx(-1.0, abs=1e-12)
        assert large > 1.0
        assert finger_flexion_from_distance(l1, l2, l3, l1 + l2 + l3) == 0.0
        # over-stretched (a marker beyond reach): still no flexion, never NaN
        assert finger_flexion_from_distance(l1, l2, l3, 1.5 * (l1 + l2 + l3)) == 0.0


def test_eq3_recovers_the_flexion_that_made_the_distance() -> None:
    for _ in range(50):
        l1, l2, l3 = RNG.uniform(0.01, 0.05, size=3)
        alpha = RNG.uniform(0.05, np.radians(85))
        d = planar_tip_distance(l1, l2, l3, alpha)
        small, large = finger_eq3_roots(l1, l2, l3, d)
        # the smaller root is the cosine of the interior angle (the one Eq. 3 takes)
        assert small == pytest.approx(np.cos(np.pi - alpha), abs=1e-9)
        # The larger root is above 1 at extension (test above) and whenever
        # l2 (l1 + l3) > 2 l1 l3; for other proportions a strongly flexed finger can have it
        # in [-1, 1] too, and it is then the wrong one: the smaller root is the choice.
        if l2 * (l1 + l3) > 2 * l1 * l3:
            assert large > 1.0
        else:
            assert large >= l2 * (l1 + l3) / (2 * l1 * l3) - 1e-12
        assert finger_flexion_from_distance(l1, l2, l3, d) == pytest.approx(alpha, abs=1e-9)


def test_eq3_caps_at_ninety_degrees_and_survives_a_zero_distance() -> None:
    l1, l2, l3 = 0.04, 0.025, 0.02
    d = planar_tip_distance(l1, l2, l3, np.radians(120))
    assert finger_flexion_from_distance(l1, l2, l3, d) == pytest.approx(FINGER_FLEXION_CAP)
    out = finger_flexion_from_distance(l1, l2, l3, np.array([0.0, 1e-9]))
    assert np.all(np.isfinite(out)) and np.all(out <= FINGER_FLEXION_CAP)


def test_eq5_and_eq6_limits() -> None:
    l1, l2 = 0.3, 0.25
    assert two_bone_flexion(l1, l2, l1 + l2) == 0.0
    assert two_bone_flexion(l1, l2, 2.0) == 0.0  # out of reach: straight, no NaN
    assert two_bone_flexion(l1, l2, abs(l1 - l2)) == pytest.approx(np.pi)
    assert two_bone_flexion(l1, l2, 0.0) == pytest.approx(np.pi)  # folded
    # in between: the law of cosines with the whole numerator over 2 l1 l2
    alpha = 1.1
    d = np.sqrt(l1**2 + l2**2 - 2 * l1 * l2 * np.cos(np.pi - alpha))
    assert two_bone_flexion(l1, l2, d) == pytest.approx(alpha, abs=1e-12)


def test_eq7_swivel_blend() -> None:
    np.testing.assert_allclose(swivel_blend([0.0, 0.05, 0.1, 0.15, 0.3]),
                               [0.0, 0.0, 0.5, 1.0, 1.0])


def arm(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    root = rng.normal(size=3)
    upper = tf.axis_angle_matrix(rng.normal(size=3), rng.uniform(0, np.pi))
    return root, upper


def test_two_bone_reaches_reachable_targets_with_the_pole_half_plane() -> None:
    l1, l2 = 0.3, 0.27
    for _ in range(30):
        root, upper = arm(RNG)
        direction = tf.normalized(RNG.normal(size=3))
        target = root + RNG.uniform(0.1, 0.55) * direction
        pole = root + 0.4 * tf.normalized(RNG.normal(size=3))  # far from the axis: t = 1
        axis = tf.normalized(target - root)
        while np.linalg.norm(np.cross(pole - root, axis)) < 0.2:
            pole = root + 0.4 * tf.normalized(RNG.normal(size=3))
        sol = solve_two_bone(root, upper, l1, l2, target, pole, RNG.normal(size=3))
        np.testing.assert_allclose(sol.effector, target, atol=1e-9)
        assert np.linalg.norm(sol.middle - root) == pytest.approx(l1)
        assert abs(signed_angle_about(axis, sol.middle - root, pole - root)) < 1e-7
        # the hinge stays the shared +X and the lower bone is flexed the positive way
        np.testing.assert_allclose(sol.upper[:, 0], sol.lower[:, 0], atol=1e-12)
        assert tf.is_rotation(sol.upper) and tf.is_rotation(sol.lower)
        flex = np.arctan2(np.dot(np.cross(sol.upper[:, 2], sol.lower[:, 2]), sol.upper[:, 0]),
                          np.dot(sol.upper[:, 2], sol.lower[:, 2]))
        assert flex >= -1e-9


def test_two_bone_near_pole_uses_the_reference_swivel() -> None:
    l1, l2 = 0.3, 0.27
    root, upper = arm(RNG)
    target = root + np.array([0.0, 0.0, -0.45])
    pole = root + np.array([0.0, 0.01, -0.2])  # 1 cm from the axis: t = 0
    reference = np.array([1.0, 0.3, 0.0])  # the source's hinge
    sol = solve_two_bone(root, upper, l1, l2, target, pole, reference)
    assert abs(signed_angle_about(np.array([0.0, 0.0, -1.0]), sol.upper[:, 0],
                                  reference)) < 1e-7


def test_two_bone_out_of_reach_and_degenerate_targets_stay_finite() -> None:
    l1, l2 = 0.3, 0.27
    root, upper = arm(RNG)
    far = root + np.array([2.0, 0.0, 0.0])
    sol = solve_two_bone(root, upper, l1, l2, far, far, np.zeros(3))
    np.testing.assert_allclose(tf.normalized(sol.effector - root), [1.0, 0.0, 0.0], atol=1e-9)
    assert np.linalg.norm(sol.effector - root) == pytest.approx(l1 + l2)
    for target in (root, root + 1e-12):
        sol = solve_two_bone(root, upper, l1, l2, target, root, np.zeros(3))
        assert all(np.all(np.isfinite(x)) for x in (sol.upper, sol.lower, sol.effector))


def test_a_bent_limb_bends_toward_the_axis_cross_its_hinge() -> None:
    """The swivel's beta is read from axis x hinge rather than from the middle joint's offset
    from the axis: the same direction wherever the limb bends, so reachable limbs are solved
    as before (and the pole's half-plane test above holds)."""
    l1, l2 = 0.3, 0.25
    n = 200
    root = RNG.normal(size=(n, 3))
    upper = tf.axis_angle_matrix(RNG.normal(size=(n, 3)), RNG.uniform(0, np.pi, size=n))
    target = root + RNG.uniform(0.06, 0.54, size=(n, 1)) * tf.normalized(RNG.normal(size=(n, 3)))
    sol = solve_two_bone(root, upper, l1, l2, target, root + RNG.normal(size=(n, 3)),
                         RNG.normal(size=(n, 3)))
    axis = tf.normalized(target - root)
    offset = sol.middle - root - np.sum((sol.middle - root) * axis, axis=-1)[:, None] * axis
    bend = np.cross(axis, sol.upper[..., :, 0])
    assert np.all(np.linalg.norm(offset, axis=-1) > 1e-3)
    np.testing.assert_allclose(tf.normalized(offset), bend, atol=1e-9)


def test_a_straight_or_folded_limb_keeps_its_swivel_under_tiny_perturbations() -> None:
    """Twice out of reach the softened reach leaves the limb straight to e-12 of its length,
    and nearer than |l1 - l2| it folds flat: in both the middle joint's offset from the axis
    is a rounding residue, whose direction turned the limb about its axis at random (by up to
    a half turn for a target moved by 1e-9). Read from the hinge, the swivel moves the limb
    by no more than 1e-6 for such a move, and the bend still faces the pole (t = 1), or the
    hinge the source's where the pole is on the axis (t = 0)."""
    l1, l2 = 0.3, 0.25
    rng = np.random.default_rng(21)
    n = 40
    root = rng.normal(size=(n, 3))
    upper = tf.axis_angle_matrix(rng.normal(size=(n, 3)), rng.uniform(0, np.pi, size=n))
    direction = tf.normalized(rng.normal(size=(n, 3)))
    side = tf.normalized(np.cross(direction, rng.normal(size=(n, 3))))
    pole = root + 0.2 * direction + 0.3 * side  # 30 cm off the axis: t = 1
    reference = rng.normal(size=(n, 3))
    for distance in (2.0 * (l1 + l2), 0.8 * (l1 - l2)):
        target = root + distance * direction
        moved = target + rng.normal(scale=1e-9, size=(n, 3))
        sol = solve_two_bone(root, upper, l1, l2, target, pole, reference)
        nudged = solve_two_bone(root, upper, l1, l2, moved, pole, reference)
        for got, again in ((sol.middle, nudged.middle), (sol.upper, nudged.upper),
                           (sol.lower, nudged.lower)):
            assert np.all(np.isfinite(got))
            np.testing.assert_allclose(again, got, rtol=0, atol=1e-6)
        bend = np.cross(direction, sol.upper[..., :, 0])
        np.testing.assert_allclose(signed_angle_about(direction, bend, pole - root), 0.0,
                                   atol=1e-9)
        on_axis = solve_two_bone(root, upper, l1, l2, target, root + 0.1 * direction,
                                 reference)
        np.testing.assert_allclose(
            signed_angle_about(direction, on_axis.upper[..., :, 0], reference), 0.0, atol=1e-9)


def test_two_bone_batches_like_single_solves() -> None:
    roots = RNG.normal(size=(6, 3))
    uppers = tf.axis_angle_matrix(RNG.normal(size=(6, 3)), RNG.uniform(0, 3, size=6))
    targets = roots + RNG.normal(scale=0.3, size=(6, 3))
    poles = roots + RNG.normal(scale=0.3, size=(6, 3))
    refs = RNG.normal(size=(6, 3))
    batch = solve_two_bone(roots, uppers, 0.3, 0.25, targets, poles, refs)
    for k in range(6):
        one = solve_two_bone(roots[k], uppers[k], 0.3, 0.25, targets[k], poles[k], refs[k])
        np.testing.assert_allclose(batch.upper[k], one.upper, atol=1e-12)
        np.testing.assert_allclose(batch.effector[k], one.effector, atol=1e-12)


def test_rigid_fit_recovers_a_rigid_motion() -> None:
    local = RNG.normal(size=(4, 3, 3))
    rot = tf.axis_angle_matrix(RNG.normal(size=(4, 3)), RNG.uniform(0, 3, size=4))
    trans = RNG.normal(size=(4, 3))
    world = np.einsum("fij,fkj->fki", rot, local) + trans[:, None]
    r, t = rigid_fit(local, world)
    np.testing.assert_allclose(r, rot, atol=1e-10)
    np.testing.assert_allclose(t, trans, atol=1e-10)


def straight_fingers(n: int = 5) -> FingerChains:
    lengths = np.tile([0.045, 0.028, 0.022], (n, 1))
    eye = np.broadcast_to(np.eye(3), (n, 3, 3, 3)).copy()
    limits = np.tile(np.radians([-15.0, 15.0, -10.0, 85.0]), (n, 1))
    return FingerChains(eye, lengths, np.broadcast_to(np.eye(3), (n, 3, 3)).copy(),
                        np.ones(n), limits)


def test_fingers_reach_targets_made_by_their_own_kinematics() -> None:
    chains = straight_fingers()
    meta = tf.axis_angle_matrix(RNG.normal(size=(5, 3)), RNG.uniform(0, 3, size=5))
    bases = RNG.normal(size=(5, 3))
    # within the caps: the tip's pitch seen from the base stays under 85 degrees
    alpha = RNG.uniform(0.0, 1.2, size=5)
    base_pitch = RNG.uniform(-0.1, 0.5, size=5)
    _, tips = finger_tips_from_flexion(chains, meta, bases, alpha, base_pitch)
    rots, reached = solve_fingers(chains, meta, bases, tips)
    np.testing.assert_allclose(reached, tips, atol=1e-9)
    assert tf.is_rotation(rots).all()


def test_finger_targets_outside_the_caps_are_clamped() -> None:
    chains = straight_fingers(1)
    meta = np.eye(3)[None]
    bases = np.zeros((1, 3))
    # far to the side (yaw 60 degrees) and beyond reach
    target = 0.2 * np.array([[np.sin(np.radians(60)), 0.0, np.cos(np.radians(60))]])
    _, reached = solve_fingers(chains, meta, bases, target)
    direction = tf.normalized(reached[0])
    assert np.degrees(np.arctan2(direction[0], direction[2])) == pytest.approx(15.0, abs=1e-6)
    assert np.linalg.norm(reached[0]) == pytest.approx(chains.lengths.sum(), abs=1e-12)


def one_finger(lengths: list[float], roll: float = 0.0, turn: float = 0.0,
               limits: FingerLimits = FINGER_LIMITS) -> FingerChains:
    """One finger straight along its metacarpal, its two distal phalanges rolled by ``roll``
    about their axes at rest (their hinges out of the first's: the curl leaves the plane),
    its measurement frame turned by ``turn`` about the first phalanx (the thumb's 45
    degrees)."""
    rest = np.broadcast_to(np.eye(3), (1, 3, 3, 3)).copy()
    rest[0, 1] = rest[0, 2] = rotation_about(np.array([0.0, 0.0, 1.0]), roll)
    measure = rotation_about(np.array([0.0, 0.0, 1.0]), turn)[None]
    return FingerChains(rest, np.array([lengths]), measure, np.ones(1),
                        np.array([[limits.yaw_min, limits.yaw_max, limits.pitch_min,
                                   limits.pitch_max]]))


@pytest.mark.parametrize("chains, yaw_bound", [
    (one_finger([0.045, 0.028, 0.022]), 1e-9),
    (one_finger([0.032, 0.032, 0.040]), 1e-9),  # a fist puts the tip above the base too
    (one_finger([0.045, 0.028, 0.022], roll=np.radians(6.0)), np.radians(1.5)),
    (one_finger([0.032, 0.032, 0.040], roll=np.radians(6.0)), np.radians(1.5)),
    (one_finger([0.04, 0.03, 0.025], turn=np.radians(45.0), limits=THUMB_LIMITS), None),
], ids=["finger", "long tip", "rolled", "rolled long tip", "thumb"])
def test_a_curl_swept_to_a_fist_turns_a_finger_smoothly(chains: FingerChains,
                                                        yaw_bound: float | None) -> None:
    """The glove's tip estimate (every joint flexed alike, the base included) from open to
    90 degrees in 200 steps, solved back. The tip passes under the base and on behind it,
    where the target's yaw was read from the whole circle: it flipped to a cap (+-15
    degrees) and the pitch folded back, the finger turning by up to a half turn in a step.
    Now each phalanx turns by at most 2.5 degrees a step (each joint flexes 0.45), the yaw
    of a finger flexing in its plane (its hinge's turn about the palm normal) stays 0, or
    within 1.5 degrees where its rest pose rolls by 6, and the open finger is at rest."""
    steps = 201
    meta = np.broadcast_to(tf.axis_angle_matrix(RNG.normal(size=3), 1.0), (steps, 1, 3, 3))
    bases = np.broadcast_to(RNG.normal(size=3), (steps, 1, 3))
    flex = np.linspace(0.0, np.pi / 2, steps)[:, None]
    _, tips = finger_tips_from_flexion(chains, meta, bases, flex, flex)
    rots, _ = solve_fingers(chains, meta, bases, tips)
    assert np.all(np.isfinite(rots))
    turn = np.swapaxes(rots[:-1], -1, -2) @ rots[1:]
    cos = (np.trace(turn, axis1=-2, axis2=-1) - 1.0) / 2.0
    assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max() < 2.5
    r0, r1, r2 = chains.rest_local[0]
    np.testing.assert_allclose(meta[0, 0].T @ rots[0, 0], [r0, r0 @ r1, r0 @ r1 @ r2],
                               atol=1e-12)
    if yaw_bound is not None:
        # the first phalanx in the measurement frame
        hinge = (np.swapaxes(meta[:, 0] @ chains.measure[0], -1, -2) @ rots[:, 0, 0])[:, :, 0]
        assert np.abs(np.arctan2(-hinge[:, 2], hinge[:, 0])).max() <= yaw_bound


def curved_rest_spine(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """World rest rotations (N, 3, 3) of an S-curved spine and its lengths (N,)."""
    lean = 0.3 * np.sin(np.linspace(-np.pi, np.pi, n))
    rest = tf.axis_angle_matrix(np.tile([1.0, 0.0, 0.0], (n, 1)), lean)
    return rest, RNG.uniform(0.035, 0.05, size=n)


def test_bent_spine_turns_every_vertebra_by_the_same_rotation() -> None:
    rest, lengths = curved_rest_spine()
    bend = np.array([[0.4, -0.2, 0.3]])
    delta = tf.axis_angle_matrix(RNG.normal(size=(1, 3)), 0.5)
    world, joints = bent_spine(delta, np.zeros((1, 3)), rest, lengths, bend)
    # the relative rotation between consecutive vertebrae is the rest one turned by bend / N
    step = tf.axis_angle_matrix(bend[0], np.linalg.norm(bend[0]) / 12)
    for k in range(1, 12):
        got = world[0, k - 1].T @ world[0, k]
        want = (delta[0] @ np.linalg.matrix_power(step, k) @ rest[k - 1]).T \
            @ delta[0] @ np.linalg.matrix_power(step, k + 1) @ rest[k]
        np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(joints[0], axis=0), axis=-1), lengths,
                               atol=1e-12)
    # no bend: the rest spine, moved by the pelvis
    world0, _ = bent_spine(delta, np.zeros((1, 3)), rest, lengths, np.zeros((1, 3)))
    np.testing.assert_allclose(world0[0], delta[0] @ rest, atol=1e-12)


def test_spine_bend_is_recovered_from_the_end_it_reaches() -> None:
    rest, lengths = curved_rest_spine()
    truth = np.array([[0.5, -0.25, 0.2], [-0.3, 0.1, -0.4], [0.0, 0.0, 0.0]])
    delta = tf.axis_angle_matrix(RNG.normal(size=(3, 3)), RNG.uniform(0, 1, size=3))
    root = RNG.normal(size=(3, 3))
    _, joints = bent_spine(delta, root, rest, lengths, truth)
    line0 = np.array([1.0, 0.0, 0.0])
    line = np.einsum("fij,fjk,k->fi", delta,
                     tf.axis_angle_matrix(truth, np.linalg.norm(truth, axis=-1) * 5 / 12), line0)
    bend = solve_spine_bend(delta, root, rest, lengths, joints[:, -1], line, line0, 5)
    np.testing.assert_allclose(bend, truth, atol=1e-6)


def test_soft_reach_is_continuous_monotonic_and_bounded() -> None:
    length = 0.9
    d = np.linspace(0.0, 2.0, 20001)
    r = soft_reach(d, length)
    np.testing.assert_array_equal(r[d <= 0.98 * length], d[d <= 0.98 * length])
    assert np.all(np.diff(r) >= 0) and np.all(r <= length)
    assert np.max(np.abs(np.diff(r))) <= np.max(np.diff(d)) + 1e-15  # never steeper than d
    # the effector falls short by at most 1/e of the softened band
    short = np.minimum(d, length) - r
    assert short.max() <= 0.02 * length / np.e + 1e-12


def test_rotation_kernels_and_cross_agree_with_their_numpy_reference() -> None:
    """The rotation kernels (transforms' and ik's names for them) give their numpy
    references' matrices, parallel and opposite directions included, and the cross product
    numpy's."""
    from selfcontact_retarget.core.retarget import ik
    from tests.core.reference import ik as reference

    a = RNG.normal(size=(6, 4, 3))
    b = RNG.normal(size=(6, 4, 3))
    b[0, 0] = a[0, 0] * 2.0  # parallel
    b[0, 1] = -a[0, 1]  # opposite
    b[0, 2] = [5.0, 0.0, 0.0]
    a[0, 2] = [-1.0, 0.0, 0.0]  # opposite along X: the fallback axis must change
    a[0, 3] = 0.0  # no direction: no turn
    np.testing.assert_allclose(tf.rotation_between(a, b), reference.rotation_between(a, b),
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tf.rotation_between(a[0, 3], b[0, 3]), np.eye(3))
    for frame_zx in (tf.rotation_from_axes_zx, ik.rotation_from_axes_zx):
        np.testing.assert_allclose(frame_zx(a, b),
                                   reference.rotation_from_axes_zx(a, b), rtol=0, atol=1e-12)
    angle = RNG.normal(size=(6, 4))
    for about in (tf.axis_angle_matrix, ik.rotation_about):
        np.testing.assert_allclose(about(a, angle), reference.rotation_about(a, angle),
                                   rtol=0, atol=1e-12)
        np.testing.assert_array_equal(about(np.zeros(3), 0.7), np.eye(3))
    # one axis for many angles, lists in
    np.testing.assert_allclose(tf.axis_angle_matrix([0, 0, 1], angle[0]),
                               reference.rotation_about(np.array([0.0, 0, 1]), angle[0]),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(ik.cross3(a, b), np.cross(a, b), atol=1e-15)


def test_yaw_pitch_matrix_reference_is_a_yaw_after_a_pitch() -> None:
    from tests.core.reference.ik import yaw_pitch_matrix

    yaw, pitch = RNG.uniform(-2, 2, size=(2, 5))
    ry = tf.axis_angle_matrix(np.array([0.0, 1.0, 0.0]), yaw)
    rx = tf.axis_angle_matrix(np.array([1.0, 0.0, 0.0]), pitch)
    np.testing.assert_allclose(yaw_pitch_matrix(yaw, pitch), ry @ rx, atol=1e-12)
