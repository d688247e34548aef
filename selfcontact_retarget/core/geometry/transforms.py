"""Batch rotations, rigid frames and quaternions.

Shapes: points and vectors ``(..., 3)``, rotation matrices ``(..., 3, 3)``, rigid frames
``(..., 4, 4)``, quaternions ``(..., 4)`` in (w, x, y, z) order. Every function broadcasts over
the leading axes. Rotation matrices act on column vectors: ``world = R @ local``; the columns of
a bone frame's rotation are its X, Y and Z axes in the world.

The rotations built from axes, angles and directions, and the quaternions of matrices, are the
compiled kernels' (``kernels.ik``, ``kernels.pose``); their numpy references are in
``tests/core/reference``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import UNIT_EPSILON
from ..kernels import ik as ik_kernels
from ..kernels import pose as pose_kernels

Array = NDArray[np.float64]


def broadcast_shape(a: tuple[int, ...], b: tuple[int, ...]) -> tuple[int, ...]:
    """``np.broadcast_shapes(a, b)``, at once where the two are the same (the common case, and
    the general function's set-up costs more than a small array's arithmetic)."""
    return a if a == b else np.broadcast_shapes(a, b)


def normalized(vectors: ArrayLike) -> Array:
    """Unit vectors along ``vectors`` (..., 3); zero-length inputs stay zero."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.shape[-1:] == (3,):
        # the norm written out: the same sum in the same order as np.linalg.norm's, without
        # its set-up (this runs dozens of times a live frame)
        x, y, z = v[..., 0:1], v[..., 1:2], v[..., 2:3]
        norms = np.sqrt(x * x + y * y + z * z)
    else:
        norms = np.linalg.norm(v, axis=-1, keepdims=True)
    long_enough = norms > UNIT_EPSILON
    if long_enough.all():
        return v / norms
    return np.divide(v, norms, out=np.zeros(v.shape), where=long_enough)


def rotation_from_axes_zx(z_axis: ArrayLike, x_hint: ArrayLike) -> Array:
    """Rotation (..., 3, 3) whose Z column is ``z_axis`` and whose X column is ``x_hint`` made
    orthogonal to it (Gram-Schmidt); Y = Z x X. Inputs (..., 3); ``x_hint`` must not be parallel
    to ``z_axis`` (compiled: ``kernels.ik``)."""
    return ik_kernels.rotation_from_axes_zx(z_axis, x_hint)


def axis_angle_matrix(axis: ArrayLike, angle: ArrayLike) -> Array:
    """Rotation (..., 3, 3) by ``angle`` (...) radians about ``axis`` (..., 3) (normalised; a
    zero axis gives the identity), right-hand rule (Rodrigues; compiled: ``kernels.ik``)."""
    return ik_kernels.rotation_about(axis, angle)


def rotation_between(from_vectors: ArrayLike, to_vectors: ArrayLike) -> Array:
    """Smallest rotation (..., 3, 3) taking direction ``from_vectors`` onto ``to_vectors``
    (..., 3). Opposite directions turn by pi about an axis orthogonal to ``from_vectors``
    (compiled: ``kernels.ik``)."""
    return ik_kernels.rotation_between(from_vectors, to_vectors)


def orthonormalized(rotations: ArrayLike) -> Array:
    """The nearest proper rotation (..., 3, 3) to each matrix (SVD polar factor)."""
    m = np.asarray(rotations, dtype=np.float64)
    u, _, vt = np.linalg.svd(m)
    det = np.linalg.det(u @ vt)
    u = u.copy()
    u[..., :, 2] *= np.sign(det)[..., None] + (det == 0)[..., None]
    return u @ vt


def is_rotation(rotations: ArrayLike, tolerance: float = 1e-6) -> NDArray[np.bool_]:
    """Whether each (..., 3, 3) matrix is orthonormal with determinant +1, within ``tolerance``.
    Returns (...)."""
    m = np.asarray(rotations, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        finite = np.all(np.isfinite(m), axis=(-2, -1))
        m = np.where(finite[..., None, None], m, np.eye(3))
    else:
        finite = np.ones(m.shape[:-2], dtype=bool)
    gram = np.swapaxes(m, -1, -2) @ m
    ortho = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1)) <= tolerance
    return finite & ortho & (np.linalg.det(m) > 0)


# ---------------------------------------------------------------------------- quaternions (wxyz)


def quat_wxyz_from_matrix(rotations: ArrayLike) -> Array:
    """Unit quaternions (..., 4) (w, x, y, z), w >= 0, from rotation matrices (..., 3, 3).

    Shepperd's method: the branch with the largest diagonal term keeps the square root away from
    zero (compiled: ``kernels.pose``)."""
    return pose_kernels.quats_from_rotations(rotations)


def matrix_from_quat_wxyz(quaternions: ArrayLike) -> Array:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) (w, x, y, z); normalises first."""
    q = np.asarray(quaternions, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ]
    return np.stack(rows, axis=-2)


def quat_wxyz_multiply(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton products (..., 4) ``a * b`` of (w, x, y, z) quaternions: rotate by b, then a."""
    p = np.asarray(a, dtype=np.float64)
    q = np.asarray(b, dtype=np.float64)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_wxyz_conjugate(quaternions: ArrayLike) -> Array:
    """Conjugates (..., 4) of (w, x, y, z) quaternions: the inverse rotation for unit ones."""
    q = np.asarray(quaternions, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_wxyz_angle(a: ArrayLike, b: ArrayLike) -> Array:
    """Rotation angle (...) in radians between unit quaternions ``a`` and ``b`` (..., 4).

    As 4 asin(|a - b| / 2), ``b``'s sign taken nearer ``a``: exact to rounding for small turns,
    where 2 acos(|a . b|) loses half the digits (a dot product 1e-16 off 1 reads as 2e-6
    degrees where the rotations are equal)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    apart = np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    return 4.0 * np.arcsin(np.clip(apart / 2.0, 0.0, 1.0))


# ------------------------------------------------------------------------------- rigid frames


def rigid_from_rotation_translation(rotations: ArrayLike, translations: ArrayLike) -> Array:
    """Rigid frames (..., 4, 4) from rotations (..., 3, 3) and translations (..., 3)."""
    r = np.asarray(rotations, dtype=np.float64)
    t = np.asarray(translations, dtype=np.float64)
    shape = broadcast_shape(r.shape[:-2], t.shape[:-1])
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def rigid_inverse(frames: ArrayLike) -> Array:
    """Inverses (..., 4, 4) of rigid frames (..., 4, 4), using R^T rather than a general solve."""
    f = np.asarray(frames, dtype=np.float64)
    rt = np.swapaxes(f[..., :3, :3], -1, -2)
    t = f[..., :3, 3]
    return rigid_from_rotation_translation(rt, -np.einsum("...ij,...j->...i", rt, t))


def transform_points(frames: ArrayLike, points: ArrayLike) -> Array:
    """Points (..., 3) mapped by rigid frames (..., 4, 4): ``R @ p + t``."""
    f = np.asarray(frames, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return np.einsum("...ij,...j->...i", f[..., :3, :3], p) + f[..., :3, 3]


def rotate_vectors(rotations: ArrayLike, vectors: ArrayLike) -> Array:
    """Vectors (..., 3) rotated by rotations (..., 3, 3)."""
    return np.einsum("...ij,...j->...i", np.asarray(rotations, dtype=np.float64),
                     np.asarray(vectors, dtype=np.float64))


def rigid_from_position_quat_wxyz(positions: ArrayLike, quaternions: ArrayLike) -> Array:
    """Rigid frames (..., 4, 4) from positions (..., 3) and (w, x, y, z) quaternions (..., 4)."""
    return rigid_from_rotation_translation(matrix_from_quat_wxyz(quaternions), positions)


def position_quat_wxyz_from_rigid(frames: ArrayLike) -> tuple[Array, Array]:
    """Positions (..., 3) and (w, x, y, z) quaternions (..., 4) of rigid frames (..., 4, 4)."""
    f = np.asarray(frames, dtype=np.float64)
    return f[..., :3, 3].copy(), quat_wxyz_from_matrix(f[..., :3, :3])
