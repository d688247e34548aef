"""Key channels from pose-bone bases, and key reduction with an error bound (bpy-free).

A bone is keyed in its own rotation mode, as Blender evaluates it: ``QUATERNION`` (w, x, y, z),
the six Euler orders (radians; Blender's ``'XYZ'`` applies X first, ``R = Rz Ry Rx``), or
``AXIS_ANGLE`` (angle, x, y, z). Quaternions are kept in one hemisphere along time and Euler
angles unwrapped, so interpolating between keys never swings the long way round.

Reduction keeps, per bone, the fewest keys (first and last always) such that linear
interpolation between kept keys, evaluated like Blender does, stays within the rotation
tolerance (degrees) and the location tolerance (metres) at every original frame
(Ramer-Douglas-Peucker over the frame axis, all channels of a bone together).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..core.geometry import transforms as tf

Array = NDArray[np.float64]

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
ROTATION_MODES = ("QUATERNION", *EULER_ORDERS, "AXIS_ANGLE")

CHANNEL_PROPERTY = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle",
                    **{o: "rotation_euler" for o in EULER_ORDERS}}

__all__ = ["CHANNEL_PROPERTY", "EULER_ORDERS", "ROTATION_MODES", "continuous_quats",
           "reduce_keys", "rotation_channels", "rotations_from_channels", "unwrapped"]


def continuous_quats(quats: Array) -> Array:
    """(F, ..., 4) quaternions with signs flipped so each is in the hemisphere of the previous
    frame's (the same rotations)."""
    q = np.array(quats, dtype=np.float64)
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumsum(dots < 0, axis=0) % 2
    q[1:] *= np.where(flips[..., None] == 1, -1.0, 1.0)
    return q


def rotation_channels(rotations: Array, mode: str) -> Array:
    """Rotations (F, ..., 3, 3) (F frames of one or several bones) -> channel values
    (F, ..., C) in ``mode``, continuous along F. The rotations must be orthonormal up to
    rounding."""
    r = np.asarray(rotations, dtype=np.float64)
    if mode == "QUATERNION":
        return continuous_quats(tf.quat_wxyz_from_matrix(r))
    if mode == "AXIS_ANGLE":
        q = continuous_quats(tf.quat_wxyz_from_matrix(r))
        q = q * np.where(q[..., :1] < 0, -1.0, 1.0)  # angle in [0, pi]
        angle = 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), q[..., 0])
        axis = tf.normalized(q[..., 1:])
        axis[np.linalg.norm(axis, axis=-1) == 0] = (0.0, 1.0, 0.0)
        return np.concatenate([angle[..., None], axis], axis=-1)
    if mode in EULER_ORDERS:
        return unwrapped(_euler_from_matrix(r, mode))
    raise ValueError(f"rotation mode {mode!r}: expected one of {', '.join(ROTATION_MODES)}")


def unwrapped(angles: Array) -> Array:
    """The values of ``np.unwrap(angles, axis=0)`` for angles (F, ...) in radians: each
    frame's jump of pi or more from the one before is undone by whole turns. A take's Euler
    angles jump on few frames if any, so the corrections are worked out only there and summed
    only along the channels that have one (``np.unwrap`` makes some eight passes over the
    whole array)."""
    given = np.asarray(angles, dtype=np.float64)
    a = given.reshape(len(given), int(np.prod(given.shape[1:])))  # (F, channels)
    out = a.copy()
    step = np.diff(a, axis=0)
    jumps = np.abs(step) >= np.pi
    if not jumps.any():
        return out.reshape(given.shape)
    channels = jumps.any(axis=0)
    step, jumps = step[:, channels], jumps[:, channels]
    jump = step[jumps]
    # np.unwrap's rule: the jump brought into [-pi, pi), +pi where a positive jump lands on -pi
    wrapped = np.mod(jump + np.pi, 2.0 * np.pi) - np.pi
    wrapped[(wrapped == -np.pi) & (jump > 0)] = np.pi
    correction = np.zeros_like(step)
    correction[jumps] = wrapped - jump
    out[1:, channels] = a[1:, channels] + np.cumsum(correction, axis=0)
    return out.reshape(given.shape)


def _euler_from_matrix(r: Array, order: str) -> Array:
    """Blender Euler angles (..., 3) (X, Y, Z) of rotations (..., 3, 3) for ``order``: with
    order "ijk" the rotation is ``R = R_k R_j R_i`` (i applied first)."""
    i, j, k = ("XYZ".index(c) for c in order)
    # even permutations (XYZ, YZX, ZXY) and odd ones differ in the signs below
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    out = np.empty((*r.shape[:-2], 3))
    out[..., j] = np.arcsin(np.clip(-s * r[..., k, i], -1.0, 1.0))
    out[..., i] = np.arctan2(s * r[..., k, j], r[..., k, k])
    out[..., k] = np.arctan2(s * r[..., j, i], r[..., i, i])
    return out


def rotations_from_channels(values: Array, mode: str) -> Array:
    """Channel values (..., C) in ``mode`` -> rotations (..., 3, 3), as Blender evaluates them
    (a quaternion is normalised first)."""
    v = np.asarray(values, dtype=np.float64)
    if mode == "QUATERNION":
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        return tf.matrix_from_quat_wxyz(v / np.where(n > 0, n, 1.0))
    if mode == "AXIS_ANGLE":
        return tf.axis_angle_matrix(v[..., 1:], v[..., 0])
    if mode in EULER_ORDERS:
        # scipy's lowercase (extrinsic) sequence 'yzx' is Blender's 'YZX' (Y applied first),
        # but it takes the angles in sequence order, Blender stores them as X, Y, Z.
        sequence = ["XYZ".index(c) for c in mode]
        flat = v.reshape(-1, 3)[:, sequence]
        return Rotation.from_euler(mode.lower(), flat).as_matrix().reshape(*v.shape[:-1], 3, 3)
    raise ValueError(f"rotation mode {mode!r}: expected one of {', '.join(ROTATION_MODES)}")


def _lerp_segment(frames: Array, values: Array, a: int, b: int) -> Array:
    t = (frames[a:b + 1] - frames[a]) / (frames[b] - frames[a])
    return values[a] + t[:, None] * (values[b] - values[a])


def reduce_keys(frames: Array, rotation: Array | None, mode: str, degrees: float,
                location: Array | None = None, metres: float = 1e-3) -> NDArray[np.bool_]:
    """Which keys (F,) to keep for one bone: ``rotation`` (F, C) channel values in ``mode``
    and/or ``location`` (F, 3), ``frames`` (F,) increasing. Linear interpolation between the
    kept keys stays within ``degrees`` of the rotation and ``metres`` of the location at every
    frame. ``degrees`` <= 0 keeps every key."""
    n = len(frames)
    keep = np.zeros(n, dtype=bool)
    if n <= 2 or degrees <= 0:
        keep[:] = True
        return keep
    keep[0] = keep[-1] = True
    limit = np.radians(degrees)
    true_rot = None if rotation is None else rotations_from_channels(rotation, mode)
    errors: list[Callable[[int, int], Array]] = []
    if rotation is not None:
        assert true_rot is not None

        def rotation_error(a: int, b: int) -> Array:
            approx = rotations_from_channels(_lerp_segment(frames, rotation, a, b), mode)
            rel = np.swapaxes(approx, -1, -2) @ true_rot[a:b + 1]
            cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
            return np.arccos(np.clip(cos, -1.0, 1.0)) / limit

        errors.append(rotation_error)
    if location is not None:
        def location_error(a: int, b: int) -> Array:
            approx = _lerp_segment(frames, location, a, b)
            return np.linalg.norm(approx - location[a:b + 1], axis=-1) / metres

        errors.append(location_error)
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        err = np.max([e(a, b) for e in errors], axis=0)
        k = int(np.argmax(err))
        if err[k] > 1.0:
            m = a + k
            keep[m] = True
            stack.append((a, m))
            stack.append((m, b))
    return keep
