"""The numpy reference of the pose kernels (``core/kernels/pose.py``): quaternions of rotation
matrices (Shepperd's method) and a world pose's rest-relative local rotations, in whole-array
numpy, which the agreement tests hold the kernels to (the same bits for the quaternions, to
rounding for the local rotations)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfcontact_retarget.core.model.body_model import Skeleton
from selfcontact_retarget.core.model.pose import BodyPose, rest_local_frames

Array = NDArray[np.float64]


def quat_wxyz_from_matrix(rotations: ArrayLike) -> Array:
    """``transforms.quat_wxyz_from_matrix`` in numpy (see its docstring)."""
    m = np.asarray(rotations, dtype=np.float64)
    diagonal = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    trace = np.add.reduce(diagonal, axis=-1)
    # Branch 0 picks w, branches 1..3 pick x, y, z as the largest component.
    candidates = np.concatenate([trace[..., None], 2.0 * diagonal - trace[..., None]], axis=-1)
    branch = np.argmax(candidates, axis=-1)
    largest = np.maximum.reduce(candidates, axis=-1)  # the candidate at ``branch``
    s = 2.0 * np.sqrt(np.maximum(1.0 + largest, 1e-300))  # 4 * |largest component|
    d21 = m[..., 2, 1] - m[..., 1, 2]
    d02 = m[..., 0, 2] - m[..., 2, 0]
    d10 = m[..., 1, 0] - m[..., 0, 1]
    s01 = m[..., 0, 1] + m[..., 1, 0]
    s02 = m[..., 0, 2] + m[..., 2, 0]
    s12 = m[..., 1, 2] + m[..., 2, 1]
    quarter = s / 4.0
    # Every branch's quaternion is a fixed arrangement of the same seven values: one gather
    # picks each frame's arrangement (the values np.select of the four stacked branches gives).
    values = np.stack([quarter, d21 / s, d02 / s, d10 / s, s01 / s, s02 / s, s12 / s], axis=-1)
    # (a gather from the flat values: row r's arrangement offset by 7 r)
    rows = np.arange(0, 7 * branch.size, 7).reshape(*branch.shape, 1)
    q = values.reshape(-1)[rows + _BRANCH_LAYOUT[branch]]
    w, x, y, z = q[..., 0:1], q[..., 1:2], q[..., 2:3], q[..., 3:4]
    q /= np.sqrt(w * w + x * x + y * y + z * z)  # np.linalg.norm's sum, in its order
    np.negative(q, out=q, where=q[..., :1] < 0)
    return q


_BRANCH_LAYOUT = np.array([[0, 1, 2, 3], [1, 0, 4, 5], [2, 4, 0, 6], [3, 5, 6, 0]])
"""Per Shepperd branch, the positions in (s / 4, d21, d02, d10, s01, s02, s12) / s of the
quaternion's (w, x, y, z)."""


def local_from_world(skeleton: Skeleton, pose: BodyPose) -> tuple[Array, Array]:
    """``pose.local_from_world`` in numpy (see its docstring)."""
    parents, roots, rest_local_t = _local_layout(skeleton)
    world = pose.frames[..., :3, :3]
    parent_world = world[..., parents, :, :]
    if roots.size:
        parent_world[..., roots, :, :] = np.eye(3)
    relative = np.swapaxes(parent_world, -1, -2) @ world
    local = rest_local_t @ relative
    return quat_wxyz_from_matrix(local), pose.frames[..., 0, :3, 3].copy()


@lru_cache(maxsize=32)
def _local_layout(skeleton: Skeleton) -> tuple[NDArray[np.int64], NDArray[np.int64], Array]:
    """For :func:`local_from_world`, once per skeleton: each bone's parent (B,) (itself for a
    root), the roots (R,), and the transposed rest-local rotations (B, 3, 3)."""
    parents = np.array(skeleton.topology.parent_indices)
    rest_local = rest_local_frames(skeleton)[:, :3, :3]
    return (np.maximum(parents, 0), np.flatnonzero(parents < 0),
            np.ascontiguousarray(np.swapaxes(rest_local, -1, -2)))
