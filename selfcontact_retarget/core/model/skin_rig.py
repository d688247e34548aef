"""The part of an avatar's rig that its skin needs beyond the canonical bones: the rig bones
whose pose is not one canonical bone's rigid motion (a control rig's twist and tweak bones,
driven by constraints) and the bendy bones (B-bones) that deform the mesh along a spline.

A rig bone here is one of two kinds:

- a **follower** of canonical bone ``c``: it keeps its rest offset to ``c``, so its armature-space
  pose is ``A^-1 M_c A R`` (``A`` the armature's world matrix at calibration, ``M_c`` the canonical
  bone's motion ``W_c W0_c^-1``, ``R`` the bone's rest matrix); the static bone B stays in rest;
- **evaluated**: carried by its parent (``P_p R_p^-1 R L``, ``L`` its basis in the rig as stored,
  or ``R L`` without a parent) and then moved by its constraints in order, each blended in by its
  influence (location and scale linearly, rotation by slerp), in world space as Blender does. The
  constraints reproduced: Copy Transforms and Copy Location (world to world, default options),
  Damped Track (Y axis) and Stretch To (swing of Y, with or without keeping the volume), each
  with its target's head-to-tail point, and Armature (the weighted blend of its targets'
  deform motions, a B-bone target's at the segment its owner's rest head falls in). (Copy
  Scale is left out: every bone here keeps unit scale.)

The skin's matrices (the "palette" a vertex's influences index) are the B + 1 canonical motions,
then each B-bone's N + 1 segment-boundary deform matrices, then the deform motion of each
evaluated plain deform bone, all in the calibration's world.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import transforms as tf
from ..geometry.bbones import BBone, deform_matrices

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

COPY_TRANSFORMS, COPY_LOCATION, DAMPED_TRACK, STRETCH_TO, ARMATURE = 0, 1, 2, 3, 4
CONSTRAINT_KINDS = {"COPY_TRANSFORMS": COPY_TRANSFORMS, "COPY_LOCATION": COPY_LOCATION,
                    "DAMPED_TRACK": DAMPED_TRACK, "STRETCH_TO": STRETCH_TO,
                    "ARMATURE": ARMATURE}
"""The constraints reproduced, by Blender's type name, and the codes stored."""

NO_VOLUME, VOLUME_XZ = 0, 1


def slerp_rotations(a: Array, b: Array, w: float) -> Array:
    """Rotations (F, 3, 3) a fraction ``w`` of the way from ``a`` to ``b`` (shortest arc)."""
    qa = tf.quat_wxyz_from_matrix(a)
    qb = tf.quat_wxyz_from_matrix(b)
    dot = np.einsum("fi,fi->f", qa, qb)
    qb = np.where(dot[:, None] < 0, -qb, qb)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-8
    s = np.where(small, 1.0, np.sin(theta))
    ka = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / s)
    kb = np.where(small, w, np.sin(w * theta) / s)
    q = ka[:, None] * qa + kb[:, None] * qb
    return tf.matrix_from_quat_wxyz(q / np.linalg.norm(q, axis=-1, keepdims=True))


def axis_scales(m: Array) -> Array:
    """The lengths (F, 3) of the three axes of poses (F, 4, 4)."""
    return np.sqrt(np.einsum("fij,fij->fj", m[:, :3, :3], m[:, :3, :3]))


def blend_constraint(old: Array, new: Array, w: float) -> Array:
    """Blender's blend of a constraint's result into the matrix before it: location and scale
    linearly, rotation by slerp (F, 4, 4)."""
    if w >= 1.0 - 1e-9:
        return new
    so, sn = axis_scales(old), axis_scales(new)
    rot = slerp_rotations(old[:, :3, :3] / so[:, None], new[:, :3, :3] / sn[:, None], w)
    out = np.zeros_like(old)
    out[:, :3, :3] = rot * ((1.0 - w) * so + w * sn)[:, None]
    out[:, :3, 3] = (1.0 - w) * old[:, :3, 3] + w * new[:, :3, 3]
    out[:, 3, 3] = 1.0
    return out


def _swing_y(owner: Array, point: Array) -> Array:
    """``owner`` (F, 4, 4) turned by the shortest rotation that points its Y axis at ``point``
    (F, 3), its location and axis lengths kept (Damped Track's solution)."""
    scale = axis_scales(owner)
    rot = owner[:, :3, :3] / scale[:, None]
    direction = point - owner[:, :3, 3]
    far = np.linalg.norm(direction, axis=1) > 1e-9
    turn = tf.rotation_between(rot[:, :, 1], np.where(far[:, None], direction, rot[:, :, 1]))
    out = owner.copy()
    out[:, :3, :3] = (turn @ rot) * scale[:, None]
    return out


@dataclass(frozen=True)
class RigConstraint:
    """One constraint of an evaluated bone: ``kind`` (a code of ``CONSTRAINT_KINDS``), its
    ``target`` (a row of the :class:`SkinRig`), ``influence``, ``head_tail`` (the target's point
    from head 0 to tail 1), and for Stretch To its ``rest_length`` (world units), ``volume``
    (``NO_VOLUME`` or ``VOLUME_XZ``) and ``bulge``. An Armature constraint has ``targets``
    (rows) with ``weights``, and per target the B-bone ``segments`` boundary its owner's rest
    head falls after (-1: the target's plain motion) and the ``blends`` towards the next one
    (``target`` is then its first target)."""

    kind: int
    target: int
    influence: float = 1.0
    head_tail: float = 0.0
    rest_length: float = 0.0
    volume: int = NO_VOLUME
    bulge: float = 1.0
    targets: tuple[int, ...] = ()
    weights: tuple[float, ...] = ()
    segments: tuple[int, ...] = ()
    blends: tuple[float, ...] = ()


@dataclass(frozen=True, eq=False)
class SkinRig:
    """The rig bones a skin needs, in dependency order (a parent, target or handle comes before
    the bones that read it): ``names`` (K,), ``rest`` (K, 4, 4) armature-space rest matrices,
    ``lengths`` (K,), ``follow`` (K,) the canonical bone each follower keeps to (-1: evaluated),
    ``parent`` (K,) an evaluated bone's parent row (-1: none), ``basis`` (K, 4, 4) its basis,
    ``constraints`` (K,) its constraints; ``armature`` (4, 4) the armature's world matrix;
    ``bbones`` (row, settings, start handle row, end handle row; -1 for none) per B-bone,
    ``deform`` the rows of plain deform bones with palette entries of their own (evaluated, or
    kept off their rest by the rig), and ``offset`` (K, 4, 4) the armature-space pose each
    follower has when the canonical bones are at rest (None: its rest matrix)."""

    names: tuple[str, ...]
    rest: Array
    lengths: Array
    follow: IntArray
    parent: IntArray
    basis: Array
    constraints: tuple[tuple[RigConstraint, ...], ...]
    armature: Array
    bbones: tuple[tuple[int, BBone, int, int], ...] = ()
    deform: tuple[int, ...] = ()
    offset: Array | None = None

    def __post_init__(self) -> None:
        k = len(self.names)
        for name, value, shape in (("rest", self.rest, (k, 4, 4)), ("lengths", self.lengths, (k,)),
                                   ("follow", self.follow, (k,)), ("parent", self.parent, (k,)),
                                   ("basis", self.basis, (k, 4, 4)),
                                   ("armature", self.armature, (4, 4))):
            if np.shape(value) != shape:
                raise ValueError(f"SkinRig.{name}: expected shape {shape}, got {np.shape(value)}")
        if self.offset is not None and np.shape(self.offset) != (k, 4, 4):
            raise ValueError(f"SkinRig.offset: expected shape {(k, 4, 4)}, got "
                             f"{np.shape(self.offset)}")
        if len(self.constraints) != k:
            raise ValueError(f"SkinRig.constraints: expected {k} rows, got "
                             f"{len(self.constraints)}")
        for row in range(k):
            reads = [t for c in self.constraints[row] for t in (c.target, *c.targets)] \
                + [int(self.parent[row])]
            if any(r >= row for r in reads):
                raise ValueError(f"SkinRig: bone {self.names[row]!r} reads a bone that comes "
                                 "after it (expected dependency order)")
        for row, _, start, end in self.bbones:
            if not (0 <= row < k and -1 <= start < k and -1 <= end < k):
                raise ValueError(f"SkinRig.bbones: rows out of range ({row}, {start}, {end})")

    @classmethod
    def empty(cls, armature: ArrayLike) -> SkinRig:
        """A rig of no bones: its palette is the canonical motions alone (a skin that blends
        more than four canonical bones per vertex, as the mesh does)."""
        none = np.zeros((0, 4, 4))
        return cls((), none, np.zeros(0), np.zeros(0, dtype=np.int64),
                   np.zeros(0, dtype=np.int64), none.copy(), (),
                   np.asarray(armature, dtype=np.float64))

    @property
    def palette_size(self) -> int:
        """Matrices after the canonical motions: the B-bones' boundaries and the deform bones."""
        return sum(b.segments + 1 for _, b, _, _ in self.bbones) + len(self.deform)

    def bbone_columns(self, canonical: int) -> list[int]:
        """The first palette column of each B-bone's boundaries, after ``canonical`` columns."""
        out, at = [], canonical
        for _, b, _, _ in self.bbones:
            out.append(at)
            at += b.segments + 1
        return out

    def poses(self, motions: ArrayLike) -> Array:
        """Armature-space pose matrices (F, K, 4, 4) of the bones at canonical motions
        (F, B + 1, 4, 4) (world, the static bone last)."""
        m = np.asarray(motions, dtype=np.float64)
        a = self.armature
        a_inv = np.linalg.inv(a)
        f = len(m)
        out = np.empty((f, len(self.names), 4, 4))
        offset = self.rest if self.offset is None else self.offset
        for k in range(len(self.names)):
            c = int(self.follow[k])
            if c >= 0:
                out[:, k] = a_inv @ m[:, c] @ a @ offset[k]
                continue
            p = int(self.parent[k])
            local = self.rest[k] @ self.basis[k]
            start = out[:, p] @ np.linalg.inv(self.rest[p]) @ local if p >= 0 else \
                np.broadcast_to(local, (f, 4, 4))
            world = a @ start
            for con in self.constraints[k]:
                solution = self._deformed(con, world, out) if con.kind == ARMATURE else \
                    self._solution(con, world, a @ out[:, con.target], con.target)
                world = blend_constraint(world, solution, con.influence)
            out[:, k] = a_inv @ world
        return out

    def _solution(self, con: RigConstraint, owner: Array, target: Array, row: int) -> Array:
        point = target[:, :3, 3] + con.head_tail * self.lengths[row] * target[:, :3, 1]
        if con.kind == COPY_TRANSFORMS:
            out = target.copy()
            out[:, :3, 3] = point
            return out
        if con.kind == COPY_LOCATION:
            out = owner.copy()
            out[:, :3, 3] = point
            return out
        out = _swing_y(owner, point)
        if con.kind == STRETCH_TO and con.rest_length > 0:
            stretch = np.linalg.norm(point - owner[:, :3, 3], axis=1) / con.rest_length
            unit = out[:, :3, :3] / axis_scales(out)[:, None]
            side = np.sqrt(1.0 / np.maximum(stretch, 1e-9)) ** con.bulge \
                if con.volume == VOLUME_XZ else np.ones_like(stretch)
            out[:, :3, :3] = unit * np.stack([side, stretch, side], axis=-1)[:, None]
        return out

    def _deformed(self, con: RigConstraint, owner: Array, poses: Array) -> Array:
        """An Armature constraint's solution: ``owner`` (F, 4, 4, world) moved by the weighted
        mean of its targets' deform motions."""
        by_row = {row: (b, s, e) for row, b, s, e in self.bbones}
        total = np.zeros((len(owner), 4, 4))
        for t, w, seg, blend in zip(con.targets, con.weights, con.segments, con.blends,
                                    strict=True):
            if seg >= 0 and t in by_row:
                b, start, end = by_row[t]
                mats = self.bbone_deform(poses, t, b, start, end)
                motion = (1.0 - blend) * mats[:, seg] + blend * mats[:, seg + 1]
            else:
                motion = poses[:, t] @ np.linalg.inv(self.rest[t])
            total += w * motion
        weight = sum(con.weights)
        if weight <= 0:
            return owner
        return self.armature @ (total / weight) @ np.linalg.inv(self.armature) @ owner

    def palette(self, motions: ArrayLike) -> Array:
        """The skin's matrices (F, B + 1 + P, 4, 4) at canonical motions (F, B + 1, 4, 4): the
        motions, each B-bone's boundary deform matrices and each evaluated deform bone's
        motion, all world to world."""
        m = np.asarray(motions, dtype=np.float64)
        poses = self.poses(m)
        a, a_inv = self.armature, np.linalg.inv(self.armature)
        parts = [m]
        for row, bbone, start, end in self.bbones:
            parts.append(a @ self.bbone_deform(poses, row, bbone, start, end) @ a_inv)
        for row in self.deform:
            parts.append((a @ poses[:, row] @ np.linalg.inv(self.rest[row]) @ a_inv)[:, None])
        return np.concatenate(parts, axis=1)

    @cached_property
    def _rest_shapes(self) -> dict[int, Array]:
        """Each B-bone's boundary frames at rest (N + 1, 4, 4), by row."""
        out = {}
        for row, bbone, start, end in self.bbones:
            prev, next_ = (None if h < 0 else self.rest[h] for h in (start, end))
            out[row] = bbone.boundaries(self.rest[row], prev, next_, prev, next_, rest=True)
        return out

    def bbone_deform(self, poses: Array, row: int, bbone: BBone, start: int, end: int
                     ) -> Array:
        """One B-bone's boundary deform matrices (F, N + 1, 4, 4), armature space."""
        def handle(h: int, at: Array | None) -> Array | None:
            return None if h < 0 else (self.rest[h] if at is None else at[:, h])

        pose_shape = bbone.boundaries(poses[:, row], handle(start, poses), handle(end, poses),
                                      handle(start, None), handle(end, None))
        return deform_matrices(bbone, poses[:, row], self.rest[row], pose_shape,
                               self._rest_shapes[row][None])


__all__ = ["ARMATURE", "CONSTRAINT_KINDS", "COPY_LOCATION", "COPY_TRANSFORMS", "DAMPED_TRACK",
           "NO_VOLUME", "STRETCH_TO", "VOLUME_XZ", "RigConstraint", "SkinRig", "axis_scales",
           "blend_constraint", "slerp_rotations"]
