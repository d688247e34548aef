"""Compiled 3 x 3 helpers the kernels share: products, Rodrigues' rotations, unit vectors,
the smallest rotation between two directions, a 3 x 3 solve and determinant, a bone frame from
its axis and a hint, the part of a vector across an axis and signed angles about it.

Each works on one small array (or a few floats) and writes into the output it is given, so a
kernel's loop allocates nothing per frame.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit
from ..conventions import UNIT_EPSILON

Array = NDArray[np.float64]

_jit = jit

@_jit
def _matmul33(a: Array, b: Array, out: Array) -> None:
    """out = a @ b for 3 x 3 matrices (out must not alias a or b)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@_jit
def _rodrigues33(kx: float, ky: float, kz: float, angle: float, out: Array) -> None:
    """Rotation by ``angle`` about the unit axis k into ``out`` (Rodrigues, entry by entry)."""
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
    """The smallest rotation taking unit (or zero) direction ``a`` onto ``b`` (3,) into
    ``out``; opposite directions turn by pi about an axis orthogonal to a."""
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



@_jit
def _det33(m: Array) -> float:
    return (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
            - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
            + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))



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
def _across3(axis: Array, v: Array, out: Array) -> None:
    """The part of ``v`` orthogonal to unit ``axis`` into ``out``."""
    dot = v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2]
    for i in range(3):
        out[i] = v[i] - dot * axis[i]


@_jit
def _angle_across(axis: Array, pa: Array, pb: Array) -> float:
    """The signed angle about ``axis`` from ``pa`` to ``pb``."""
    cx = pa[1] * pb[2] - pa[2] * pb[1]
    cy = pa[2] * pb[0] - pa[0] * pb[2]
    cz = pa[0] * pb[1] - pa[1] * pb[0]
    return math.atan2(cx * axis[0] + cy * axis[1] + cz * axis[2],
                      pa[0] * pb[0] + pa[1] * pb[1] + pa[2] * pb[2])


@_jit
def _wrap_angle(angle: float) -> float:
    """``angle`` wrapped into (-pi, pi]: pi - mod(pi - angle, 2 pi) (Python's float modulo is
    numpy's: the sign of the divisor, the same rounding)."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)

