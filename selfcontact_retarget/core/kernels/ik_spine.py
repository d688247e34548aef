"""Compiled kernels of the spine: the uniform bend's Gauss-Newton solve, the bent spine and
its join onto the skull base (``ik.solve_spine_bend``, ``ik.bent_spine``,
``reconstruction.join_spine``).

Frame by frame, with one leading frame axis F; the wrappers of ``kernels.ik`` bring the
callers' shapes to it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit
from ..conventions import UNIT_EPSILON
from .linalg import (
    _identity33,
    _matmul33,
    _rodrigues33,
    _rotation_about33,
    _rotation_between33,
    _solve33,
    _unit3,
)

Array = NDArray[np.float64]

_jit = jit

@_jit
def _spine_turn(bend: Array, k: int, n: int, out: Array) -> None:
    """Vertebra k's (1-based) turn by k / n of the uniform ``bend`` (3,)."""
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
    vertebra's +Z is needed, delta @ sum_k l_k turn_k rest_k[:, 2]. Each vertebra's turn is
    :func:`_spine_turn`'s, its axis and angle found once for all of them, and the clavicle
    vertebra's is the one the sum used (the same values, bit for bit)."""
    n = rest_rot.shape[0]
    angle = math.sqrt(bend[0] * bend[0] + bend[1] * bend[1] + bend[2] * bend[2])
    turning = angle > UNIT_EPSILON
    k0, k1, k2 = 0.0, 0.0, 0.0
    if turning:
        k0, k1, k2 = bend[0] / angle, bend[1] / angle, bend[2] / angle
    sum0, sum1, sum2 = 0.0, 0.0, 0.0
    l0, l1, l2 = 0.0, 0.0, 0.0
    for k in range(n):
        if turning:
            _rodrigues33(k0, k1, k2, angle * (k + 1) / n, turn)
        else:
            _identity33(turn)
        z0, z1, z2 = rest_rot[k, 0, 2], rest_rot[k, 1, 2], rest_rot[k, 2, 2]
        sum0 += lengths[k] * _turned(turn, z0, z1, z2, 0)
        sum1 += lengths[k] * _turned(turn, z0, z1, z2, 1)
        sum2 += lengths[k] * _turned(turn, z0, z1, z2, 2)
        if k + 1 == clavicle_vertebra:
            l0 = _turned(turn, rest_line[0], rest_line[1], rest_line[2], 0)
            l1 = _turned(turn, rest_line[0], rest_line[1], rest_line[2], 1)
            l2 = _turned(turn, rest_line[0], rest_line[1], rest_line[2], 2)
    for i in range(3):
        res[i] = end[i] - (root[i] + _turned(delta, sum0, sum1, sum2, i))
    if not 1 <= clavicle_vertebra <= n:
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
