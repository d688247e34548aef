"""Bendy bones (B-bones): the spline a bone with several segments bends along, its segments'
deform matrices and which two segments move a rest point, as Blender's Armature modifier
computes them (``BKE_pchan_bbone_spline_setup`` and ``b_bone_deform`` in Blender's
``armature.cc`` and ``armature_deform.cc``; the maths is restated here, in numpy).

In the bone's own space the bone runs from its head (0, 0, 0) to its tail (0, L, 0). The spline
is the cubic Bezier curve from head to tail whose inner control points are the handles: each the
direction to the neighbouring (handle) bone, scaled by the ease and a circle factor, plus the
curve-in/out offsets. Its N + 1 boundary frames (N segments) sit at parameters that divide the
polyline of 32 equal steps of the curve by length; each frame's Y axis is the curve's tangent,
rolled by the interpolated roll (the handles' own rolls plus the roll-in/out settings), and its X
and Z axes scaled by the interpolated scale-in/out. A segment boundary's deform matrix (armature
space) is ``pose_mat @ P_a @ R_a^-1 @ arm_mat^-1`` with ``P_a`` the boundary frame at the pose
and ``R_a`` at rest. A rest point at height ``y`` along the bone (the "straight" mapping) is
moved by the boundaries ``floor(y / L * N)`` and the next, blended linearly by the fraction.

Not modelled (the rigs this reads keep them at their defaults): non-uniform scale of the bone's
pose (Blender's ``do_scale``), handle scale flags with scaled handle bones, and the "curved"
vertex mapping (the straight mapping is used in its place).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import transforms

Array = NDArray[np.float64]

CURVE_STEPS = 32
"""Steps of the polyline over which the boundaries are spaced by length (Blender's
``MAX_BBONE_SUBDIV``)."""

HANDLE_AUTO, HANDLE_ABSOLUTE, HANDLE_RELATIVE, HANDLE_TANGENT = 0, 1, 2, 3
HANDLE_TYPES = {"AUTO": HANDLE_AUTO, "ABSOLUTE": HANDLE_ABSOLUTE, "RELATIVE": HANDLE_RELATIVE,
                "TANGENT": HANDLE_TANGENT}
"""Blender's handle types by name, and the codes stored."""


def roll_frames(axis: ArrayLike, roll: ArrayLike) -> Array:
    """Rotations (..., 3, 3) whose Y axis is ``axis`` (..., 3) (normalised here), turned by
    ``roll`` (...,) radians about it from the shortest turn of Y onto the axis (Blender's
    ``vec_roll_to_mat3``); at -Y the half turn about Z."""
    n = transforms.normalized(axis)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    one_plus_y = 1.0 + y
    off_axis = x * x + z * z
    near = (one_plus_y <= 6.1e-3) & (off_axis <= 2.5e-4 ** 2)
    # near -Y, 1 + y loses its digits: the series of sqrt in x and z stands for it
    theta = np.where(one_plus_y > 6.1e-3, one_plus_y, 0.5 * off_axis + 0.125 * off_axis ** 2)
    safe = np.where(near, 1.0, theta)
    out = np.empty((*n.shape[:-1], 3, 3))
    out[..., 0, 0] = 1.0 - x * x / safe
    out[..., 0, 1] = x
    out[..., 0, 2] = -x * z / safe
    out[..., 1, 0] = -x
    out[..., 1, 1] = y
    out[..., 1, 2] = -z
    out[..., 2, 0] = -x * z / safe
    out[..., 2, 1] = z
    out[..., 2, 2] = 1.0 - z * z / safe
    out[near] = np.diag([-1.0, -1.0, 1.0])
    return transforms.axis_angle_matrix(n, np.asarray(roll, dtype=np.float64)) @ out


def roll_of(rotation: ArrayLike, axis: ArrayLike) -> Array:
    """The roll (...,) of ``rotation`` (..., 3, 3) about ``axis`` (..., 3): the twist about Y
    of the rotation taken relative to :func:`roll_frames` of the axis with no roll (the
    swing-twist split; Blender's ``mat3_vec_to_roll``)."""
    base = roll_frames(axis, np.zeros(np.shape(axis)[:-1]))
    q = transforms.quat_wxyz_from_matrix(np.swapaxes(base, -1, -2)
                                         @ np.asarray(rotation, dtype=np.float64))
    twist = 2.0 * np.arctan2(q[..., 2], q[..., 0])
    return np.where(twist > np.pi, twist - 2 * np.pi,
                    np.where(twist < -np.pi, twist + 2 * np.pi, twist))


def _circle_factor(a: Array, b: Array) -> Array:
    """The handle length (...,) (over the bone's length, times 0.75) that makes a cubic with
    unit end tangents ``a`` and ``b`` (..., 3) nearest a circular arc."""
    dot = np.einsum("...i,...i->...", a, b)
    half = np.arccos(np.clip(dot, -1.0, 1.0)) / 2.0
    s = np.where(np.abs(np.sin(half)) < 1e-12, 1.0, np.sin(half))
    arc = (1.0 - np.cos(half)) / (2.0 * s) / s
    return np.where(dot > 1.0 - 1e-5, 0.25, np.where(dot < -1.0 + 1e-5, 0.5, arc))


def _unit_or(v: Array, fallback: tuple[float, float, float], epsilon: float) -> Array:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(norm < epsilon, np.asarray(fallback), v / np.where(norm < epsilon, 1.0,
                                                                         norm))


def _bezier(controls: Array, t: Array) -> tuple[Array, Array]:
    """Points and (unnormalised) tangents (..., T, 3) of cubics ``controls`` (..., 4, 3) at
    parameters ``t`` (T,) or (..., T) (de Casteljau)."""
    c = controls[..., None, :, :]
    s = np.asarray(t)[..., :, None, None]
    a = c[..., :3, :] + s * (c[..., 1:, :] - c[..., :3, :])
    b = a[..., :2, :] + s * (a[..., 1:, :] - a[..., :2, :])
    tangent = b[..., 1, :] - b[..., 0, :]
    return b[..., 0, :] + np.asarray(t)[..., :, None] * tangent, tangent


def _spaced_parameters(controls: Array, scales: Array) -> Array:
    """Parameters (..., N + 1) of the N + 1 boundaries along cubics ``controls`` (..., 4, 3):
    the 32-step polyline divided by length in proportion to the segments' ``scales`` (N,)."""
    steps = np.arange(CURVE_STEPS + 1) / CURVE_STEPS
    points, _ = _bezier(controls, steps)
    run = np.concatenate([np.zeros((*points.shape[:-2], 1)), np.cumsum(
        np.linalg.norm(np.diff(points, axis=-2), axis=-1), axis=-1)], axis=-1)
    goal = run[..., -1:] * np.cumsum(scales)[:-1] / scales.sum()  # (..., N - 1)
    # the first polyline point at or past each goal (the step it falls in ends there)
    k = np.clip(np.sum(run[..., None, :] <= goal[..., :, None], axis=-1), 1, CURVE_STEPS)
    lo = np.take_along_axis(run, k - 1, axis=-1)
    hi = np.take_along_axis(run, k, axis=-1)
    frac = np.where(hi > lo, (hi - goal) / np.where(hi > lo, hi - lo, 1.0), 0.0)
    inner = (k - frac) / CURVE_STEPS
    ones = np.ones((*goal.shape[:-1], 1))
    return np.concatenate([0.0 * ones, inner, ones], axis=-1)


def _end_axis(first: Array, second: Array) -> Array:
    """An end frame's axis (..., 3): the first derivative, faded towards the second where the
    handle is very short."""
    l1 = np.einsum("...i,...i->...", first, first)
    l2 = np.einsum("...i,...i->...", second, second)
    ratio = np.where(l2 > 0, l1 / np.where(l2 > 0, l2, 1.0), 1.0)
    fade = np.where((l2 > 0) & (ratio < 0.01), 0.1 - np.sqrt(ratio), 0.0)
    return first + fade[..., None] * second


@dataclass(frozen=True)
class BBone:
    """One B-bone's settings as Blender stores them: ``segments`` N, rest ``length``;
    ``handles`` the (start, end) handle types (``HANDLE_*``), whether each handle bone is a
    B-bone itself (``handle_bbone``) and its rest length (``handle_lengths``); ``ease`` (2,)
    (the bone's ease in/out plus the pose bone's), ``rest_ease`` (2,) the bone's alone;
    ``roll`` and ``rest_roll`` (2,) likewise (a start roll that adds the previous bone's end
    roll already holds it); ``curve`` and
    ``rest_curve`` (4,) curve-in x, z and curve-out x, z; ``scale_in``, ``scale_out`` and their
    rest values (3,); ``scale_easing`` Blender's "scale easing" option."""

    segments: int
    length: float
    handles: tuple[int, int]
    handle_bbone: tuple[bool, bool]
    handle_lengths: tuple[float, float] = (1.0, 1.0)
    ease: tuple[float, float] = (1.0, 1.0)
    rest_ease: tuple[float, float] = (1.0, 1.0)
    roll: tuple[float, float] = (0.0, 0.0)
    rest_roll: tuple[float, float] = (0.0, 0.0)
    curve: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rest_curve: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    scale_in: tuple[float, float, float] = (1.0, 1.0, 1.0)
    scale_out: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rest_scale_in: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rest_scale_out: tuple[float, float, float] = (1.0, 1.0, 1.0)
    scale_easing: bool = False

    def __post_init__(self) -> None:
        if self.segments < 2 or self.length <= 0:
            raise ValueError(f"BBone: expected at least 2 segments and a positive length, got "
                             f"{self.segments} and {self.length}")

    def boundaries(self, bone: ArrayLike, prev: ArrayLike | None, next_: ArrayLike | None,
                   prev_rest: ArrayLike | None = None, next_rest: ArrayLike | None = None,
                   rest: bool = False) -> Array:
        """The N + 1 boundary frames (..., N + 1, 4, 4) in the bone's own space, for the bone's
        armature-space matrix ``bone`` (..., 4, 4) and its handle bones' ``prev`` and ``next_``
        (None: no handle); a relative handle also needs the handle bone's rest matrix
        (``prev_rest``, ``next_rest``). ``rest``: the rest shape (``bone`` and the handles are
        then the rest matrices, the pose bone's settings left out)."""
        m = np.asarray(bone, dtype=np.float64)
        length = self.length
        inverse = np.linalg.inv(m)
        head, tail = m[..., :3, 3], (m @ np.array([0.0, length, 0.0, 1.0]))[..., :3]
        ease, roll, curve = ((self.rest_ease, self.rest_roll, self.rest_curve) if rest
                             else (self.ease, self.roll, self.curve))
        s_in = np.asarray(self.rest_scale_in if rest else self.scale_in, dtype=np.float64)
        s_out = np.asarray(self.rest_scale_out if rest else self.scale_out, dtype=np.float64)
        ease = np.array(ease, dtype=np.float64)
        curve = np.array(curve, dtype=np.float64)
        if self.scale_easing:
            ease = ease * np.array([s_in[1], s_out[1]])
            curve = curve * np.array([s_in[1], s_in[1], s_out[1], s_out[1]])
        shape = m.shape[:-2]
        epsilon = 1e-5 * length
        roll1 = np.zeros(shape)
        roll2 = np.zeros(shape)
        h1 = np.broadcast_to(np.array([0.0, 1.0, 0.0]), (*shape, 3)).copy()
        h2 = h1.copy()
        if prev is not None:
            p = np.asarray(prev, dtype=np.float64)
            local = transforms.transform_points(inverse, self._handle_point(
                0, p, prev_rest, head, rest))
            chained = self.handle_bbone[0] and self.handles[0] in (HANDLE_AUTO, HANDLE_ABSOLUTE)
            if chained:
                local = local - np.array([0.0, length, 0.0])
            h1 = -_unit_or(local, (0.0, -1.0, 0.0), epsilon)
            if not chained:
                roll1 = roll_of((inverse @ p)[..., :3, :3], h1)
        if next_ is not None:
            q = np.asarray(next_, dtype=np.float64)
            local = transforms.transform_points(inverse, self._handle_point(
                1, q, next_rest, tail, rest))
            if not (self.handle_bbone[1] and self.handles[1] in (HANDLE_AUTO, HANDLE_ABSOLUTE)):
                local = local - np.array([0.0, length, 0.0])
            h2 = _unit_or(local, (0.0, 1.0, 0.0), epsilon)
            roll2 = roll_of((inverse @ q)[..., :3, :3], h2)
        circle = length * _circle_factor(h1, h2) / 0.75
        h1 = h1 * (ease[0] * circle)[..., None]
        h2 = h2 * (-ease[1] * circle)[..., None]
        roll1 = roll1 + roll[0]
        roll2 = roll2 + roll[1]
        h1 = h1 + np.array([curve[0], 0.0, curve[1]])
        h2 = h2 + np.array([curve[2], 0.0, curve[3]])
        return self._frames(h1, h2, roll1, roll2, s_in, s_out)

    def _handle_point(self, end: int, handle: Array, handle_rest: ArrayLike | None,
                      anchor: Array, rest: bool) -> Array:
        """The point (..., 3, armature space) a handle (``end`` 0 the start, 1 the end) pulls
        the spline towards, by its type: for an automatic or absolute handle the handle bone's
        head (start) or tail (end); for a relative one the bone's own head or tail moved as the
        handle bone's head moved from its rest; for a tangent one the head or tail moved back or
        on by the handle bone's own head-to-tail."""
        kind, sign = self.handles[end], (-1.0, 1.0)[end]
        h_head = handle[..., :3, 3]
        h_tail = (handle @ np.array([0.0, self.handle_lengths[end], 0.0, 1.0]))[..., :3]
        if kind == HANDLE_RELATIVE:
            return anchor if rest else \
                anchor + sign * (h_head - np.asarray(handle_rest)[..., :3, 3])
        if kind == HANDLE_TANGENT:
            return anchor + sign * (h_tail - h_head)
        return h_tail if end else h_head

    def _frames(self, h1: Array, h2: Array, roll1: Array, roll2: Array, s_in: Array,
                s_out: Array) -> Array:
        n, length = self.segments, self.length
        shape = h1.shape[:-1]
        controls = np.zeros((*shape, 4, 3))
        controls[..., 1, :] = h1
        controls[..., 3, 1] = length
        controls[..., 2, :] = controls[..., 3, :] + h2
        log_in, log_out = np.log(max(s_in[1], 1e-4)), np.log(max(s_out[1], 1e-4))
        scales = np.exp(log_in + (log_out - log_in) * np.arange(n) / (n - 1))
        t = _spaced_parameters(controls, scales)  # (..., N + 1)
        first = np.diff(controls, axis=-2)  # (..., 3, 3)
        second = np.diff(first, axis=-2)  # (..., 2, 3)
        pos, axis = _bezier(controls, t)
        pos[..., 0, :], pos[..., -1, :] = controls[..., 0, :], controls[..., 3, :]
        axis[..., 0, :] = _end_axis(first[..., 0, :], second[..., 0, :])
        axis[..., -1, :] = _end_axis(first[..., 2, :], -second[..., 1, :])
        fac = np.arange(n + 1) / n
        roll = roll1[..., None] + (roll2 - roll1)[..., None] * fac
        sx = s_in[0] + (s_out[0] - s_in[0]) * fac
        sz = s_in[2] + (s_out[2] - s_in[2]) * fac
        out = np.zeros((*shape, n + 1, 4, 4))
        out[..., :3, :3] = roll_frames(axis, roll)
        out[..., :3, 0] *= sx[:, None]
        out[..., :3, 2] *= sz[:, None]
        out[..., :3, 3] = pos
        out[..., 3, 3] = 1.0
        return out


def deform_matrices(bbone: BBone, pose: ArrayLike, rest: ArrayLike, pose_boundaries: Array,
                    rest_boundaries: Array) -> Array:
    """The boundaries' deform matrices (..., N + 1, 4, 4) in armature space:
    ``pose @ P_a @ R_a^-1 @ rest^-1`` for the bone's pose and rest matrices (..., 4, 4) and
    the boundary frames at the pose and at rest (..., N + 1, 4, 4)."""
    p = np.asarray(pose, dtype=np.float64)[..., None, :, :]
    r_inv = np.linalg.inv(np.asarray(rest, dtype=np.float64))[..., None, :, :]
    return p @ pose_boundaries @ np.linalg.inv(rest_boundaries) @ r_inv


def segment_blend(bbone: BBone, rest: ArrayLike, points: ArrayLike
                  ) -> tuple[NDArray[np.int64], Array]:
    """For rest points (P, 3) in armature space, the first of the two boundaries that move each
    (P,) and the weight of the second (P,) (Blender's straight mapping), for the bone's rest
    matrix ``rest`` (4, 4)."""
    local = transforms.transform_points(np.linalg.inv(np.asarray(rest, dtype=np.float64)),
                                        np.asarray(points, dtype=np.float64))
    n = bbone.segments
    along = np.clip(local[:, 1] / bbone.length, 0.0, 1.0) * n
    index = np.clip(np.floor(along), 0, n - 1).astype(np.int64)
    return index, np.clip(along - index, 0.0, 1.0)


__all__ = ["CURVE_STEPS", "HANDLE_ABSOLUTE", "HANDLE_AUTO", "HANDLE_RELATIVE", "HANDLE_TANGENT",
           "HANDLE_TYPES", "BBone", "deform_matrices", "roll_frames", "roll_of",
           "segment_blend"]
