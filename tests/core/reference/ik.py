"""The numpy reference of the IK kernels (``core/kernels/ik*.py``): the same formulas in
whole-array numpy, written for reading (Appendices D, E), which the agreement tests hold the
kernels to (to rounding, and to 1e-9 where the spine's finite differences amplify it).
Arrays with leading batch axes ``...`` throughout; the data types and constants are the
production module's.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.retarget.ik import (
    EQ3_CLAMP,
    FINGER_FLEXION_CAP,
    SOFT_REACH,
    SWIVEL_NEAR,
    YAW_POLE_FADE,
    FingerChains,
    LimbSolution,
    _eq3_terms,
    cross3,
)

Array = NDArray[np.float64]


def rotation_about(axis: ArrayLike, angle: ArrayLike) -> Array:
    """``ik.rotation_about`` in numpy (see its docstring)."""
    k, turning = _unit_axes(axis)
    return _rodrigues(k, turning, angle)


def _rodrigues(k: Array, turning: NDArray[np.bool_] | bool, angle: ArrayLike) -> Array:
    """:func:`rotation_about` of unit axes ``k`` (..., 3) (zero where ``turning`` (..., 1) is
    False; True: none is)."""
    theta = np.asarray(angle, dtype=np.float64)
    shape = tf.broadcast_shape(k.shape[:-1], theta.shape)
    c, s = np.cos(theta), np.sin(theta)
    # k k^T (1 - cos) + cos I + sin [k]x: the cosine on the diagonal and sin k, signed, off it
    # gathered from (cos, sin k) in one indexing, then one sum per entry (the same products,
    # each entry the same single addition: x + (-y) is x - y)
    terms = np.empty((*shape, 4))
    terms[..., 0] = c
    np.multiply(k, s[..., None], out=terms[..., 1:])
    out = k[..., :, None] * k[..., None, :] * (1.0 - c)[..., None, None]
    out += (terms[..., _RODRIGUES_TERMS] * _RODRIGUES_SIGNS).reshape(*shape, 3, 3)
    if turning is not True:
        # a zero axis turns nothing (Rodrigues' k k^T term vanishes with it, the cosine must too)
        zero = np.broadcast_to(~turning[..., 0], shape)
        if zero.any():
            out[zero] = np.eye(3)
    return out


_RODRIGUES_TERMS = np.array([0, 3, 2, 3, 0, 1, 2, 1, 0])
"""Row-major, which of (cos, sin k_x, sin k_y, sin k_z) each entry of cos I + sin [k]x is."""
_RODRIGUES_SIGNS = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])


def _unit_axes(axis: ArrayLike) -> tuple[Array, NDArray[np.bool_] | bool]:
    """``transforms.normalized(axis)`` (..., 3) and which axes (..., 1) were long enough to
    normalise (True: every one; the others are zero)."""
    v = np.asarray(axis, dtype=np.float64)
    x, y, z = v[..., 0:1], v[..., 1:2], v[..., 2:3]
    norms = np.sqrt(x * x + y * y + z * z)
    long_enough = norms > tf.UNIT_EPSILON
    if long_enough.all():
        return v / norms, True
    return np.divide(v, norms, out=np.zeros(v.shape), where=long_enough), long_enough


def rotation_from_axes_zx(z_axis: Array, x_hint: Array) -> Array:
    """``ik.rotation_from_axes_zx`` in numpy (see its docstring)."""
    z = tf.normalized(z_axis)
    x_raw = np.asarray(x_hint, dtype=np.float64)
    x = tf.normalized(x_raw - np.add.reduce(x_raw * z, axis=-1, keepdims=True) * z)
    out = np.empty((*x.shape, 3))
    out[..., 0] = x
    out[..., 1] = cross3(z, x)
    out[..., 2] = z
    return out


def rotation_between(from_vectors: Array, to_vectors: Array) -> Array:
    """``transforms.rotation_between`` (the smallest rotation (..., 3, 3) taking direction
    ``from_vectors`` onto ``to_vectors`` (..., 3); opposite directions turn by pi about an axis
    orthogonal to ``from_vectors``), built by :func:`rotation_about`: fewer array
    operations, equal to rounding."""
    return _rotation_between(tf.normalized(from_vectors), tf.normalized(to_vectors))


def _rotation_between(a: Array, b: Array) -> Array:
    """:func:`rotation_between` of unit directions ``a`` and ``b`` (..., 3)."""
    axis = cross3(a, b)
    sin = _norm(axis)
    cos = np.add.reduce(a * b, axis=-1)
    angle = np.arctan2(sin, cos)
    weak = sin < 1e-12
    if not weak.any():
        # the axis's length is its sine: normalised as rotation_about would, without taking
        # it again (the same sum in the same order)
        norms = sin[..., None]
        turning = norms > tf.UNIT_EPSILON
        if turning.all():
            return _rodrigues(axis / norms, True, angle)
        return rotation_about(axis, angle)
    fallback = cross3(a, np.array([1.0, 0.0, 0.0]))
    tiny = np.linalg.norm(fallback, axis=-1, keepdims=True) < 1e-6
    fallback = np.where(tiny, cross3(a, np.array([0.0, 1.0, 0.0])), fallback)
    axis = np.where(weak[..., None], fallback, axis)
    return rotation_about(axis, angle)


def _norm(v: Array) -> Array:
    """Lengths (...) of vectors (..., 3): ``np.linalg.norm(v, axis=-1)``'s sum in its order,
    without its set-up."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)



# ------------------------------------------------------------------------------- Eq. 3


def finger_flexion_from_distance(l1: ArrayLike, l2: ArrayLike, l3: ArrayLike,
                                 d: ArrayLike) -> Array:
    """``ik.finger_flexion_from_distance`` in numpy (see its docstring)."""
    l1, l2, l3, d = (np.asarray(v, dtype=np.float64) for v in (l1, l2, l3, d))
    return _eq3_flexion(_eq3_terms(l1, l2, l3), d)


def _eq3_flexion(terms: tuple[Array, ...], d: Array) -> Array:
    """:func:`finger_flexion_from_distance` from :func:`_eq3_terms` of the lengths."""
    b2, a4, minus_b, a2, c1 = terms
    c = c1 - d * d
    delta = np.maximum(b2 - a4 * c, 0.0)
    x1 = (minus_b - np.sqrt(delta)) / a2
    alpha = np.pi - np.arccos(np.clip(x1, -EQ3_CLAMP, EQ3_CLAMP))
    alpha = np.where(x1 <= -EQ3_CLAMP, 0.0, alpha)
    return np.minimum(alpha, FINGER_FLEXION_CAP)


def finger_eq3_roots(l1: float, l2: float, l3: float, d: float) -> tuple[float, float]:
    """Both roots (smaller, larger) of Eq. 3's quadratic: for tests and diagnostics."""
    a = 4.0 * l1 * l3
    b = -2.0 * (l1 + l3) * l2
    c = l1 * l1 + l2 * l2 + l3 * l3 - 2.0 * l1 * l3 - d * d
    s = np.sqrt(max(b * b - 4.0 * a * c, 0.0))
    return (-b - s) / (2.0 * a), (-b + s) / (2.0 * a)


# ---------------------------------------------------------------------------- Eq. 5 - 8


def two_bone_flexion(l1: ArrayLike, l2: ArrayLike, d: ArrayLike) -> Array:
    """``ik.two_bone_flexion`` in numpy (see its docstring)."""
    l1, l2, d = (np.asarray(v, dtype=np.float64) for v in (l1, l2, d))
    cos_a = (l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2)
    inner = np.pi - np.arccos(np.clip(cos_a, -1.0, 1.0))
    return np.where(cos_a >= 1.0, np.pi, np.where(cos_a <= -1.0, 0.0, inner))


def swivel_blend(r: ArrayLike) -> Array:
    """``ik.swivel_blend`` in numpy (see its docstring)."""
    return np.clip((np.asarray(r, dtype=np.float64) - SWIVEL_NEAR) * 10.0, 0.0, 1.0)


def _wrap(angle: Array) -> Array:
    """Angles (...) wrapped into (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def signed_angle_about(axis: Array, a: Array, b: Array) -> Array:
    """Angle (...) in (-pi, pi] turning the projection of ``a`` onto the plane normal to unit
    ``axis`` into that of ``b``, right-hand about ``axis``; 0 where either projection
    vanishes."""
    return _angle_between_across(axis, _across(axis, a), _across(axis, b))


def _across(axis: Array, v: Array) -> Array:
    """The part (..., 3) of vectors ``v`` (..., 3) orthogonal to unit ``axis`` (..., 3)."""
    return v - np.add.reduce(v * axis, axis=-1, keepdims=True) * axis


def _angle_between_across(axis: Array, pa: Array, pb: Array) -> Array:
    """:func:`signed_angle_about` from the projections ``pa``, ``pb`` (..., 3) (:func:`_across`)."""
    sin = np.add.reduce(cross3(pa, pb) * axis, axis=-1)
    cos = np.add.reduce(pa * pb, axis=-1)
    return np.arctan2(sin, cos)


def soft_reach(d: ArrayLike, length: ArrayLike, softness: float = SOFT_REACH) -> Array:
    """``ik.soft_reach`` in numpy (see its docstring)."""
    d = np.asarray(d, dtype=np.float64)
    length = np.asarray(length, dtype=np.float64)
    band = softness * length
    start = length - band
    soft = length - band * np.exp(-(d - start) / np.where(band > 0, band, 1.0))
    return np.where(d > start, soft, d)


def solve_two_bone(root: Array, upper: Array, l1: ArrayLike, l2: ArrayLike, target: Array,
                   pole: Array, reference: Array) -> LimbSolution:
    """``ik.solve_two_bone`` in numpy (see its docstring)."""
    l1 = np.asarray(l1, dtype=np.float64)
    l2 = np.asarray(l2, dtype=np.float64)
    to_target = target - root
    d = soft_reach(_norm(to_target), l1 + l2)
    alpha = two_bone_flexion(l1, l2, d)
    hinge = upper[..., :, 0]
    lower = rotation_about(hinge, alpha) @ upper
    reach = l1[..., None] * upper[..., :, 2] + l2[..., None] * lower[..., :, 2]
    axis = tf.normalized(to_target)
    align = _rotation_between(tf.normalized(reach), axis)
    upper = align @ upper
    lower = align @ lower
    # The middle joint lies off the axis toward axis x hinge (a positive flexion about the
    # hinge bends the lower bone to the upper's -Y): beta is taken from that direction
    # rather than from the middle joint's own offset, the same direction while the limb is
    # bent, which near straight or folded flat shrinks to a rounding residue (a target twice
    # the limb's length away leaves it at e-12 of the length) and would turn the limb at
    # random about its axis.
    hinge = upper[..., :, 0]
    bend = cross3(axis, hinge)
    # the pole's offset from the axis both gives beta and, by its length, the blend's t
    pole_offset = _across(axis, pole - root)
    beta = _angle_between_across(axis, bend, pole_offset)
    gamma = signed_angle_about(axis, hinge, reference)
    t = swivel_blend(_norm(pole_offset))
    # delta = t beta + (1 - t) gamma, blended along the shorter way from gamma to beta: both
    # are angles mod 2 pi, and a plain average of pi - e and -pi + e would turn the wrong way.
    delta = gamma + t * _wrap(beta - gamma)
    swivel = rotation_about(axis, delta)
    upper = swivel @ upper
    lower = swivel @ lower
    middle = root + l1[..., None] * upper[..., :, 2]
    return LimbSolution(upper, lower, middle, middle + l2[..., None] * lower[..., :, 2])


# ------------------------------------------------------------------------- rigid frames


def rigid_fit(local: Array, world: Array) -> tuple[Array, Array]:
    """``ik.rigid_fit`` in numpy (see its docstring)."""
    # the centroids: np.mean's sum and division, without its wrapper
    lc = np.add.reduce(local, axis=-2, keepdims=True) / local.shape[-2]
    wc = np.add.reduce(world, axis=-2, keepdims=True) / world.shape[-2]
    h = np.swapaxes(local - lc, -1, -2) @ (world - wc)
    u, _, vt = np.linalg.svd(h)
    det = np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2))
    fix = np.ones((*det.shape, 3))
    fix[..., 2] = np.sign(det) + (det == 0)
    rot = np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))
    trans = wc[..., 0, :] - np.einsum("...ij,...j->...i", rot, lc[..., 0, :])
    return rot, trans


# ------------------------------------------------------------------------------ fingers


def finger_yaw_pitch(directions: Array, lean: Array, through_pole: NDArray[np.bool_]
                     ) -> tuple[Array, Array, Array]:
    """Yaw (about +Y) and pitch (about +X, positive toward -Y) (...) of unit directions
    (..., 3) seen from a finger's base in its measurement frame (+Z the extended finger), and
    their distance (...) from the Y axis.

    The thumb (``through_pole`` (...) False) flexes out of that frame's Y-Z plane and curls
    its tip sideways, round toward +-X: its directions are read d = Ry(yaw) Rx(pitch) Z with
    yaw from the whole circle and pitch in [-pi/2, pi/2]. The other fingers flex in the
    plane, but for a small ``lean`` (...) out of it (the sine of the flexed tip's angle from
    the plane, from a rest pose whose phalanges roll a little), and curl their tips through
    -Y, under the base, and on behind it, where that reading's yaw flips by half a turn and
    its pitch folds back. They are read d = Ry(yaw) Rx(pitch) (lean, 0, sqrt(1 - lean^2)),
    yaw within a quarter turn and pitch in (-pi, pi], growing on past 90 degrees: the
    finger's own flexed tip, turned at its base by pitch alone, has yaw 0, and the two
    readings of a tip meet where it passes the pole. (Nearer the pole than the lean, no pitch
    reaches the direction: the pitch nearest it is taken.) With no lean and ahead of the base
    the two readings agree, to rounding."""
    x, y, z = directions[..., 0], directions[..., 1], directions[..., 2]
    across2 = x * x + z * z
    ahead = np.where(through_pole & (z < 0.0), -1.0, 1.0)
    # (lean, q): the finger's pitched tip seen along Y, q its part along +Z
    q = ahead * np.sqrt(np.maximum(across2 - lean * lean, 0.0))
    yaw = np.arctan2(q * x - lean * z, lean * x + q * z)
    return yaw, np.arctan2(-y, q), np.sqrt(across2)


def yaw_faded_at_pole(yaw: Array, across: Array) -> Array:
    """``yaw`` (...) faded to 0 as ``across`` (...), the direction's distance from the Y axis,
    falls below :data:`YAW_POLE_FADE` (smoothstep: no kink where the fade starts)."""
    t = np.minimum(across / YAW_POLE_FADE, 1.0)
    return yaw * (t * t * (3.0 - 2.0 * t))


def capped_pitch(pitch: Array, low: Array, high: Array) -> Array:
    """Pitch angles (...) clamped to [``low``, ``high``] round the circle: an angle outside
    goes to the nearer end, half a turn from the range's middle deciding which, so that a
    fingertip curling on past the cap (under and behind its base: beyond 90 degrees, and
    beyond 180 where the last phalanx is the longest) stays at the cap rather than flipping
    to the other end. Within [-pi/2, pi/2] this is the plain clamp for the caps of
    :data:`FINGER_LIMITS` and :data:`THUMB_LIMITS`."""
    middle = 0.5 * (low + high)
    return np.clip(middle + _wrap(pitch - middle), low, high)


def yaw_pitch_matrix(yaw: Array, pitch: Array) -> Array:
    """Ry(yaw) @ Rx(pitch) (..., 3, 3)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    # the product written out: every entry is a single product (the others are zeros), so
    # this is exactly the matrix product of the two, without building either
    out = np.empty((*np.shape(cy), 3, 3))
    out[..., 0, 0] = cy
    out[..., 0, 1] = sy * sp
    out[..., 0, 2] = sy * cp
    out[..., 1, 0] = 0.0
    out[..., 1, 1] = cp
    out[..., 1, 2] = -sp
    out[..., 2, 0] = -sy
    out[..., 2, 1] = cy * sp
    out[..., 2, 2] = cy * cp
    return out


def finger_tips_from_flexion(chains: FingerChains, metacarpals: Array, bases: Array,
                             alpha: Array, base_pitch: Array | None = None
                             ) -> tuple[Array, Array]:
    """``ik.finger_tips_from_flexion`` in numpy (see its docstring)."""
    r1 = metacarpals @ chains.rest_local[:, 0]
    if base_pitch is not None:
        r1 = r1 @ _rx(base_pitch)  # (no base flexion turns by the identity: nothing to do)
    flex = _rx(alpha)
    rots = np.empty((*r1.shape[:-2], 3, 3, 3))
    rots[..., 0, :, :] = r1
    rots[..., 1, :, :] = r1 @ chains.rest_local[:, 1] @ flex
    rots[..., 2, :, :] = rots[..., 1, :, :] @ chains.rest_local[:, 2] @ flex
    tips = bases + _chain_reach(chains.lengths, rots)
    return rots, tips


def _chain_reach(lengths: Array, rots: Array) -> Array:
    """sum_k lengths[f, k] * (Z axis of phalanx k) (..., F, 3), from ``lengths`` (F, 3) and
    phalanx rotations (..., F, 3, 3, 3), written out (no einsum set-up per call)."""
    z = rots[..., :, 2]  # (..., F, 3 phalanges, 3)
    return (lengths[:, 0:1] * z[..., 0, :] + lengths[:, 1:2] * z[..., 1, :]
            + lengths[:, 2:3] * z[..., 2, :])


def solve_fingers(chains: FingerChains, metacarpals: Array, bases: Array,
                  targets: Array) -> tuple[Array, Array]:
    """``ik.solve_fingers`` in numpy (see its docstring)."""
    rots = finger_rotations(chains, metacarpals, bases, targets)
    return rots, bases + _chain_reach(chains.lengths, rots)


def finger_rotations(chains: FingerChains, metacarpals: Array, bases: Array,
                     targets: Array) -> Array:
    """``ik.finger_rotations`` in numpy (see its docstring)."""
    reach = targets - bases
    x, y, z = reach[..., 0], reach[..., 1], reach[..., 2]
    alpha = _eq3_flexion(chains.eq3_terms, np.sqrt(x * x + y * y + z * z))
    rots, tips = finger_tips_from_flexion(chains, metacarpals, bases, alpha)
    frame = metacarpals @ chains.measure
    to_local = np.swapaxes(frame, -1, -2)
    want = tf.normalized(np.einsum("...ij,...j->...i", to_local, reach))
    have = tf.normalized(np.einsum("...ij,...j->...i", to_local, tips - bases))
    # the target's direction and the flexed tip's, side by side on a leading axis of 2 (the
    # same elementwise work as one after the other), read alike, leaning as the flexed tip
    # does: the turn is the target's capped yaw and pitch after the tip's own undone
    pole = chains.through_pole
    lean = np.where(pole, have[..., 0], 0.0)
    yaw, pitch, across = finger_yaw_pitch(np.stack([want, have]), lean, pole)
    lim = chains.limits
    yaw[0] = np.clip(yaw[0] * chains.yaw_sign, lim[:, 0], lim[:, 1]) * chains.yaw_sign
    yaw[0] = yaw_faded_at_pole(yaw[0], across[0])
    pitch[0] = capped_pitch(pitch[0], lim[:, 2], lim[:, 3])
    turns = yaw_pitch_matrix(yaw, pitch)
    turn = turns[0] @ np.swapaxes(turns[1], -1, -2)
    world_turn = frame @ turn @ to_local
    return world_turn[..., None, :, :] @ rots


def _rx(angle: Array) -> Array:
    """Rotations (..., 3, 3) by ``angle`` (...) about +X."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((*np.shape(c), 3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1] = c
    out[..., 1, 2] = -s
    out[..., 2, 1] = s
    out[..., 2, 2] = c
    return out


# -------------------------------------------------------------------------------- spine


def _spine_turns(bend: Array, n: int) -> Array:
    """The per-vertebra turns (F, N, 3, 3) of a uniform bend (F, 3): vertebra k (1-based) turned
    by k / N of it. :func:`rotation_about` of the bend's axis by those angles (Rodrigues,
    k k^T (1 - cos) + cos I + sin [k]x), with the axis normalised once per frame rather than
    once per vertebra and each term one whole-array product: the same values (adding sin
    times -k is subtracting sin times k, and the zeros of I and [k]x add nothing)."""
    x, y, z = bend[:, 0:1], bend[:, 1:2], bend[:, 2:3]
    angle = np.sqrt(x * x + y * y + z * z)  # (F, 1), np.linalg.norm's sum in its order
    turning = angle > tf.UNIT_EPSILON
    every = turning.all()
    unit = bend / angle if every else np.divide(bend, angle, out=np.zeros(bend.shape),
                                                where=turning)
    theta = angle * _counts(n) / n  # (F, N)
    c, s = np.cos(theta)[..., None, None], np.sin(theta)[..., None, None]
    outer = unit[:, None, :, None] * unit[:, None, None, :]  # (F, 1, 3, 3)
    skew = (unit @ _SKEW_BASIS).reshape(-1, 1, 3, 3)
    out = outer * (1.0 - c) + c * _IDENTITY + s * skew
    if not every:
        # a zero axis turns nothing
        out[~turning[:, 0]] = _IDENTITY
    return out


@lru_cache(maxsize=8)
def _counts(n: int) -> Array:
    """1, 2, ..., n (n,) as floats (built once: every Gauss-Newton step asks)."""
    return np.arange(1, n + 1, dtype=np.float64)


_IDENTITY = np.eye(3)
_SKEW_BASIS = np.zeros((3, 9))
"""``k @ _SKEW_BASIS`` is the cross-product matrix [k]x, row-major (its entries are 0, 1, -1)."""
_SKEW_BASIS[2, 1], _SKEW_BASIS[1, 2], _SKEW_BASIS[2, 3] = -1.0, 1.0, 1.0
_SKEW_BASIS[0, 5], _SKEW_BASIS[1, 6], _SKEW_BASIS[0, 7] = -1.0, -1.0, 1.0


def bent_spine(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
               bend: Array) -> tuple[Array, Array]:
    """``ik.bent_spine`` in numpy (see its docstring)."""
    f, n = bend.shape[0], rest_rot.shape[0]
    world = pelvis_delta[:, None] @ _spine_turns(bend, n) @ rest_rot
    steps = np.asarray(lengths, dtype=np.float64)[..., None] * world[..., :, 2]
    joints = np.empty((f, n + 1, 3))
    joints[:, 0] = spine_root
    np.cumsum(steps, axis=1, out=joints[:, 1:])
    joints[:, 1:] += spine_root[:, None]
    return world, joints


def _bent_spine_end(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
                    bend: Array) -> tuple[Array, Array]:
    """:func:`bent_spine`'s last joint (F, 3) and its per-vertebra turns (F, N, 3, 3), the
    same arithmetic without assembling every joint: what the bend's solver needs."""
    turns = _spine_turns(bend, rest_rot.shape[0])
    world = pelvis_delta[:, None] @ turns @ rest_rot
    steps = lengths[..., None] * world[..., :, 2]
    # the last of the running sums alone (the same sequential sum over the vertebrae)
    return spine_root + np.add.reduce(steps, axis=1), turns


def solve_spine_bend(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
                     end: Array, shoulder_line: Array, rest_line: Array, clavicle_vertebra: int,
                     iterations: int = 8) -> Array:
    """``ik.solve_spine_bend`` in numpy (see its docstring)."""
    f = spine_root.shape[0]
    n = rest_rot.shape[0]
    bend = np.zeros((f, 3))
    h = 1e-6
    lever = 0.3
    # The residual at the bend and at its three finite-difference neighbours is evaluated in
    # one call over 4 F stacked frames (a few dozen array operations instead of four times as
    # many); each stacked block is computed exactly as a call of its own would.
    delta4 = np.concatenate([pelvis_delta] * 4)
    root4 = np.concatenate([spine_root] * 4)
    lengths_ = np.asarray(lengths, dtype=np.float64)
    lengths4 = np.concatenate([lengths_] * 4) if lengths_.ndim == 2 else lengths_
    end4 = np.concatenate([end] * 4)
    line4 = np.concatenate([shoulder_line] * 4)
    offsets = np.concatenate([np.zeros((1, 3)), h * np.eye(3)])[:, None, :]  # (4, 1, 3)
    damping = 1e-9 * np.eye(3)
    own_vertebra = 1 <= clavicle_vertebra <= n
    stacked = np.empty((4, f, 3))
    res = np.empty((4 * f, 6))

    def residual(b: Array) -> Array:
        spine_end, turns = _bent_spine_end(delta4, root4, rest_rot, lengths4, b)
        if own_vertebra:
            # the clavicle vertebra's turn is among the spine's own (the same angle k / N)
            turn = turns[:, clavicle_vertebra - 1]
        else:
            turn = rotation_about(b, np.linalg.norm(b, axis=-1) * clavicle_vertebra / n)
        line = delta4 @ turn @ rest_line
        np.subtract(end4, spine_end, out=res[:, :3])
        np.multiply(lever, line4 - line, out=res[:, 3:])
        return res

    for _ in range(iterations):
        np.add(bend, offsets, out=stacked)
        r = residual(stacked.reshape(4 * f, 3)).reshape(4, f, 6)
        base = r[0]
        jac = ((base - r[1:]) / h).transpose(1, 2, 0)  # (F, 6, 3): d(model)/d(bend)
        jtj = np.swapaxes(jac, -1, -2) @ jac + damping
        step = np.linalg.solve(jtj, np.einsum("fji,fj->fi", jac, base)[..., None])[..., 0]
        bend += np.clip(step, -0.5, 0.5)  # a bend beyond a half turn is no spine
    return bend
