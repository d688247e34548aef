"""Key channels from pose-bone bases, and key reduction with an error bound (bpy-free).

A bone is keyed in its own rotation mode, as Blender evaluates it: ``QUATERNION`` (w, x, y, z),
the six Euler orders (radians; Blender's ``'XYZ'`` applies X first, ``R = Rz Ry Rx``), or
``AXIS_ANGLE`` (angle, x, y, z). Quaternions are kept in one hemisphere along time and Euler
angles unwrapped, so interpolating between keys never swings the long way round.

Reduction keeps, per bone, the fewest keys (first and last always) such that linear
interpolation between kept keys, evaluated like Blender does, stays within the rotation
tolerance (degrees) and the location tolerance (metres) at every original frame
(a greedy walk along the frame axis, all channels of a bone together, in
``keys_kernels.py``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from . import keys_kernels

Array = NDArray[np.float64]

EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
ROTATION_MODES = ("QUATERNION", *EULER_ORDERS, "AXIS_ANGLE")

CHANNEL_PROPERTY = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle",
                    **{o: "rotation_euler" for o in EULER_ORDERS}}

__all__ = ["CHANNEL_PROPERTY", "EULER_ORDERS", "ROTATION_MODES", "continuous_quats",
           "quats_from_channels", "reduce_bone_keys", "reduce_keys", "rotation_channels",
           "rotations_from_channels",
           "unwrapped"]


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


def quats_from_channels(values: Array, mode: str) -> Array:
    """Channel values (..., C) in ``mode`` -> unit quaternions (..., 4) (w, x, y, z) of the
    rotations Blender evaluates from them (``keys_kernels``: the evaluation key reduction
    bounds)."""
    kind, order = _mode_codes(mode)
    v = np.asarray(values, dtype=np.float64)
    flat = np.ascontiguousarray(v.reshape(-1, v.shape[-1]))
    out = np.empty((len(flat), 4))
    keys_kernels.unit_quats_kernel(flat, kind, order, out)
    return out.reshape(*v.shape[:-1], 4)


def _mode_codes(mode: str) -> tuple[int, NDArray[np.int64]]:
    """The kernels' code of rotation ``mode`` and its axes' order (Euler: the axes in the
    order they apply; otherwise 0, 1, 2)."""
    if mode not in ROTATION_MODES:
        raise ValueError(f"rotation mode {mode!r}: expected one of {', '.join(ROTATION_MODES)}")
    kind = (keys_kernels.QUATERNION if mode == "QUATERNION" else keys_kernels.AXIS_ANGLE
            if mode == "AXIS_ANGLE" else keys_kernels.EULER)
    order = np.array(["XYZ".index(c) for c in mode] if mode in EULER_ORDERS else [0, 1, 2],
                     dtype=np.int64)
    return kind, order


def rotations_from_channels(values: Array, mode: str) -> Array:
    """Channel values (..., C) in ``mode`` -> rotations (..., 3, 3), as Blender evaluates them
    (a quaternion is normalised first)."""
    v = np.asarray(values, dtype=np.float64)
    if mode == "AXIS_ANGLE":
        return tf.axis_angle_matrix(v[..., 1:], v[..., 0])
    return tf.matrix_from_quat_wxyz(quats_from_channels(v, mode))


def reduce_keys(frames: Array, rotation: Array | None, mode: str, degrees: float,
                location: Array | None = None, metres: float = 1e-3) -> NDArray[np.bool_]:
    """Which keys (F,) to keep for one bone: ``rotation`` (F, C) channel values in ``mode``
    and/or ``location`` (F, 3), ``frames`` (F,) increasing. Linear interpolation between the
    kept keys stays within ``degrees`` of the rotation and ``metres`` of the location at every
    frame. ``degrees`` <= 0 keeps every key. One bone of :func:`reduce_bone_keys`."""
    return reduce_bone_keys(frames, None if rotation is None else rotation[:, None], mode,
                            degrees, None if location is None else location[:, None],
                            metres=metres)[:, 0]


def reduce_bone_keys(frames: Array, rotations: Array | None, mode: str, degrees: float,
                     locations: Array | None = None, located: NDArray[np.bool_] | None = None,
                     metres: float = 1e-3) -> NDArray[np.bool_]:
    """Which keys (F, M) to keep for M bones keyed in one rotation ``mode``: ``rotations``
    (F, M, C) channel values, ``locations`` (F, M, 3) (only for the bones ``located`` (M,),
    default all), ``frames`` (F,) increasing; the first and last keys always. From each kept
    key the next is the farthest whose linear interpolation keeps every frame between within
    ``degrees`` of the rotation and ``metres`` of the location (``keys_kernels``).
    ``degrees`` <= 0 keeps every key."""
    if rotations is None:
        raise ValueError("expected rotation channels to reduce, got none")
    n, bones = len(frames), np.shape(rotations)[1]
    keep = np.zeros((bones, n), dtype=bool)
    if n <= 2 or degrees <= 0:
        keep[:] = True
        return keep.T
    _reduce_compiled(np.asarray(frames, dtype=np.float64), rotations, mode, np.radians(degrees),
                     locations, located, metres, keep)
    return keep.T


def _reduce_compiled(frames: Array, rotations: Array, mode: str, limit: float,
                     locations: Array | None, located: NDArray[np.bool_] | None, metres: float,
                     keep: NDArray[np.bool_]) -> None:
    """:func:`reduce_bone_keys`'s work by ``keys_kernels.reduce_keys_kernel`` into ``keep``
    (M, F)."""
    channels = np.ascontiguousarray(np.swapaxes(np.asarray(rotations, np.float64), 0, 1))
    bones, n = channels.shape[:2]
    if locations is None:
        loc = np.zeros((bones, n, 3))
        with_location = np.zeros(bones, dtype=bool)
    else:
        loc = np.ascontiguousarray(np.swapaxes(np.asarray(locations, np.float64), 0, 1))
        with_location = (np.ones(bones, dtype=bool) if located is None
                         else np.asarray(located, dtype=bool))
    kind, order = _mode_codes(mode)
    true_quats = np.empty((bones, n, 4))
    keys_kernels.reduce_keys_kernel(frames, channels, true_quats, kind, order, loc,
                                    with_location, float(limit), float(metres), keep)
