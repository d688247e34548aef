"""Compiled kernels of the limbs: the analytic two-bone IK (Appendix E: the softened reach,
Eq. 5 / 6's flexion, Eq. 7 / 8's swivel) and its formulas one value at a time.

Limb by limb, with one leading batch axis N; the wrappers of ``kernels.ik`` bring the callers'
shapes to it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit
from .linalg import (
    _across3,
    _angle_across,
    _matmul33,
    _rotation_about33,
    _rotation_between33,
    _unit3,
    _wrap_angle,
)

Array = NDArray[np.float64]

_jit = jit

SOFT_REACH = 0.02
"""Fraction of a limb's length over which its reach is softened before full extension."""

SWIVEL_NEAR = 0.05
"""Metres: below this distance from the root-effector axis the elbow/knee target gives no
swivel (Eq. 7); the blend reaches the target's half-plane at SWIVEL_NEAR + 0.1."""


@_jit
def soft_reach1(d: float, length: float, softness: float) -> float:
    """``ik.soft_reach`` of one distance: ``d`` itself up to ``length (1 - softness)``, then
    approaching ``length`` exponentially."""
    band = softness * length
    start = length - band
    if d > start:
        return length - band * math.exp(-(d - start) / (band if band > 0 else 1.0))
    return d


@_jit
def two_bone_flexion1(l1: float, l2: float, d: float) -> float:
    """``ik.two_bone_flexion`` of one limb (Eq. 5, 6): pi folded, 0 out of reach."""
    cos_a = (l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2)
    if cos_a >= 1.0:
        return math.pi
    if cos_a <= -1.0:
        return 0.0
    return math.pi - math.acos(cos_a)


@_jit
def swivel_blend1(r: float) -> float:
    """``ik.swivel_blend`` of one distance from the axis (Eq. 7's t)."""
    return min(max((r - SWIVEL_NEAR) * 10.0, 0.0), 1.0)


@_jit
def soft_reach_kernel(d: Array, length: Array, softness: Array, out: Array) -> None:
    """:func:`soft_reach1` of (N,) distances, lengths and softnesses into ``out`` (N,)."""
    for n in range(d.shape[0]):
        out[n] = soft_reach1(d[n], length[n], softness[n])


@_jit
def two_bone_flexion_kernel(l1: Array, l2: Array, d: Array, out: Array) -> None:
    """:func:`two_bone_flexion1` of (N,) lengths and distances into ``out`` (N,)."""
    for n in range(d.shape[0]):
        out[n] = two_bone_flexion1(l1[n], l2[n], d[n])


@_jit
def swivel_blend_kernel(r: Array, out: Array) -> None:
    """:func:`swivel_blend1` of (N,) distances into ``out`` (N,)."""
    for n in range(r.shape[0]):
        out[n] = swivel_blend1(r[n])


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
        alpha = two_bone_flexion1(a, b, soft_reach1(distance, a + b, SOFT_REACH))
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
        t = swivel_blend1(r)
        delta = gamma + t * _wrap_angle(beta - gamma)
        _rotation_about33(axis[0], axis[1], axis[2], delta, align)
        _matmul33(align, turned, out_upper[n])
        _matmul33(align, flex, out_lower[n])
        for i in range(3):
            out_middle[n, i] = root[n, i] + a * out_upper[n, i, 2]
        for i in range(3):
            out_effector[n, i] = out_middle[n, i] + b * out_lower[n, i, 2]
