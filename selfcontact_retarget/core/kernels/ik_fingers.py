"""Compiled kernels of the fingers (Appendix D): the chain flexed by Eq. 3 and realigned onto
its tip target, its yaw and pitch capped in the measurement frame.

Hand by hand, with one leading batch axis N and the fingers F; the wrappers of ``kernels.ik``
bring the callers' shapes to it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit
from .linalg import _matmul33, _unit3, _wrap_angle

Array = NDArray[np.float64]

_jit = jit

FINGER_FLEXION_CAP = np.pi / 2
"""Largest flexion (radians) of a finger's two distal joints (Appendix D); ``ik`` and the
reconstruction use it from here."""

YAW_POLE_FADE = math.sin(math.radians(10.0))
"""Within this angle's sine of +-Y (straight into the palm or out of its back, seen from a
finger's base) a tip target's yaw fades to 0, smoothly (smoothstep: no kink where the fade
starts), reaching it at the pole: near the pole the yaw is the angle of the target's offset
across the finger, a few millimetres or a rounding residue, which sweeps through half a turn
as a fist's tip passes under the base."""


EQ3_CLAMP = 0.9999
"""Eq. 3 clamps the cosine root to [-0.9999, 0.9999] before the arccos."""


@_jit
def eq3_flexion1(b2: float, a4: float, minus_b: float, a2: float, c1: float,
                 d: float) -> float:
    """``ik.finger_flexion_from_distance`` of one finger from Eq. 3's length terms (b^2, 4 a,
    -b, 2 a, c1; ``ik.FingerChains.eq3_terms``) and its base-to-tip distance ``d``: the
    smaller root, clamped, 0 at the extended end, at most :data:`FINGER_FLEXION_CAP`."""
    c = c1 - d * d
    delta = max(b2 - a4 * c, 0.0)
    x1 = (minus_b - math.sqrt(delta)) / a2
    bent = math.pi - math.acos(min(max(x1, -EQ3_CLAMP), EQ3_CLAMP))
    return 0.0 if x1 <= -EQ3_CLAMP else min(bent, FINGER_FLEXION_CAP)


@_jit
def eq3_flexion_kernel(terms: Array, d: Array, out: Array) -> None:
    """:func:`eq3_flexion1` of (N,) fingers: ``terms`` (5, N), ``d`` (N,), into ``out``."""
    for n in range(d.shape[0]):
        out[n] = eq3_flexion1(terms[0, n], terms[1, n], terms[2, n], terms[3, n], terms[4, n],
                              d[n])


@_jit
def _rx33(angle: float, out: Array) -> None:
    c = math.cos(angle)
    s = math.sin(angle)
    out[0, 0], out[0, 1], out[0, 2] = 1.0, 0.0, 0.0
    out[1, 0], out[1, 1], out[1, 2] = 0.0, c, -s
    out[2, 0], out[2, 1], out[2, 2] = 0.0, s, c


@_jit
def _flex_finger(meta: Array, rest_local: Array, lengths: Array, base: Array, alpha: float,
                 base_pitch: float, pitched: bool, flex: Array, scratch: Array, rots: Array,
                 tip: Array) -> None:
    """One finger of ``ik.finger_tips_from_flexion``: metacarpal rotation ``meta`` (3, 3), its
    ``rest_local`` (3, 3, 3) and ``lengths`` (3,), ``base`` (3,); phalanx rotations
    (3, 3, 3) into ``rots``, the tip (3,) into ``tip``."""
    if pitched:
        _matmul33(meta, rest_local[0], scratch)
        _rx33(base_pitch, flex)
        _matmul33(scratch, flex, rots[0])
    else:
        _matmul33(meta, rest_local[0], rots[0])
    _rx33(alpha, flex)
    _matmul33(rots[0], rest_local[1], scratch)
    _matmul33(scratch, flex, rots[1])
    _matmul33(rots[1], rest_local[2], scratch)
    _matmul33(scratch, flex, rots[2])
    _chain_tip(lengths, base, rots, tip)


@_jit
def _chain_tip(lengths: Array, base: Array, rots: Array, tip: Array) -> None:
    """``base`` plus each phalanx's length along its +Z (the sum in the reference's order)."""
    for i in range(3):
        tip[i] = base[i] + (lengths[0] * rots[0, i, 2] + lengths[1] * rots[1, i, 2]
                            + lengths[2] * rots[2, i, 2])


@_jit
def finger_chain_kernel(rest_local: Array, lengths: Array, metacarpals: Array, bases: Array,
                        alpha: Array, base_pitch: Array, pitched: bool, rots: Array,
                        tips: Array) -> None:
    """``ik.finger_tips_from_flexion``: ``rest_local`` (F, 3, 3, 3), ``lengths`` (F, 3),
    ``metacarpals`` (N, F, 3, 3), ``bases`` (N, F, 3), ``alpha`` and (when ``pitched``)
    ``base_pitch`` (N, F); phalanx rotations (N, F, 3, 3, 3) into ``rots``, tips (N, F, 3)
    into ``tips``."""
    flex = np.empty((3, 3))
    scratch = np.empty((3, 3))
    for n in range(metacarpals.shape[0]):
        for f in range(rest_local.shape[0]):
            _flex_finger(metacarpals[n, f], rest_local[f], lengths[f], bases[n, f],
                         alpha[n, f], base_pitch[n, f], pitched, flex, scratch, rots[n, f],
                         tips[n, f])


@_jit
def _yaw_pitch_matrix33(yaw: float, pitch: float, out: Array) -> None:
    """Ry(yaw) @ Rx(pitch) into ``out`` (3, 3)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    out[0, 0], out[0, 1], out[0, 2] = cy, sy * sp, sy * cp
    out[1, 0], out[1, 1], out[1, 2] = 0.0, cp, -sp
    out[2, 0], out[2, 1], out[2, 2] = -sy, cy * sp, cy * cp


@_jit
def _finger_yaw_pitch(d: Array, lean: float, through_pole: bool) -> tuple[float, float, float]:
    """Yaw (about +Y) and pitch (about +X, positive toward -Y) of one unit direction ``d``
    (3,) seen from a finger's base in its measurement frame (+Z the extended finger), and its
    distance from the Y axis.

    The thumb (``through_pole`` False) flexes out of that frame's Y-Z plane and curls its tip
    sideways, round toward +-X: its directions are read d = Ry(yaw) Rx(pitch) Z with yaw from
    the whole circle and pitch in [-pi/2, pi/2]. The other fingers flex in the plane, but for
    a small ``lean`` out of it (the sine of the flexed tip's angle from the plane, from a rest
    pose whose phalanges roll a little), and curl their tips through -Y, under the base, and
    on behind it, where that reading's yaw flips by half a turn and its pitch folds back. They
    are read d = Ry(yaw) Rx(pitch) (lean, 0, sqrt(1 - lean^2)), yaw within a quarter turn and
    pitch in (-pi, pi], growing on past 90 degrees: the finger's own flexed tip, turned at its
    base by pitch alone, has yaw 0, and the two readings of a tip meet where it passes the
    pole. (Nearer the pole than the lean, no pitch reaches the direction: the pitch nearest it
    is taken.) With no lean and ahead of the base the two readings agree, to rounding."""
    across2 = d[0] * d[0] + d[2] * d[2]
    q = math.sqrt(max(across2 - lean * lean, 0.0))
    if through_pole and d[2] < 0.0:
        q = -q
    yaw = math.atan2(q * d[0] - lean * d[2], lean * d[0] + q * d[2])
    return yaw, math.atan2(-d[1], q), math.sqrt(across2)


@_jit
def _local_direction(frame: Array, v: Array, out: Array) -> None:
    """out = normalized(frame^T v)."""
    for i in range(3):
        out[i] = frame[0, i] * v[0] + frame[1, i] * v[1] + frame[2, i] * v[2]
    _unit3(out)


@_jit
def finger_rotations_kernel(rest_local: Array, lengths: Array, measure: Array,
                            yaw_sign: Array, limits: Array, eq3: Array, through_pole: Array,
                            metacarpals: Array, bases: Array, targets: Array, rots: Array,
                            tips: Array) -> None:
    """``ik.solve_fingers``: ``rest_local`` (F, 3, 3, 3), ``lengths`` (F, 3), ``measure``
    (F, 3, 3), ``yaw_sign`` (F,), ``limits`` (F, 4), ``eq3`` (5, F) Eq. 3's length terms,
    ``through_pole`` (F,) 1.0 where ``ik.FingerChains.through_pole``; ``metacarpals``
    (N, F, 3, 3), ``bases``, ``targets`` (N, F, 3); phalanx rotations (N, F, 3, 3, 3) into
    ``rots`` and the tips they reach (N, F, 3) into ``tips``."""
    frame = np.empty((3, 3))
    want_turn = np.empty((3, 3))
    have_turn = np.empty((3, 3))
    turn = np.empty((3, 3))
    scratch = np.empty((3, 3))
    world_turn = np.empty((3, 3))
    flexed = np.empty((3, 3, 3))
    flexed_tip = np.empty(3)
    reach = np.empty(3)
    want = np.empty(3)
    have = np.empty(3)
    for n in range(metacarpals.shape[0]):
        for f in range(rest_local.shape[0]):
            for i in range(3):
                reach[i] = targets[n, f, i] - bases[n, f, i]
            d = math.sqrt(reach[0] * reach[0] + reach[1] * reach[1] + reach[2] * reach[2])
            # Eq. 3
            alpha = eq3_flexion1(eq3[0, f], eq3[1, f], eq3[2, f], eq3[3, f], eq3[4, f], d)
            _flex_finger(metacarpals[n, f], rest_local[f], lengths[f], bases[n, f], alpha,
                         0.0, False, turn, scratch, flexed, flexed_tip)
            _matmul33(metacarpals[n, f], measure[f], frame)
            _local_direction(frame, reach, want)
            for i in range(3):
                reach[i] = flexed_tip[i] - bases[n, f, i]
            _local_direction(frame, reach, have)
            # both directions read by _finger_yaw_pitch, leaning as the flexed tip does; the
            # target's yaw capped and faded at the pole, its pitch capped round the circle: an
            # angle outside the caps goes to the nearer end, half a turn from the range's
            # middle deciding which, so that a fingertip curling on past the cap stays at the
            # cap rather than flipping to the other end
            pole = through_pole[f] > 0.5
            lean = have[0] if pole else 0.0
            yaw, pitch, across = _finger_yaw_pitch(want, lean, pole)
            sign = yaw_sign[f]
            yaw = min(max(yaw * sign, limits[f, 0]), limits[f, 1]) * sign
            fade = min(across / YAW_POLE_FADE, 1.0)
            yaw = yaw * (fade * fade * (3.0 - 2.0 * fade))
            middle = 0.5 * (limits[f, 2] + limits[f, 3])
            pitch = min(max(middle + _wrap_angle(pitch - middle), limits[f, 2]), limits[f, 3])
            _yaw_pitch_matrix33(yaw, pitch, want_turn)
            yaw, pitch, _ = _finger_yaw_pitch(have, lean, pole)
            _yaw_pitch_matrix33(yaw, pitch, have_turn)
            # turn = want_turn @ have_turn^T; world_turn = frame @ turn @ frame^T
            for i in range(3):
                for j in range(3):
                    turn[i, j] = (want_turn[i, 0] * have_turn[j, 0]
                                  + want_turn[i, 1] * have_turn[j, 1]
                                  + want_turn[i, 2] * have_turn[j, 2])
            _matmul33(frame, turn, scratch)
            for i in range(3):
                for j in range(3):
                    world_turn[i, j] = (scratch[i, 0] * frame[j, 0] + scratch[i, 1] * frame[j, 1]
                                        + scratch[i, 2] * frame[j, 2])
            for k in range(3):
                _matmul33(world_turn, flexed[k], rots[n, f, k])
            _chain_tip(lengths[f], bases[n, f], rots[n, f], tips[n, f])
