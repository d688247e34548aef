"""Solved poses at another rate: whole scene frames from a take's own samples (bpy-free).

A take is sampled at its device's rate (90 Hz for most trackers); a scene plays at its own
(24, 25, 30 fps ...). A bake lands on the scene's whole frames: each frame's time falls between
two solved samples, and the pose there is interpolated in rotation space, every bone's local
rotation by quaternion slerp (the short way round) and the root's position linearly. A frame on a
sample's time gets that sample exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.retarget.solver import AvatarFrames

Array = NDArray[np.float64]

__all__ = ["quat_wxyz_slerp", "resample_avatar_frames", "sample_poses", "whole_frame_times"]

_PARALLEL = 1.0 - 1e-9
"""|cos| of the half-angle above which two quaternions are treated as equal (slerp's weights
then become linear ones; the normalisation keeps the result a unit quaternion)."""


def quat_wxyz_slerp(a: ArrayLike, b: ArrayLike, t: ArrayLike) -> Array:
    """Spherical interpolation of unit quaternions ``a`` and ``b`` (..., 4) (w, x, y, z) at
    fractions ``t`` (...,) (0 gives ``a``, 1 gives ``b``'s rotation), the short way round;
    all three broadcast. Returns unit quaternions (..., 4)."""
    qa = np.asarray(a, dtype=np.float64)
    qb = np.asarray(b, dtype=np.float64)
    u = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(qa * qb, axis=-1, keepdims=True)
    qb = np.where(dot < 0.0, -qb, qb)
    cos = np.minimum(np.abs(dot), 1.0)
    theta = np.arccos(cos)
    sin = np.sin(theta)
    near = cos > _PARALLEL
    safe = np.where(near, 1.0, sin)
    wa = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    wb = np.where(near, u, np.sin(u * theta) / safe)
    q = wa * qa + wb * qb
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def whole_frame_times(times: ArrayLike, rate: float) -> Array:
    """The times (K,) of the whole frames at ``rate`` (frames per second) that cover a take
    sampled at ``times`` (F,) increasing, its first sample on a whole frame: every frame from
    the first sample's up to the first at or after the last sample's (that one clamped onto the
    last sample's time, so no pose is invented past the take)."""
    t = np.asarray(times, dtype=np.float64)
    if not rate > 0 or not np.isfinite(rate):
        raise ValueError(f"frame rate {rate!r}: expected a positive number of frames per second")
    if t.ndim != 1 or len(t) == 0:
        raise ValueError(f"sample times of shape {t.shape}: expected (F,) with F >= 1")
    span = (t[-1] - t[0]) * rate
    count = int(np.ceil(span - 1e-6)) + 1
    return np.minimum(t[0] + np.arange(count) / rate, t[-1])


def sample_poses(times: ArrayLike, local_quats: ArrayLike, root: ArrayLike, at: ArrayLike
                 ) -> tuple[Array, Array]:
    """Poses at times ``at`` (K,) (within the samples' span, else clamped to its ends) from
    samples at ``times`` (F,) not decreasing (a repeated time, as a live session may record,
    takes the first of its samples): local rotations ``local_quats`` (F, B, 4) slerped
    between the two samples around each time, ``root`` (F, 3) interpolated linearly. Returns
    (quats (K, B, 4), root (K, 3))."""
    t = np.asarray(times, dtype=np.float64)
    q = np.asarray(local_quats, dtype=np.float64)
    r = np.asarray(root, dtype=np.float64)
    at = np.clip(np.asarray(at, dtype=np.float64), t[0], t[-1])
    if len(t) == 1:
        return np.repeat(q, len(at), axis=0), np.repeat(r, len(at), axis=0)
    left = np.clip(np.searchsorted(t, at, side="right") - 1, 0, len(t) - 2)
    span = t[left + 1] - t[left]
    u = np.where(span > 0, (at - t[left]) / np.where(span > 0, span, 1.0), 0.0)
    quats = quat_wxyz_slerp(q[left], q[left + 1], u[:, None])
    return quats, r[left] + u[:, None] * (r[left + 1] - r[left])


def resample_avatar_frames(frames: AvatarFrames, rate: float) -> AvatarFrames:
    """``frames`` at the whole frames of ``rate`` that cover them (:func:`whole_frame_times`),
    the poses by :func:`sample_poses`; a frame is held where the nearer of its two samples was."""
    at = whole_frame_times(frames.times, rate)
    quats, root = sample_poses(frames.times, frames.local_quats, frames.root, at)
    nearest = np.clip(np.searchsorted(frames.times, at), 0, len(frames.times) - 1)
    before = np.clip(nearest - 1, 0, len(frames.times) - 1)
    closer = np.abs(frames.times[before] - at) < np.abs(frames.times[nearest] - at)
    held = frames.held[np.where(closer, before, nearest)]
    return AvatarFrames(frames.bone_names, at, quats, root, held)
