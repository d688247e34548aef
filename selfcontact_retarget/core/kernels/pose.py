"""Compiled kernels for rotations to quaternions and world poses to local rotations: the
avatar's pose leaves the solver through :func:`pose.local_from_world` every frame, a dozen
whole-array numpy steps that would cost a live frame more in set-up than in arithmetic.

The only implementation of both (``transforms.quat_wxyz_from_matrix`` and
``pose.local_from_world`` call them, in the callers' shapes, through the wrappers below); the
numpy reference the tests hold them to is ``tests/core/reference/pose.py``: Shepperd's branch
chosen as ``np.argmax`` chooses it, the same sums and divisions, so a matrix's quaternion is
the same to the last bit, and a pose's local rotations the same to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit
from .arrays import rows

_jit = jit

Array = NDArray[np.float64]


@_jit
def _quat_from_rotation(m: Array, out: Array) -> None:
    """The unit quaternion (w, x, y, z), w >= 0, of one 3 x 3 rotation ``m`` into ``out`` (4,)
    by Shepperd's method: the branch with the largest of the trace and the diagonal's
    2 m_ii - trace keeps the square root away from zero (a NaN anywhere gives NaNs)."""
    d0, d1, d2 = m[0, 0], m[1, 1], m[2, 2]
    trace = d0 + d1 + d2
    c0, c1, c2, c3 = trace, 2.0 * d0 - trace, 2.0 * d1 - trace, 2.0 * d2 - trace
    # np.argmax: the first largest, or the first NaN; np.maximum.reduce: NaN if any is
    if c0 != c0 or c1 != c1 or c2 != c2 or c3 != c3:
        for i in range(4):
            out[i] = math.nan
        return
    branch, largest = 0, c0
    if c1 > largest:
        branch, largest = 1, c1
    if c2 > largest:
        branch, largest = 2, c2
    if c3 > largest:
        branch, largest = 3, c3
    s = 2.0 * math.sqrt(max(1.0 + largest, 1e-300))
    quarter = s / 4.0
    d21 = (m[2, 1] - m[1, 2]) / s
    d02 = (m[0, 2] - m[2, 0]) / s
    d10 = (m[1, 0] - m[0, 1]) / s
    s01 = (m[0, 1] + m[1, 0]) / s
    s02 = (m[0, 2] + m[2, 0]) / s
    s12 = (m[1, 2] + m[2, 1]) / s
    if branch == 0:
        w, x, y, z = quarter, d21, d02, d10
    elif branch == 1:
        w, x, y, z = d21, quarter, s01, s02
    elif branch == 2:
        w, x, y, z = d02, s01, quarter, s12
    else:
        w, x, y, z = d10, s02, s12, quarter
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    out[0], out[1], out[2], out[3] = w, x, y, z


@_jit
def quat_kernel(rotations: Array, out: Array) -> None:
    """Quaternions (N, 4) (w, x, y, z), w >= 0, of ``rotations`` (N, 3, 3) into ``out``."""
    for n in range(rotations.shape[0]):
        _quat_from_rotation(rotations[n], out[n])


@_jit
def local_rotations_kernel(frames: Array, parents: NDArray[np.int64], rest_local_t: Array,
                           quats: Array, roots: Array) -> None:
    """The rest-relative local rotations (N, B, 4) of world
    ``frames`` (N, B, 4, 4) into ``quats`` and the first bone's head (N, 3) into ``roots``;
    ``parents`` (B,) (-1 for a root, whose parent frame is the identity), ``rest_local_t``
    (B, 3, 3) the transposed rest-local rotations."""
    eye = np.eye(3)
    relative = np.empty((3, 3))
    local = np.empty((3, 3))
    for n in range(frames.shape[0]):
        world = frames[n]
        for b in range(parents.shape[0]):
            p = parents[b]
            parent = world[p] if p >= 0 else eye
            child = world[b]
            for i in range(3):
                for j in range(3):
                    relative[i, j] = (parent[0, i] * child[0, j] + parent[1, i] * child[1, j]
                                      + parent[2, i] * child[2, j])
            rest = rest_local_t[b]
            for i in range(3):
                for j in range(3):
                    local[i, j] = (rest[i, 0] * relative[0, j] + rest[i, 1] * relative[1, j]
                                   + rest[i, 2] * relative[2, j])
            _quat_from_rotation(local, quats[n, b])
        for i in range(3):
            roots[n, i] = world[0, i, 3]


def quats_from_rotations(rotations: Array) -> Array:
    """Quaternions (..., 4) (w, x, y, z), w >= 0, of rotations (..., 3, 3) of any dtype and
    layout."""
    m = np.asarray(rotations)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must be (..., 3, 3), got {m.shape}")
    batch = m.shape[:-2]
    out = np.empty((*batch, 4))
    quat_kernel(rows(m, batch, (3, 3)), out.reshape(-1, 4))
    return out


def local_rotations(frames: Array, parents: NDArray[np.int64], rest_local_t: Array
                    ) -> tuple[Array, Array]:
    """:func:`local_rotations_kernel` of world ``frames`` (..., B, 4, 4): local rotations
    (..., B, 4) and the first bone's head (..., 3)."""
    batch = np.shape(frames)[:-3]
    n = len(parents)
    quats, root = np.empty((*batch, n, 4)), np.empty((*batch, 3))
    local_rotations_kernel(rows(frames, batch, (n, 4, 4)), parents, rest_local_t,
                           quats.reshape(-1, n, 4), root.reshape(-1, 3))
    return quats, root
