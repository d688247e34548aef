"""Compiled kernels for the per-frame inverse kinematics: the spine's Gauss-Newton bend, the
bent spine and its join, two-bone limbs, fingers and rigid three-point fits.

A live frame works on a handful of tiny arrays, where numpy's set-up per call costs far more
than the arithmetic; these loops do the same arithmetic frame by frame, compiled by numba
(cached on disk, so only the first run on a machine compiles). Each kernel mirrors the numpy
code in ``ik`` (and ``reconstruction``) step for step (the spine's residual sums only what it
reads), so the two paths agree to rounding, and to 1e-9 where rounding is amplified (the
spine's finite differences, see the tests); ``ik`` dispatches here while :func:`compiled` is
True. Without numba the kernels are never called, and the numpy code runs as before.

Kernels take contiguous float64 arrays with one leading batch axis N (the callers reshape
whatever leading axes they have) and write into output arrays the wrappers allocate.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..compiled import AVAILABLE, jit, register_switch
from ..conventions import UNIT_EPSILON

Array = NDArray[np.float64]


_state = {"compiled": AVAILABLE}

FINGER_FLEXION_CAP = np.pi / 2
"""Largest flexion (radians) of a finger's two distal joints (Appendix D); ``ik`` and the
reconstruction use it from here."""

YAW_POLE_FADE = math.sin(math.radians(10.0))
"""``ik.YAW_POLE_FADE`` (the same value; ``ik`` imports this module, not the other way)."""


def compiled() -> bool:
    """Whether ``ik`` runs these compiled kernels (True by default where numba is installed)."""
    return _state["compiled"]


def use_compiled(on: bool) -> None:
    """Switch ``ik`` between the compiled kernels (True) and its numpy code (False); True
    without numba raises, so that a caller asking for the kernels never silently gets the
    numpy code."""
    if on and not AVAILABLE:
        raise RuntimeError("compiled IK kernels need numba, which could not be imported")
    _state["compiled"] = bool(on)


_state["compiled"] = register_switch(__name__, use_compiled, compiled) and AVAILABLE


_jit = jit


# ----------------------------------------------------------------------- 3 x 3 helpers


@_jit
def _matmul33(a: Array, b: Array, out: Array) -> None:
    """out = a @ b for 3 x 3 matrices (out must not alias a or b)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@_jit
def _rodrigues33(kx: float, ky: float, kz: float, angle: float, out: Array) -> None:
    """Rotation by ``angle`` about the unit axis k (``ik._rodrigues``'s sums, entry by entry)."""
    c = math.cos(angle)
    s = math.sin(angle)
    one_c = 1.0 - c
    sx, sy, sz = kx * s, ky * s, kz * s
    out[0, 0] = kx * kx * one_c + c
    out[0, 1] = kx * ky * one_c - sz
    out[0, 2] = kx * kz * one_c + sy
    out[1, 0] = ky * kx * one_c + sz
    out[1, 1] = ky * ky * one_c + c
    out[1, 2] = ky * kz * one_c - sx
    out[2, 0] = kz * kx * one_c - sy
    out[2, 1] = kz * ky * one_c + sx
    out[2, 2] = kz * kz * one_c + c


@_jit
def _identity33(out: Array) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = 1.0 if i == j else 0.0


@_jit
def _rotation_about33(x: float, y: float, z: float, angle: float, out: Array) -> None:
    """``ik.rotation_about`` of one axis (normalised here; a zero axis gives the identity)."""
    norm = math.sqrt(x * x + y * y + z * z)
    if norm > UNIT_EPSILON:
        _rodrigues33(x / norm, y / norm, z / norm, angle, out)
    else:
        _identity33(out)


@_jit
def _unit3(v: Array) -> None:
    """``transforms.normalized`` of one vector (3,) in place (a tiny one becomes zero)."""
    norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if norm > UNIT_EPSILON:
        v[0] /= norm
        v[1] /= norm
        v[2] /= norm
    else:
        v[0] = v[1] = v[2] = 0.0


@_jit
def _rotation_between33(a: Array, b: Array, out: Array) -> None:
    """``ik._rotation_between`` of unit (or zero) directions ``a``, ``b`` (3,): the smallest
    rotation taking a onto b; opposite directions turn by pi about an axis orthogonal to a."""
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    sin = math.sqrt(x * x + y * y + z * z)
    angle = math.atan2(sin, a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
    if sin < 1e-12:
        # a x (1, 0, 0), else a x (0, 1, 0) where a lies along X
        x, y, z = 0.0, a[2], -a[1]
        if math.sqrt(x * x + y * y + z * z) < 1e-6:
            x, y, z = -a[2], 0.0, a[0]
    _rotation_about33(x, y, z, angle, out)


@_jit
def _solve33(a: Array, b: Array, out: Array) -> None:
    """out = a^-1 b for a 3 x 3 ``a`` (Gaussian elimination with partial pivoting, as LAPACK's
    gesv; ``a`` and ``b`` are overwritten)."""
    for k in range(3):
        pivot = k
        for i in range(k + 1, 3):
            if abs(a[i, k]) > abs(a[pivot, k]):
                pivot = i
        if pivot != k:
            for j in range(3):
                a[k, j], a[pivot, j] = a[pivot, j], a[k, j]
            b[k], b[pivot] = b[pivot], b[k]
        for i in range(k + 1, 3):
            factor = a[i, k] / a[k, k]
            for j in range(k + 1, 3):
                a[i, j] -= factor * a[k, j]
            b[i] -= factor * b[k]
    for i in range(2, -1, -1):
        acc = b[i]
        for j in range(i + 1, 3):
            acc -= a[i, j] * out[j]
        out[i] = acc / a[i, i]


# -------------------------------------------------------------------------------- spine


@_jit
def _spine_turn(bend: Array, k: int, n: int, out: Array) -> None:
    """Vertebra k's (1-based) turn by k / n of the uniform ``bend`` (3,) (``ik._spine_turns``)."""
    angle = math.sqrt(bend[0] * bend[0] + bend[1] * bend[1] + bend[2] * bend[2])
    if angle > UNIT_EPSILON:
        _rodrigues33(bend[0] / angle, bend[1] / angle, bend[2] / angle, angle * k / n, out)
    else:
        _identity33(out)


@_jit
def _bent_world(delta: Array, turn: Array, rest: Array, scratch: Array, out: Array) -> None:
    """out = delta @ turn @ rest (the product's order as ``ik.bent_spine`` takes it)."""
    _matmul33(delta, turn, scratch)
    _matmul33(scratch, rest, out)


@_jit
def _turned(turn: Array, v0: float, v1: float, v2: float, i: int) -> float:
    """Row ``i`` of ``turn`` @ (v0, v1, v2)."""
    return turn[i, 0] * v0 + turn[i, 1] * v1 + turn[i, 2] * v2


@_jit
def _spine_residual(delta: Array, root: Array, rest_rot: Array, lengths: Array, end: Array,
                    line_wanted: Array, rest_line: Array, clavicle_vertebra: int, lever: float,
                    bend: Array, turn: Array, res: Array) -> None:
    """``ik.solve_spine_bend``'s residual (6,) of one frame at ``bend`` (3,). The pelvis turn
    ``delta`` is factored out of the vertebrae's sum (the same value, to rounding): only each
    vertebra's +Z is needed, delta @ sum_k l_k turn_k rest_k[:, 2]."""
    n = rest_rot.shape[0]
    sum0, sum1, sum2 = 0.0, 0.0, 0.0
    for k in range(n):
        _spine_turn(bend, k + 1, n, turn)
        z0, z1, z2 = rest_rot[k, 0, 2], rest_rot[k, 1, 2], rest_rot[k, 2, 2]
        sum0 += lengths[k] * _turned(turn, z0, z1, z2, 0)
        sum1 += lengths[k] * _turned(turn, z0, z1, z2, 1)
        sum2 += lengths[k] * _turned(turn, z0, z1, z2, 2)
    for i in range(3):
        res[i] = end[i] - (root[i] + _turned(delta, sum0, sum1, sum2, i))
    if 1 <= clavicle_vertebra <= n:
        _spine_turn(bend, clavicle_vertebra, n, turn)
    else:
        norm = math.sqrt(bend[0] * bend[0] + bend[1] * bend[1] + bend[2] * bend[2])
        _rotation_about33(bend[0], bend[1], bend[2], norm * clavicle_vertebra / n, turn)
    l0 = _turned(turn, rest_line[0], rest_line[1], rest_line[2], 0)
    l1 = _turned(turn, rest_line[0], rest_line[1], rest_line[2], 1)
    l2 = _turned(turn, rest_line[0], rest_line[1], rest_line[2], 2)
    for i in range(3):
        res[3 + i] = lever * (line_wanted[i] - _turned(delta, l0, l1, l2, i))


@_jit
def solve_spine_bend_kernel(pelvis_delta: Array, spine_root: Array, rest_rot: Array,
                            lengths: Array, end: Array, shoulder_line: Array,
                            rest_line: Array, clavicle_vertebra: int, iterations: int,
                            bend: Array) -> None:
    """``ik.solve_spine_bend`` frame by frame: ``pelvis_delta`` (F, 3, 3), ``spine_root``,
    ``end``, ``shoulder_line`` (F, 3), ``rest_rot`` (N, 3, 3), ``lengths`` (M, N) for frames
    f % M (M is 1 or F), ``rest_line`` (3,); the bend (F, 3) is written into ``bend``."""
    h = 1e-6
    lever = 0.3
    turn = np.empty((3, 3))
    probe = np.empty(3)
    base = np.empty(6)
    res = np.empty(6)
    jac = np.empty((6, 3))
    jtj = np.empty((3, 3))
    rhs = np.empty(3)
    step = np.empty(3)
    m = lengths.shape[0]
    for f in range(spine_root.shape[0]):
        b = bend[f]
        b[0] = b[1] = b[2] = 0.0
        for _ in range(iterations):
            _spine_residual(pelvis_delta[f], spine_root[f], rest_rot, lengths[f % m], end[f],
                            shoulder_line[f], rest_line, clavicle_vertebra, lever, b, turn,
                            base)
            for i in range(3):
                probe[0], probe[1], probe[2] = b[0], b[1], b[2]
                probe[i] = b[i] + h
                _spine_residual(pelvis_delta[f], spine_root[f], rest_rot, lengths[f % m],
                                end[f], shoulder_line[f], rest_line, clavicle_vertebra, lever,
                                probe, turn, res)
                for r in range(6):
                    jac[r, i] = (base[r] - res[r]) / h
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for r in range(6):
                        acc += jac[r, i] * jac[r, j]
                    jtj[i, j] = acc + (1e-9 if i == j else 0.0)
                acc = 0.0
                for r in range(6):
                    acc += jac[r, i] * base[r]
                rhs[i] = acc
            _solve33(jtj, rhs, step)
            for i in range(3):
                b[i] += min(max(step[i], -0.5), 0.5)


@_jit
def bent_spine_kernel(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
                      bend: Array, world: Array, joints: Array) -> None:
    """``ik.bent_spine``: world rotations (F, N, 3, 3) into ``world`` and joints (F, N + 1, 3)
    into ``joints``, from ``pelvis_delta`` (F, 3, 3), ``spine_root`` (F, 3), ``rest_rot``
    (N, 3, 3), ``lengths`` (M, N) for frames f % M (M is 1 or F) and ``bend`` (F, 3)."""
    n = rest_rot.shape[0]
    m = lengths.shape[0]
    turn = np.empty((3, 3))
    scratch = np.empty((3, 3))
    for f in range(spine_root.shape[0]):
        run0, run1, run2 = 0.0, 0.0, 0.0
        for i in range(3):
            joints[f, 0, i] = spine_root[f, i]
        for k in range(n):
            _spine_turn(bend[f], k + 1, n, turn)
            _bent_world(pelvis_delta[f], turn, rest_rot[k], scratch, world[f, k])
            length = lengths[f % m, k]
            run0 += length * world[f, k, 0, 2]
            run1 += length * world[f, k, 1, 2]
            run2 += length * world[f, k, 2, 2]
            joints[f, k + 1, 0] = run0 + spine_root[f, 0]
            joints[f, k + 1, 1] = run1 + spine_root[f, 1]
            joints[f, k + 1, 2] = run2 + spine_root[f, 2]


@_jit
def join_spine_kernel(rotations: Array, joints: Array, end: Array, out_rotations: Array,
                      out_joints: Array) -> None:
    """``reconstruction.join_spine``: the spine (``rotations`` (F, N, 3, 3), ``joints``
    (F, N + 1, 3)) turned about its root and rescaled so that its last joint is ``end``
    (F, 3), into ``out_rotations`` and ``out_joints``."""
    m = joints.shape[1]
    reach = np.empty(3)
    chord = np.empty(3)
    align = np.empty((3, 3))
    for f in range(joints.shape[0]):
        for i in range(3):
            reach[i] = joints[f, m - 1, i] - joints[f, 0, i]
            chord[i] = end[f, i] - joints[f, 0, i]
        reach_len = math.sqrt(reach[0] * reach[0] + reach[1] * reach[1] + reach[2] * reach[2])
        chord_len = math.sqrt(chord[0] * chord[0] + chord[1] * chord[1] + chord[2] * chord[2])
        scale = chord_len / max(reach_len, 1e-12)
        _unit3(reach)
        _unit3(chord)
        _rotation_between33(reach, chord, align)
        for k in range(m):
            d0 = joints[f, k, 0] - joints[f, 0, 0]
            d1 = joints[f, k, 1] - joints[f, 0, 1]
            d2 = joints[f, k, 2] - joints[f, 0, 2]
            for i in range(3):
                out_joints[f, k, i] = joints[f, 0, i] + scale * (
                    align[i, 0] * d0 + align[i, 1] * d1 + align[i, 2] * d2)
        for k in range(rotations.shape[1]):
            _matmul33(align, rotations[f, k], out_rotations[f, k])


# ---------------------------------------------------------------------------- two bones


@_jit
def _across3(axis: Array, v: Array, out: Array) -> None:
    """The part of ``v`` orthogonal to unit ``axis`` (``ik._across``)."""
    dot = v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2]
    for i in range(3):
        out[i] = v[i] - dot * axis[i]


@_jit
def _angle_across(axis: Array, pa: Array, pb: Array) -> float:
    """``ik._angle_between_across``: the signed angle about ``axis`` from ``pa`` to ``pb``."""
    cx = pa[1] * pb[2] - pa[2] * pb[1]
    cy = pa[2] * pb[0] - pa[0] * pb[2]
    cz = pa[0] * pb[1] - pa[1] * pb[0]
    return math.atan2(cx * axis[0] + cy * axis[1] + cz * axis[2],
                      pa[0] * pb[0] + pa[1] * pb[1] + pa[2] * pb[2])


@_jit
def _wrap_angle(angle: float) -> float:
    """``ik._wrap``: pi - mod(pi - angle, 2 pi) (Python's float modulo is numpy's: the sign of
    the divisor, the same rounding)."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


@_jit
def solve_two_bone_kernel(root: Array, upper: Array, l1: Array, l2: Array, target: Array,
                          pole: Array, reference: Array, out_upper: Array, out_lower: Array,
                          out_middle: Array, out_effector: Array) -> None:
    """``ik.solve_two_bone`` limb by limb: ``root``, ``target``, ``pole``, ``reference``
    (N, 3), ``upper`` (N, 3, 3), ``l1``, ``l2`` (M,) for rows n % M (M divides N); results
    into ``out_upper``, ``out_lower`` (N, 3, 3), ``out_middle``, ``out_effector`` (N, 3)."""
    flex = np.empty((3, 3))
    lower = np.empty((3, 3))
    turned = np.empty((3, 3))
    align = np.empty((3, 3))
    axis = np.empty(3)
    reach = np.empty(3)
    offset = np.empty(3)
    pole_offset = np.empty(3)
    pa = np.empty(3)
    pb = np.empty(3)
    for n in range(root.shape[0]):
        a, b = l1[n % l1.shape[0]], l2[n % l2.shape[0]]
        for i in range(3):
            axis[i] = target[n, i] - root[n, i]
        distance = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
        # soft_reach, then Eq. 5 / 6
        length = a + b
        band = 0.02 * length
        start = length - band
        d = distance
        if distance > start:
            d = length - band * math.exp(-(distance - start) / (band if band > 0 else 1.0))
        cos_a = (a * a + b * b - d * d) / (2.0 * a * b)
        if cos_a >= 1.0:
            alpha = math.pi
        elif cos_a <= -1.0:
            alpha = 0.0
        else:
            alpha = math.pi - math.acos(cos_a)
        u = upper[n]
        _rotation_about33(u[0, 0], u[1, 0], u[2, 0], alpha, flex)
        _matmul33(flex, u, lower)
        for i in range(3):
            reach[i] = a * u[i, 2] + b * lower[i, 2]
        _unit3(reach)
        _unit3(axis)
        _rotation_between33(reach, axis, align)
        _matmul33(align, u, turned)
        _matmul33(align, lower, flex)
        for i in range(3):
            offset[i] = pole[n, i] - root[n, i]
        _across3(axis, offset, pole_offset)
        # the middle joint's side of the axis from the hinge: axis x hinge (ik.solve_two_bone)
        pa[0] = axis[1] * turned[2, 0] - axis[2] * turned[1, 0]
        pa[1] = axis[2] * turned[0, 0] - axis[0] * turned[2, 0]
        pa[2] = axis[0] * turned[1, 0] - axis[1] * turned[0, 0]
        beta = _angle_across(axis, pa, pole_offset)
        for i in range(3):
            offset[i] = turned[i, 0]
        _across3(axis, offset, pa)
        _across3(axis, reference[n], pb)
        gamma = _angle_across(axis, pa, pb)
        r = math.sqrt(pole_offset[0] * pole_offset[0] + pole_offset[1] * pole_offset[1]
                      + pole_offset[2] * pole_offset[2])
        t = min(max((r - 0.05) * 10.0, 0.0), 1.0)
        delta = gamma + t * _wrap_angle(beta - gamma)
        _rotation_about33(axis[0], axis[1], axis[2], delta, align)
        _matmul33(align, turned, out_upper[n])
        _matmul33(align, flex, out_lower[n])
        for i in range(3):
            out_middle[n, i] = root[n, i] + a * out_upper[n, i, 2]
        for i in range(3):
            out_effector[n, i] = out_middle[n, i] + b * out_lower[n, i, 2]


# ------------------------------------------------------------------------------ fingers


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
    """``base`` plus each phalanx's length along its +Z (``ik._chain_reach``'s sum order)."""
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
    """``ik.yaw_pitch_matrix``: Ry(yaw) @ Rx(pitch)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    out[0, 0], out[0, 1], out[0, 2] = cy, sy * sp, sy * cp
    out[1, 0], out[1, 1], out[1, 2] = 0.0, cp, -sp
    out[2, 0], out[2, 1], out[2, 2] = -sy, cy * sp, cy * cp


@_jit
def _finger_yaw_pitch(d: Array, lean: float, through_pole: bool) -> tuple[float, float, float]:
    """``ik.finger_yaw_pitch`` of one unit direction ``d`` (3,): yaw, pitch, and the distance
    from the Y axis."""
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
            # Eq. 3 (ik._eq3_flexion)
            c = eq3[4, f] - d * d
            delta = max(eq3[0, f] - eq3[1, f] * c, 0.0)
            x1 = (eq3[2, f] - math.sqrt(delta)) / eq3[3, f]
            bent = math.pi - math.acos(min(max(x1, -0.9999), 0.9999))
            alpha = 0.0 if x1 <= -0.9999 else min(bent, math.pi / 2)
            _flex_finger(metacarpals[n, f], rest_local[f], lengths[f], bases[n, f], alpha,
                         0.0, False, turn, scratch, flexed, flexed_tip)
            _matmul33(metacarpals[n, f], measure[f], frame)
            _local_direction(frame, reach, want)
            for i in range(3):
                reach[i] = flexed_tip[i] - bases[n, f, i]
            _local_direction(frame, reach, have)
            # both directions read by ik.finger_yaw_pitch, leaning as the flexed tip does; the
            # target's yaw capped and faded at the pole, its pitch capped round the circle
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


# ------------------------------------------------------------------------ rigid frames


@_jit
def rigid_fit_kernel(local: Array, world: Array, rotations: Array, translations: Array) -> None:
    """``ik.rigid_fit`` (Kabsch, reflections refused): ``local``, ``world`` (N, K, 3);
    rotations (N, 3, 3) into ``rotations``, translations (N, 3) into ``translations``."""
    k_count = local.shape[1]
    h = np.empty((3, 3))
    lc = np.empty(3)
    wc = np.empty(3)
    for n in range(local.shape[0]):
        for i in range(3):
            ls, ws = 0.0, 0.0
            for k in range(k_count):
                ls += local[n, k, i]
                ws += world[n, k, i]
            lc[i] = ls / k_count
            wc[i] = ws / k_count
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(k_count):
                    acc += (local[n, k, i] - lc[i]) * (world[n, k, j] - wc[j])
                h[i, j] = acc
        u, _, vt = np.linalg.svd(h)
        # det(vt^T u^T) = det(vt) det(u)
        det = (_det33(vt) * _det33(u))
        fix = (1.0 if det > 0 else (-1.0 if det < 0 else 1.0))
        r = rotations[n]
        for i in range(3):
            for j in range(3):
                r[i, j] = vt[0, i] * u[j, 0] + vt[1, i] * u[j, 1] + vt[2, i] * (fix * u[j, 2])
        for i in range(3):
            translations[n, i] = wc[i] - (r[i, 0] * lc[0] + r[i, 1] * lc[1] + r[i, 2] * lc[2])


@_jit
def _det33(m: Array) -> float:
    return (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
            - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
            + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))


# ------------------------------------------------------------------------ bone frames


@_jit
def frame_zx33(z: Array, hint: Array, x: Array, frame: Array) -> None:
    """``ik.rotation_from_axes_zx`` of one axis ``z`` and hint (3,) into the upper-left 3 x 3
    of ``frame`` (``z`` is normalised in place, ``x`` is scratch)."""
    _unit3(z)
    dot = hint[0] * z[0] + hint[1] * z[1] + hint[2] * z[2]
    for i in range(3):
        x[i] = hint[i] - dot * z[i]
    _unit3(x)
    for i in range(3):
        frame[i, 0] = x[i]
        frame[i, 2] = z[i]
    frame[0, 1] = z[1] * x[2] - z[2] * x[1]
    frame[1, 1] = z[2] * x[0] - z[0] * x[2]
    frame[2, 1] = z[0] * x[1] - z[1] * x[0]


@_jit
def rotation_from_axes_zx_kernel(z_axis: Array, x_hint: Array, out: Array) -> None:
    """``ik.rotation_from_axes_zx``: rotations (N, 3, 3) into ``out`` whose Z column is
    ``z_axis`` (N, 3) normalised and whose X column is ``x_hint`` (N, 3) made orthogonal to
    it, Y = Z x X."""
    z = np.empty(3)
    x = np.empty(3)
    for n in range(z_axis.shape[0]):
        for i in range(3):
            z[i] = z_axis[n, i]
        frame_zx33(z, x_hint[n], x, out[n])


@_jit
def usable_poses_kernel(poses: Array, valid: NDArray[np.bool_], out: NDArray[np.bool_]
                        ) -> None:
    """``reconstruction.usable_poses``: ``out`` (N,) whether each of ``poses`` (N, 4, 4) is
    ``valid`` (N,) and a proper rigid transform (finite, last row 0 0 0 1 within 1e-9, its
    rotation orthonormal within 1e-3 and not a reflection)."""
    for n in range(poses.shape[0]):
        p = poses[n]
        finite = True
        for i in range(4):
            for j in range(4):
                if not math.isfinite(p[i, j]):
                    finite = False
        if not (valid[n] and finite):
            out[n] = False
            continue
        ok = (abs(p[3, 0]) < 1e-9 and abs(p[3, 1]) < 1e-9 and abs(p[3, 2]) < 1e-9
              and abs(p[3, 3] - 1.0) < 1e-9)
        for i in range(3):
            for j in range(3):
                gram = p[0, i] * p[0, j] + p[1, i] * p[1, j] + p[2, i] * p[2, j]
                if not abs(gram - (1.0 if i == j else 0.0)) < 1e-3:
                    ok = False
        out[n] = ok and _det33(p[:3, :3]) > 0


# ----------------------------------------------------------- the callers' shapes in and out


def _rows(values: Any, batch: tuple[int, ...], tail: tuple[int, ...]) -> Array:
    """``values`` broadcast to ``batch + tail`` as a contiguous float64 array (N, *tail)."""
    shape = batch + tail
    if type(values) is np.ndarray and values.shape == shape and values.dtype == np.float64:
        # the callers' cases, without broadcast_to's set-up (it costs more than the kernels)
        flags = values.flags
        if flags.c_contiguous and flags.writeable:
            return values if len(batch) == 1 else values.reshape((-1, *tail))
        return values.copy().reshape((-1, *tail))
    # a fresh writable copy: the kernels are compiled for writable C-ordered arrays only (a
    # read-only one would compile them again for its own type)
    return np.array(np.broadcast_to(np.asarray(values, dtype=np.float64), shape)
                    .reshape((-1, *tail)), order="C")


def _batch_shape(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    """``np.broadcast_shapes(*shapes)``, at once where each shape is a trailing part of the
    longest (the callers' case: per-limb lengths against per-frame limbs)."""
    longest = max(shapes, key=len)
    for shape in shapes:
        if shape != longest[len(longest) - len(shape):]:
            return np.broadcast_shapes(*shapes)
    return longest


def solve_spine_bend(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
                     end: Array, shoulder_line: Array, rest_line: Array, clavicle_vertebra: int,
                     iterations: int) -> Array:
    """``ik.solve_spine_bend`` compiled (same arguments and shapes; the bend (F, 3))."""
    f, n = spine_root.shape[0], rest_rot.shape[0]
    bend = np.empty((f, 3))
    solve_spine_bend_kernel(_rows(pelvis_delta, (f,), (3, 3)), _rows(spine_root, (f,), (3,)),
                            _rows(rest_rot, (n,), (3, 3)), _spine_lengths(lengths, f, n),
                            _rows(end, (f,), (3,)), _rows(shoulder_line, (f,), (3,)),
                            _rows(rest_line, (), (3,))[0], int(clavicle_vertebra),
                            int(iterations), bend)
    return bend


def _spine_lengths(lengths: Any, frames: int, n: int) -> Array:
    """Vertebra lengths (N,) or (F, N) as the spine kernels take them: (1, N) or (F, N)."""
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.ndim == 1:
        return _rows(lengths.reshape(1, n), (1,), (n,))
    return _rows(lengths, (frames,), (n,))


def bent_spine(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
               bend: Array) -> tuple[Array, Array]:
    """``ik.bent_spine`` compiled: world rotations (F, N, 3, 3) and joints (F, N + 1, 3)."""
    f, n = spine_root.shape[0], rest_rot.shape[0]
    world = np.empty((f, n, 3, 3))
    joints = np.empty((f, n + 1, 3))
    bent_spine_kernel(_rows(pelvis_delta, (f,), (3, 3)), _rows(spine_root, (f,), (3,)),
                      _rows(rest_rot, (n,), (3, 3)), _spine_lengths(lengths, f, n),
                      _rows(bend, (f,), (3,)), world, joints)
    return world, joints


def join_spine(rotations: Array, joints: Array, end: Array) -> tuple[Array, Array]:
    """``reconstruction.join_spine`` compiled: rotations (F, N, 3, 3), joints (F, N + 1, 3)."""
    f, n = rotations.shape[:2]
    out_rotations = np.empty((f, n, 3, 3))
    out_joints = np.empty((f, n + 1, 3))
    join_spine_kernel(_rows(rotations, (f, n), (3, 3)).reshape(f, n, 3, 3),
                      _rows(joints, (f, n + 1), (3,)).reshape(f, n + 1, 3),
                      _rows(end, (f,), (3,)), out_rotations, out_joints)
    return out_rotations, out_joints


def solve_two_bone(root: Array, upper: Array, l1: Any, l2: Any, target: Array, pole: Array,
                   reference: Array) -> tuple[Array, Array, Array, Array]:
    """``ik.solve_two_bone`` compiled: upper and lower rotations (..., 3, 3), middle joint and
    effector (..., 3), the batch shape broadcast from every argument's."""
    l1 = np.asarray(l1, dtype=np.float64)
    l2 = np.asarray(l2, dtype=np.float64)
    batch = _batch_shape(root.shape[:-1], upper.shape[:-2], l1.shape, l2.shape,
                         target.shape[:-1], pole.shape[:-1], reference.shape[:-1])
    m = math.prod(batch)
    out_upper, out_lower = np.empty((*batch, 3, 3)), np.empty((*batch, 3, 3))
    middle, effector = np.empty((*batch, 3)), np.empty((*batch, 3))
    solve_two_bone_kernel(_rows(root, batch, (3,)), _rows(upper, batch, (3, 3)),
                          _cycled(l1, batch), _cycled(l2, batch), _rows(target, batch, (3,)),
                          _rows(pole, batch, (3,)), _rows(reference, batch, (3,)),
                          out_upper.reshape(m, 3, 3), out_lower.reshape(m, 3, 3),
                          middle.reshape(m, 3), effector.reshape(m, 3))
    return out_upper, out_lower, middle, effector


def _cycled(values: Array, batch: tuple[int, ...]) -> Array:
    """Per-row scalars ``values`` as a contiguous (M,) array whose row n % M is batch row n's:
    the values themselves where their shape is a trailing part of ``batch`` (per-limb lengths
    for every frame), else broadcast to the whole batch."""
    if values.shape == batch[len(batch) - values.ndim:]:
        return _rows(values, values.shape, ())
    return _rows(values, batch, ())


def _finger_batch(metacarpals: Array, points: list[Array], angles: list[Array]
                  ) -> tuple[int, ...]:
    """The leading batch shape of fingers' metacarpals (..., F, 3, 3), ``points``
    (..., F, 3) and ``angles`` (..., F)."""
    return _batch_shape(np.shape(metacarpals)[:-3], *(np.shape(p)[:-2] for p in points),
                        *(np.shape(a)[:-1] for a in angles))


def chain_arrays(rest_local: Array, lengths: Array, measure: Array, yaw_sign: Array,
                 limits: Array, eq3_terms: tuple[Array, ...], through_pole: NDArray[np.bool_]
                 ) -> tuple[Array, ...]:
    """F finger chains' arrays as the finger kernels take them (contiguous float64):
    ``rest_local`` (F, 3, 3, 3), ``lengths`` (F, 3), ``measure`` (F, 3, 3), ``yaw_sign``
    (F,), ``limits`` (F, 4), Eq. 3's five length terms stacked (5, F) and ``through_pole``
    (F,) as 1.0 or 0.0."""
    return tuple(np.ascontiguousarray(a, dtype=np.float64)
                 for a in (rest_local, lengths, measure, yaw_sign, limits, np.stack(eq3_terms),
                           through_pole))


def finger_tips_from_flexion(chains: tuple[Array, ...], metacarpals: Array, bases: Array,
                             alpha: Array, base_pitch: Array | None) -> tuple[Array, Array]:
    """``ik.finger_tips_from_flexion`` compiled: phalanx rotations (..., F, 3, 3, 3), tips
    (..., F, 3); ``chains`` from :func:`chain_arrays`."""
    rest_local, lengths = chains[0], chains[1]
    nf = rest_local.shape[0]
    batch = _finger_batch(metacarpals, [bases],
                          [alpha] if base_pitch is None else [alpha, base_pitch])
    m = math.prod(batch)
    rots, tips = np.empty((m, nf, 3, 3, 3)), np.empty((m, nf, 3))
    alpha_rows = _rows(alpha, batch, (nf,))
    pitch_rows = alpha_rows if base_pitch is None else _rows(base_pitch, batch, (nf,))
    finger_chain_kernel(rest_local, lengths, _rows(metacarpals, batch, (nf, 3, 3)),
                        _rows(bases, batch, (nf, 3)), alpha_rows, pitch_rows,
                        base_pitch is not None, rots, tips)
    return rots.reshape(*batch, nf, 3, 3, 3), tips.reshape(*batch, nf, 3)


def solve_fingers(chains: tuple[Array, ...], metacarpals: Array, bases: Array,
                  targets: Array) -> tuple[Array, Array]:
    """``ik.solve_fingers`` compiled: phalanx rotations (..., F, 3, 3, 3) and the tips they
    reach (..., F, 3); ``chains`` from :func:`chain_arrays`."""
    nf = chains[0].shape[0]
    batch = _finger_batch(metacarpals, [bases, targets], [])
    m = math.prod(batch)
    rots, tips = np.empty((m, nf, 3, 3, 3)), np.empty((m, nf, 3))
    finger_rotations_kernel(*chains, _rows(metacarpals, batch, (nf, 3, 3)),
                            _rows(bases, batch, (nf, 3)), _rows(targets, batch, (nf, 3)),
                            rots, tips)
    return rots.reshape(*batch, nf, 3, 3, 3), tips.reshape(*batch, nf, 3)


def rigid_fit(local: Array, world: Array) -> tuple[Array, Array]:
    """``ik.rigid_fit`` compiled: rotations (..., 3, 3) and translations (..., 3) from
    ``local`` and ``world`` points (..., K, 3)."""
    k = np.shape(world)[-2]
    batch = _batch_shape(np.shape(local)[:-2], np.shape(world)[:-2])
    m = math.prod(batch)
    rotations, translations = np.empty((m, 3, 3)), np.empty((m, 3))
    rigid_fit_kernel(_rows(local, batch, (k, 3)), _rows(world, batch, (k, 3)), rotations,
                     translations)
    return rotations.reshape(*batch, 3, 3), translations.reshape(*batch, 3)


def rotation_from_axes_zx(z_axis: Array, x_hint: Array) -> Array:
    """``ik.rotation_from_axes_zx`` compiled: (..., 3) in, (..., 3, 3) out."""
    batch = _batch_shape(np.shape(z_axis)[:-1], np.shape(x_hint)[:-1])
    out = np.empty((*batch, 3, 3))
    rotation_from_axes_zx_kernel(_rows(z_axis, batch, (3,)), _rows(x_hint, batch, (3,)),
                                 out.reshape(-1, 3, 3))
    return out


def usable_poses(poses: Array, valid: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``reconstruction.usable_poses`` compiled: (F, R) from poses (F, R, 4, 4), valid (F, R)."""
    batch = valid.shape
    out = np.empty(batch, dtype=bool)
    flags = np.ascontiguousarray(valid, dtype=bool).reshape(-1)
    usable_poses_kernel(_rows(poses, batch, (4, 4)), flags, out.reshape(-1))
    return out
