"""Axis conversions from the tracking systems' conventions to Blender's (Z up, facing -Y).

- Unity (VMC): left-handed, Y up, the performer faces +Z, their right is +X. In Blender the
  performer faces -Y and their right is -X, so a Unity point (x, y, z) is (-x, -z, y) here
  (a reflection: det -1, which is what turns left-handed into right-handed).
- OpenVR: right-handed, Y up, the performer faces -Z at setup, their right is +X. Here that is
  (-x, z, y) (a proper rotation).

A rotation R given in the source axes becomes ``C R C^T`` (C the change of axes), which also
re-expresses the device's own local axes in the converted convention; calibration sees the same
converted frames, so tracker-local offsets stay consistent.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.geometry import transforms

Array = NDArray[np.float64]

BLENDER_FROM_UNITY = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
BLENDER_FROM_OPENVR = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

QUAT_NORM_TOLERANCE = 1e-2
"""A received quaternion whose norm is further than this from 1 is refused as corrupt (senders
send unit quaternions in float32; a far-off norm means garbage, not rounding)."""


def blender_from_unity_pose(positions: ArrayLike, quats_xyzw: ArrayLike) -> Array:
    """Blender world frames (N, 4, 4) from Unity positions (N, 3) and Unity quaternions (N, 4)
    in Unity's (x, y, z, w) order. Rows with a quaternion far from unit norm come back NaN so
    the source's sanitiser rejects them."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(quats_xyzw, dtype=np.float64).reshape(-1, 4)
    norms = np.linalg.norm(q, axis=-1)
    bad = ~(np.abs(norms - 1.0) <= QUAT_NORM_TOLERANCE)
    wxyz = np.concatenate([q[:, 3:4], q[:, :3]], axis=-1)
    wxyz[bad] = [1.0, 0.0, 0.0, 0.0]
    r_unity = transforms.matrix_from_quat_wxyz(wxyz)
    c = BLENDER_FROM_UNITY
    out = transforms.rigid_from_rotation_translation(c @ r_unity @ c.T, p @ c.T)
    out[bad] = np.nan
    return out


def blender_from_openvr_pose(matrices_3x4: ArrayLike) -> Array:
    """Blender world frames (N, 4, 4) from OpenVR HmdMatrix34 values (N, 3, 4)
    (device-to-absolute-tracking, rows of a 3 x 4 rigid transform)."""
    m = np.asarray(matrices_3x4, dtype=np.float64).reshape(-1, 3, 4)
    c = BLENDER_FROM_OPENVR
    return transforms.rigid_from_rotation_translation(c @ m[:, :, :3] @ c.T,
                                                      m[:, :, 3] @ c.T)


def unity_pose_from_blender(frames: ArrayLike) -> tuple[Array, Array]:
    """The inverse of :func:`blender_from_unity_pose`: Unity positions (N, 3) and (x, y, z, w)
    quaternions (N, 4) from Blender frames (N, 4, 4). Used by test senders."""
    f = np.asarray(frames, dtype=np.float64).reshape(-1, 4, 4)
    c = BLENDER_FROM_UNITY
    r_unity = c.T @ f[:, :3, :3] @ c
    wxyz = transforms.quat_wxyz_from_matrix(r_unity)
    return f[:, :3, 3] @ c, np.concatenate([wxyz[:, 1:], wxyz[:, :1]], axis=-1)


def openvr_pose_from_blender(frames: ArrayLike) -> Array:
    """OpenVR 3 x 4 matrices (N, 3, 4) from Blender frames (N, 4, 4); used by test fakes."""
    f = np.asarray(frames, dtype=np.float64).reshape(-1, 4, 4)
    c = BLENDER_FROM_OPENVR
    out = np.zeros((len(f), 3, 4))
    out[:, :, :3] = c.T @ f[:, :3, :3] @ c
    out[:, :, 3] = f[:, :3, 3] @ c
    return out
