"""The kernel of key reduction: each bone's keys walked once, greedily.

Ramer-Douglas-Peucker in numpy (every open segment of every bone split at once, one round per
level of the deepest split) took 44 times the bake on a take that keeps half its keys at half a
degree: some 35 rounds over most of its frames. Here each bone is walked from its first key:
the next key is the farthest one found whose interpolation keeps every frame between within
the bounds (the span doubled while it does, then the gap to the first that did not halved),
each frame checked in scalars (the interpolated channels to the unit quaternion Blender
evaluates, its dot with the true rotation's against the cosine of half the bound; the
location's squared distance), stopping at the first frame off. Compiled by numba where it is
there, else run as the Python it is written in (``core/compiled.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..core.compiled import jit

Array = NDArray[np.float64]

QUATERNION, EULER, AXIS_ANGLE = 0, 1, 2
"""The rotation-mode codes of :func:`reduce_keys_kernel`."""


@jit
def _unit_quat(v: Array, kind: int, order: NDArray[np.int64], out: Array) -> None:
    """The unit quaternion (w, x, y, z) Blender evaluates from channels ``v`` of mode ``kind``
    (Euler angles X, Y, Z applied in ``order``; axis-angle as angle, x, y, z) into ``out``."""
    if kind == QUATERNION:
        n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3])
        n = n if n > 0 else 1.0
        for i in range(4):
            out[i] = v[i] / n
        return
    if kind == AXIS_ANGLE:
        n = math.sqrt(v[1] * v[1] + v[2] * v[2] + v[3] * v[3])
        s = math.sin(0.5 * v[0]) / (n if n > 0 else 1.0)
        out[0] = math.cos(0.5 * v[0])
        out[1], out[2], out[3] = s * v[1], s * v[2], s * v[3]
        return
    w, x, y, z = 1.0, 0.0, 0.0, 0.0
    for k in range(3):  # q = q_axis * q, the axes in the order they apply
        a = order[k]
        c, s = math.cos(0.5 * v[a]), math.sin(0.5 * v[a])
        if a == 0:
            w, x, y, z = c * w - s * x, c * x + s * w, c * y - s * z, c * z + s * y
        elif a == 1:
            w, x, y, z = c * w - s * y, c * x + s * z, c * y + s * w, c * z - s * x
        else:
            w, x, y, z = c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w
    out[0], out[1], out[2], out[3] = w, x, y, z


@jit
def unit_quats_kernel(channels: Array, kind: int, order: NDArray[np.int64], out: Array
                      ) -> None:
    """The unit quaternions ``out`` (N, 4) Blender evaluates from ``channels`` (N, C) of mode
    ``kind`` (:func:`_unit_quat` row by row)."""
    for n in range(channels.shape[0]):
        _unit_quat(channels[n], kind, order, out[n])


@jit
def _within(frames: Array, channels: Array, true_quats: Array, kind: int,
            order: NDArray[np.int64], locations: Array, located: bool, min_dot: float,
            metres2: float, m: int, a: int, b: int, v: Array, q: Array) -> bool:
    """Whether linear interpolation of bone ``m``'s keys ``a`` and ``b`` stays within the
    bounds at every frame between them (|dot| of the unit quaternions at least ``min_dot``,
    the squared location error at most ``metres2``); stops at the first frame off."""
    width = channels.shape[2]
    span = frames[b] - frames[a]
    for f in range(a + 1, b):
        u = (frames[f] - frames[a]) / span
        for c in range(width):
            v[c] = channels[m, a, c] + u * (channels[m, b, c] - channels[m, a, c])
        _unit_quat(v, kind, order, q)
        dot = abs(q[0] * true_quats[m, f, 0] + q[1] * true_quats[m, f, 1]
                  + q[2] * true_quats[m, f, 2] + q[3] * true_quats[m, f, 3])
        if dot < min_dot:
            return False
        if located:
            d2 = 0.0
            for c in range(3):
                d = (locations[m, a, c] + u * (locations[m, b, c] - locations[m, a, c])
                     - locations[m, f, c])
                d2 += d * d
            if d2 > metres2:
                return False
    return True


@jit
def reduce_keys_kernel(frames: Array, channels: Array, true_quats: Array, kind: int,
                       order: NDArray[np.int64], locations: Array,
                       located: NDArray[np.bool_], limit: float, metres: float,
                       keep: NDArray[np.bool_]) -> None:
    """Key reduction for M bones: ``channels`` (M, F, C) in mode ``kind`` (``true_quats``
    (M, F, 4) is filled with their rotations), ``locations`` (M, F, 3) for the bones
    ``located`` (M,); the bounds ``limit`` radians and ``metres``. Sets ``keep`` (M, F):
    from each kept key, the next is the farthest found (the span doubled while it stays
    within the bounds, then the gap to the first span that did not halved) such that every
    frame between them is within the bounds."""
    bones, n, width = channels.shape
    v = np.empty(width)
    q = np.empty(4)
    min_dot = math.cos(0.5 * limit)
    metres2 = metres * metres
    for m in range(bones):
        for f in range(n):  # the rotations the channels key, as Blender evaluates them
            _unit_quat(channels[m, f], kind, order, true_quats[m, f])
        keep[m, 0] = keep[m, n - 1] = True
        a = 0
        while a < n - 1:
            good, span = a + 1, 2
            while a + span < n and _within(frames, channels, true_quats, kind, order,
                                           locations, located[m], min_dot, metres2, m, a,
                                           a + span, v, q):
                good, span = a + span, 2 * span
            bad = a + span
            if bad >= n:
                if _within(frames, channels, true_quats, kind, order, locations, located[m],
                           min_dot, metres2, m, a, n - 1, v, q):
                    good, bad = n - 1, n
                else:
                    bad = n - 1
            while bad - good > 1:
                mid = (good + bad) // 2
                if _within(frames, channels, true_quats, kind, order, locations, located[m],
                           min_dot, metres2, m, a, mid, v, q):
                    good = mid
                else:
                    bad = mid
            keep[m, good] = True
            a = good
