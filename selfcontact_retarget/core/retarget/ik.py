"""Inverse kinematics (Appendices D, E): two-bone limbs with the swivel blend, fingers, the spine
arc and rigid three-point frames. Arrays with leading batch axes ``...`` throughout.

The formulas run in the compiled kernels of ``kernels.ik`` (their only implementation); the
functions here are the API the solver calls, in the callers' shapes.

Bone frames follow ``conventions``: +Z along the bone, +X the hinge axis, a positive rotation
about +X flexes. For a hinge chain the lower bone shares the upper bone's +X.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import transforms as tf
from ..kernels import ik as kernels
from ..kernels.ik import EQ3_CLAMP, FINGER_FLEXION_CAP, SOFT_REACH, SWIVEL_NEAR, YAW_POLE_FADE

__all__ = ["EQ3_CLAMP", "FINGER_FLEXION_CAP", "SOFT_REACH", "SWIVEL_NEAR", "YAW_POLE_FADE"]

Array = NDArray[np.float64]


def cross3(a: Array, b: Array) -> Array:
    """Cross products (...) of (..., 3) vectors, component by component (np.cross's set-up
    costs more than the arithmetic for the small arrays of a live frame)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(tf.broadcast_shape(a.shape, b.shape))
    out[..., 0] = ay * bz - az * by
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


def rotation_about(axis: ArrayLike, angle: ArrayLike) -> Array:
    """Rotations (..., 3, 3) by ``angle`` (...) about ``axis`` (..., 3) (normalised here; a
    zero axis gives the identity), right-hand rule: Rodrigues, compiled (the kernel of
    ``transforms.axis_angle_matrix``)."""
    return kernels.rotation_about(axis, angle)


def rotation_from_axes_zx(z_axis: Array, x_hint: Array) -> Array:
    """``transforms.rotation_from_axes_zx`` (Z column ``z_axis``, X column ``x_hint`` made
    orthogonal to it, Y = Z x X; (..., 3) in, (..., 3, 3) out), the same kernel."""
    return kernels.rotation_from_axes_zx(z_axis, x_hint)


# ------------------------------------------------------------------------------- Eq. 3


def finger_flexion_from_distance(l1: ArrayLike, l2: ArrayLike, l3: ArrayLike,
                                 d: ArrayLike) -> Array:
    """Flexion alpha (...) of a finger's two distal joints (radians, equal at both) that puts
    its tip at distance ``d`` from its base, phalanx lengths ``l1, l2, l3`` (Eq. 3).

    With x the cosine of the interior angle, d^2 = a x^2 + b x + c1 with a = 4 l1 l3,
    b = -2 (l1 + l3) l2, c1 = l1^2 + l2^2 + l3^2 - 2 l1 l3. The smaller root is the one in
    [-1, 1] (the other is always above 1); x = -1 is the extended finger. The root is clamped
    to [-0.9999, 0.9999] as the seed does; at the extended end the result is snapped to 0 so
    that an extended (or over-stretched) finger gets no flexion rather than the clamp's 0.8
    degrees. The result is capped at 90 degrees."""
    l1, l2, l3 = (np.asarray(v, dtype=np.float64) for v in (l1, l2, l3))
    return kernels.eq3_flexion(_eq3_terms(l1, l2, l3), d)


def _eq3_terms(l1: Array, l2: Array, l3: Array) -> tuple[Array, ...]:
    """The parts of Eq. 3's quadratic that depend on the phalanx lengths only: b^2, 4 a,
    -b, 2 a and c1 (see :func:`finger_flexion_from_distance`)."""
    a = 4.0 * l1 * l3
    b = -2.0 * (l1 + l3) * l2
    return b * b, 4.0 * a, -b, 2.0 * a, l1 * l1 + l2 * l2 + l3 * l3 - 2.0 * l1 * l3


# ---------------------------------------------------------------------------- Eq. 5 - 8


def two_bone_flexion(l1: ArrayLike, l2: ArrayLike, d: ArrayLike) -> Array:
    """Flexion alpha (...) of the middle joint of a two-bone chain whose ends are ``d`` apart
    (Eq. 5, 6, with the law of cosines' whole numerator over 2 l1 l2, DESIGN section 9):
    pi when cos >= 1 (folded), 0 when cos <= -1 (out of reach: straight), else
    pi - arccos(cos)."""
    return kernels.two_bone_flexion(l1, l2, d)


def swivel_blend(r: ArrayLike) -> Array:
    """t (...) of Eq. 7: 0 up to 5 cm from the axis, 1 from 15 cm, linear in between."""
    return kernels.swivel_blend(r)

def soft_reach(d: ArrayLike, length: ArrayLike, softness: float = SOFT_REACH) -> Array:
    """The distance (...) the limb actually extends to for a target ``d`` away: ``d`` itself up
    to ``length (1 - softness)``, then approaching ``length`` exponentially. Near full
    extension the middle joint's position is hypersensitive to d (a millimetre of tracker
    noise swings a nearly straight knee by centimetres); softening the last 2 % keeps it
    still at the cost of the effector falling short by at most 0.74 % of the limb's length
    there (the exponential's 1/e of the softened band), and never more."""
    return kernels.soft_reach(d, length, softness)

@dataclass(frozen=True, eq=False)
class LimbSolution:
    """World rotations (..., 3, 3) of the upper and lower bones, the middle joint (..., 3) and
    the effector they reach (..., 3)."""

    upper: Array
    lower: Array
    middle: Array
    effector: Array


def solve_two_bone(root: Array, upper: Array, l1: ArrayLike, l2: ArrayLike, target: Array,
                   pole: Array, reference: Array) -> LimbSolution:
    """Analytic two-bone IK (Appendix E). ``root`` (..., 3) the shoulder or hip; ``upper``
    (..., 3, 3) the upper bone's current world rotation (its +X the hinge); ``l1``, ``l2``
    lengths; ``target`` (..., 3) for the effector; ``pole`` (..., 3) the reprojected elbow or
    knee target; ``reference`` (..., 3) the source body's hinge axis (its upper bone's +X):
    the source's own swivel gamma turns the limb's hinge onto it about the root-target axis.
    (The hinge rather than the source's middle joint: the hinge stays well defined when the
    limb is straight, where the middle joint's offset from the axis is noise.)

    Flex by Eq. 5/6 about +X (for the softened reach, :func:`soft_reach`), align the effector
    onto the target, then turn about the root-target axis by delta = t beta + (1 - t) gamma
    (Eq. 7, 8). Out-of-reach targets get a (nearly) straight limb pointing at them; nothing
    divides by a vanishing length.

    The swivel's bend direction is taken as axis x hinge (a positive flexion about the hinge
    bends the lower bone to the upper's -Y) rather than from the middle joint's own offset
    from the axis: the same direction while the limb is bent, which near straight or folded
    flat shrinks to a rounding residue and would turn the limb at random about its axis. The
    blend turns the shorter way from gamma to beta (both are angles mod 2 pi)."""
    return LimbSolution(*kernels.solve_two_bone(root, upper, l1, l2, target, pole, reference))

# ----------------------------------------------------------------- reaching an elbow target

CLAVICLE_TURN_CAP = np.radians(30.0)
"""Largest turn (radians) of a clavicle about its head that :func:`clavicle_reach_turn` gives
(the shoulder girdle's protraction and elevation span about this much)."""

CLAVICLE_TURN_SOFTNESS = 1.0 / 3.0
"""The cap is approached smoothly over its last third (:func:`soft_reach`): no kink where a
turn meets it."""

CLAVICLE_AXIS_FADE = 0.25
"""Below this sine of the angle between the clavicle and the line from the elbow goal to the
clavicle's head the turn fades out: on that line the turn's direction is undefined."""


def elbow_goal(effector: Array, elbow: Array, l2: ArrayLike) -> Array:
    """The point (..., 3) nearest the ``elbow`` target (..., 3) that a forearm of length ``l2``
    (...) can reach from the ``effector`` target (..., 3): the elbow target carried onto the
    sphere of radius l2 about the effector (the effector itself where the two coincide)."""
    l2 = np.asarray(l2, dtype=np.float64)
    return effector + l2[..., None] * tf.normalized(elbow - effector)


def effector_given_way(effector: Array, elbow: Array, l2: ArrayLike, share: ArrayLike
                       ) -> Array:
    """``effector`` targets (..., 3) moved by ``share`` (...) in [0, 1] of the way onto the
    sphere of radius ``l2`` (...) about the ``elbow`` target (..., 3). Decoded targets need not
    be a forearm apart (each is decoded from the elements near it); where they are not, no
    shoulder places the elbow on its target with the effector on its own, and the effector
    takes up ``share`` of the mismatch. Unchanged where the two targets coincide."""
    l2 = np.asarray(l2, dtype=np.float64)
    share = np.asarray(share, dtype=np.float64)
    offset = effector - elbow
    distance = np.sqrt(np.add.reduce(offset * offset, axis=-1))
    safe = np.where(distance > 1e-9, distance, 1.0)
    move = np.where(distance > 1e-9, share * (l2 - distance) / safe, 0.0)
    return effector + move[..., None] * offset


def clavicle_reach_turn(head: Array, shoulder: Array, goal: Array, l1: ArrayLike,
                        weight: ArrayLike, cap: float = CLAVICLE_TURN_CAP) -> Array:
    """World rotation (..., 3, 3) of a clavicle about its ``head`` (..., 3) that carries its
    ``shoulder`` (..., 3) to distance ``l1`` (...) (the upper arm's length) from the elbow's
    ``goal`` (..., 3): the smallest such turn, scaled by ``weight`` (...) in [0, 1] and capped
    softly at ``cap`` (radians).

    The shoulder moves on the sphere of radius c = |shoulder - head| about the head. With n the
    unit direction from the goal to the head and h their distance, |head + c u - goal| = l1
    where u.n = k = (l1^2 - c^2 - h^2) / (2 c h): a cone about n. The cone's point nearest the
    shoulder's direction u0 lies on the great circle through u0 and n, so the turn is about
    u0 x n, by arccos(u0.n) - arccos(k) (k clamped to [-1, 1]: a goal no turn can bring to l1
    gets the turn that comes nearest). Where u0 is nearly parallel to n that axis is undefined,
    and the turn fades out (:data:`CLAVICLE_AXIS_FADE`). A goal already at l1 gives the
    identity."""
    l1 = np.asarray(l1, dtype=np.float64)
    clavicle = shoulder - head
    c = np.sqrt(np.add.reduce(clavicle * clavicle, axis=-1))
    u0 = clavicle / np.where(c > 1e-12, c, 1.0)[..., None]
    to_head = head - goal
    h = np.sqrt(np.add.reduce(to_head * to_head, axis=-1))
    n = to_head / np.where(h > 1e-12, h, 1.0)[..., None]
    k = (l1 * l1 - c * c - h * h) / np.maximum(2.0 * c * h, 1e-12)
    axis = cross3(u0, n)
    sine = np.sqrt(np.add.reduce(axis * axis, axis=-1))
    polar = np.arctan2(sine, np.add.reduce(u0 * n, axis=-1))
    angle = polar - np.arccos(np.clip(k, -1.0, 1.0))
    capped = np.sign(angle) * soft_reach(np.abs(angle), cap, CLAVICLE_TURN_SOFTNESS)
    fade = np.clip(sine / CLAVICLE_AXIS_FADE, 0.0, 1.0)
    fade = fade * fade * (3.0 - 2.0 * fade)
    return rotation_about(axis, np.asarray(weight, dtype=np.float64) * fade * capped)


# ------------------------------------------------------------------------- rigid frames


def rigid_fit(local: Array, world: Array) -> tuple[Array, Array]:
    """Least-squares rotation (..., 3, 3) and translation (..., 3) mapping ``local`` points
    (..., K, 3) onto ``world`` points (..., K, 3) (Kabsch, reflections refused)."""
    return kernels.rigid_fit(local, world)

# ------------------------------------------------------------------------------ fingers


@dataclass(frozen=True)
class FingerLimits:
    """Caps (radians) on the target direction seen from a finger's base in its metacarpal
    (measurement) frame. Pitch is about the frame's +X, positive toward the palm (flexion);
    yaw about its +Y, positive toward the thumb side. The seed gives pitch [-85, +10] degrees
    counting flexion negative; here flexion is positive, so the cap is [-10, +85]."""

    yaw_min: float
    yaw_max: float
    pitch_min: float
    pitch_max: float


FINGER_LIMITS = FingerLimits(*np.radians([-15.0, 15.0, -10.0, 85.0]))
THUMB_LIMITS = FingerLimits(*np.radians([-30.0, 40.0, -15.0, 15.0]))
THUMB_TURN = np.radians(45.0)
"""The thumb's wrist-to-base bone is turned this much about its axis before measuring."""


IN_PLANE_FLEXION = np.sin(np.radians(10.0))
"""A finger whose first phalanx flexes within this angle's sine of its measurement frame's Y-Z
plane (every finger but the thumb, whose frame is turned 45 degrees) curls through that
frame's pole: see ``kernels.ik_fingers._finger_yaw_pitch``."""


@dataclass(frozen=True, eq=False)
class FingerChains:
    """F fingers solved together. ``rest_local`` (F, 3, 3, 3) each phalanx's rest rotation
    relative to its parent (the metacarpal, then the previous phalanx); ``lengths`` (F, 3);
    ``measure`` (F, 3, 3) the measurement frame in the metacarpal frame (the extended first
    phalanx's rest frame, turned 45 degrees about its axis for the thumb); ``yaw_sign`` (F,)
    +1 where +yaw in that frame is toward the thumb; ``limits`` (F, 4) (yaw min, yaw max,
    pitch min, pitch max)."""

    rest_local: Array
    lengths: Array
    measure: Array
    yaw_sign: Array
    limits: Array

    @cached_property
    def eq3_terms(self) -> tuple[Array, ...]:
        """Eq. 3's length-only terms (F,) each (built once: every frame asks)."""
        return _eq3_terms(self.lengths[:, 0], self.lengths[:, 1], self.lengths[:, 2])

    @cached_property
    def through_pole(self) -> NDArray[np.bool_]:
        """(F,) whether each finger curls through its measurement frame's pole: its first
        phalanx flexes (toward its rest -Y) within :data:`IN_PLANE_FLEXION` of that frame's
        Y-Z plane (see ``kernels.ik_fingers._finger_yaw_pitch``)."""
        flexing = np.einsum("fji,fj->fi", self.measure, -self.rest_local[:, 0, :, 1])
        return np.abs(flexing[:, 0]) < IN_PLANE_FLEXION

    @cached_property
    def kernel_arrays(self) -> tuple[Array, ...]:
        """The chains' arrays as the compiled finger kernels take them (built once)."""
        return kernels.chain_arrays(self.rest_local, self.lengths, self.measure, self.yaw_sign,
                                    self.limits, self.eq3_terms, self.through_pole)


def finger_tips_from_flexion(chains: FingerChains, metacarpals: Array, bases: Array,
                             alpha: Array, base_pitch: Array | None = None
                             ) -> tuple[Array, Array]:
    """Phalanx world rotations (..., F, 3, 3, 3) and tips (..., F, 3) with the two distal
    joints flexed by ``alpha`` (..., F) and, optionally, the base flexed by ``base_pitch``.
    ``metacarpals`` (..., F, 3, 3) world rotations, ``bases`` (..., F, 3) positions."""
    return kernels.finger_tips_from_flexion(chains.kernel_arrays, metacarpals, bases, alpha,
                                            base_pitch)

def solve_fingers(chains: FingerChains, metacarpals: Array, bases: Array,
                  targets: Array) -> tuple[Array, Array]:
    """Flexion by Eq. 3, then realignment (Appendix D) of F fingers onto tip ``targets``
    (..., F, 3). Returns phalanx world rotations (..., F, 3, 3, 3) and the tips reached
    (..., F, 3). The target's yaw and pitch seen from the base in the measurement frame are
    capped; the rotation taking the flexed tip's direction onto the capped target direction is
    applied at the base and carried down the chain."""
    return kernels.solve_fingers(chains.kernel_arrays, metacarpals, bases, targets)

def finger_rotations(chains: FingerChains, metacarpals: Array, bases: Array,
                     targets: Array) -> Array:
    """:func:`solve_fingers`' phalanx rotations (..., F, 3, 3, 3) alone, for a caller that
    needs not the tips they reach."""
    return kernels.solve_fingers(chains.kernel_arrays, metacarpals, bases, targets)[0]

# -------------------------------------------------------------------------------- spine


def bent_spine(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
               bend: Array) -> tuple[Array, Array]:
    """A spine bent uniformly: every vertebra turned by the same rotation bend / N relative to
    its rest orientation, so that the curvature added to the rest curve is uniform (the
    uniform-curvature arc when the rest spine is straight).

    ``pelvis_delta`` (F, 3, 3) the pelvis's world rotation times its rest rotation's transpose;
    ``spine_root`` (F, 3); ``rest_rot`` (N, 3, 3) the vertebrae's world rest rotations;
    ``lengths`` (N,) or (F, N); ``bend`` (F, 3) the total rotation vector in the pelvis's
    rest-aligned axes. Returns world rotations (F, N, 3, 3) and joints (F, N + 1, 3)."""
    return kernels.bent_spine(pelvis_delta, spine_root, rest_rot, lengths, bend)

def solve_spine_bend(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
                     end: Array, shoulder_line: Array, rest_line: Array, clavicle_vertebra: int,
                     iterations: int = 8) -> Array:
    """The uniform bend (F, 3) (see :func:`bent_spine`) whose spine ends nearest ``end``
    (F, 3) while its clavicle vertebra carries the rest shoulder line ``rest_line`` (3,) onto
    the measured unit ``shoulder_line`` (F, 3) (which fixes the twist). Gauss-Newton with
    finite differences, damped, a fixed number of iterations (every frame the same work); the
    line residual is weighted as a 0.3 m lever."""
    return kernels.solve_spine_bend(pelvis_delta, spine_root, rest_rot, lengths, end,
                                    shoulder_line, rest_line, clavicle_vertebra, iterations)
