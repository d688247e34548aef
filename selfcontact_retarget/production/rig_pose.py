"""Canonical avatar poses -> the rig's pose-bone ``matrix_basis`` (bpy-free).

The solver gives, per canonical bone b, a world frame ``W_b`` in the world the avatar was
calibrated in (its rest frame there is ``W0_b``). The rig bone r mapped to b moves by the same
rigid motion ``D_b = W_b W0_b^-1``; in armature space (``A`` the armature's world matrix at
calibration, ``R_r`` the rest matrix ``Bone.matrix_local``) its pose matrix is

    P_r = A^-1 D_b A R_r.

Blender composes a child's pose matrix as ``P_r = P_p R_p^-1 R_r B_r`` (``B_r`` its
``matrix_basis``, inherit rotation and scale on), the root's as ``P_r = R_r B_r``; so

    B_r = R_r^-1 R_p P_p^-1 P_r.

The canonical skeleton's joints need not sit on the rig's bone heads: a canonical clavicle starts
on the spine where the rig's clavicle bone starts beside it, and a rig without metacarpal bones
has its finger bases carried by the solver's canonical metacarpals. Two ways to write that:

- ``follow_joints`` (the default): every mapped bone takes its whole basis, translation
  included, so the rig reproduces the solver's pose exactly and contacts land where they were
  solved (a clavicle or a finger base may then move off its parent's rest offset);
- ``follow_joints=False``: only the root-most mapped bones (the pelvis) are translated; the
  others take their rotations (still exact: a child's rotation does not depend on where its
  parent is) and stay on their parents, which keeps the rig's shape but moves the hands by
  however far the shoulders' canonical joints sit from the rig's.

Rig bones that are not mapped (a "Root" bone above the pelvis, twist bones) keep a given basis
(identity by default) and carry their children as Blender would.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.formats.profiles import AvatarProfile
from ..core.geometry import transforms as tf
from ..core.model.pose import rest_local_frames, world_from_local
from .bone_tree import (
    all_rigid,
    alternating,
    ancestry,
    canonical_path,
    depths,
)

Array = NDArray[np.float64]

__all__ = ["TAKE_BLOCK", "BasisChains", "RigPoseMap"]

TAKE_BLOCK = 128
"""Frames that :meth:`BasisChains.take_bases` works at a time: about 50 mapped bones' 4x4
matrices over 128 frames are 400 kB, a step's temporaries a few times that, where a long take's
do not stay in the processor's cache (on 9000 frames, blocks of 128 took 0.07 to 0.10 s, one
block 0.13 to 0.25 s)."""


@dataclass(frozen=True, eq=False)
class _Level:
    """Rig bones at one depth: those driven (``driven`` rig indices, ``driven_parent`` their
    parents or -1, ``driven_k`` their row among the mapped bones) and those carried along."""

    driven: NDArray[np.int64]
    driven_parent: NDArray[np.int64]
    driven_k: NDArray[np.int64]
    driven_free: NDArray[np.bool_]
    carried: NDArray[np.int64]
    carried_parent: NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class RigPoseMap:
    """How canonical poses of one avatar profile become its rig's pose-bone bases.

    ``rig_bones`` (R,) every bone of the armature, ``parents`` (R,) their parent indices (-1:
    none), ``rig_rest`` (R, 4, 4) their rest matrices in armature space; ``mapped`` (M,) the rig
    bones that are driven, ``canonical`` (M,) the canonical bone driving each and
    ``translated`` (M,) whether it takes a translation (all of them with ``follow_joints``, else
    the root-most mapped bones)."""

    profile: AvatarProfile
    rig_bones: tuple[str, ...]
    parents: NDArray[np.int64]
    rig_rest: Array
    mapped: NDArray[np.int64]
    canonical: NDArray[np.int64]
    translated: NDArray[np.bool_]
    _offsets: Array
    _right: Array
    _levels: tuple[_Level, ...]
    _rigid: bool

    @classmethod
    def build(cls, profile: AvatarProfile, rig_bones: Sequence[str],
              parents: Sequence[str | None], rig_rest: ArrayLike,
              follow_joints: bool = True) -> RigPoseMap:
        """From the armature's bones: names (R,), parent names (R,) (None for a root) and rest
        matrices (R, 4, 4) in armature space. ValueError when the profile maps a bone the
        armature lacks."""
        names = tuple(rig_bones)
        index = {n: i for i, n in enumerate(names)}
        rest = np.array(rig_rest, dtype=np.float64)
        if rest.shape != (len(names), 4, 4) or len(parents) != len(names):
            raise ValueError(f"expected {len(names)} parents and rest matrices "
                             f"({len(names)}, 4, 4), got {len(parents)} and {rest.shape}")
        # Blender stores rest matrices in float32: make their rotations orthonormal once, so
        # the bases below are rotations up to rounding.
        rest[:, :3, :3] = tf.orthonormalized(rest[:, :3, :3])
        parent_idx = np.array([-1 if p is None else index[p] for p in parents], dtype=np.int64)
        topo = profile.body.topology
        lacking = sorted(r for r in profile.rig.bone_map.values() if r not in index)
        if lacking:
            raise ValueError(f"the avatar profile of {profile.name!r} maps rig bones the "
                             f"armature lacks: {', '.join(lacking[:6])}"
                             f"{' ...' if len(lacking) > 6 else ''}; expected the armature it "
                             "was calibrated on")
        pairs = sorted((index[r], topo.bone_index[c]) for c, r in profile.rig.bone_map.items()
                       if c in topo.bone_index)
        mapped = np.array([p[0] for p in pairs], dtype=np.int64)
        canonical = np.array([p[1] for p in pairs], dtype=np.int64)
        # the rest offset of each bone under its parent: R_p^-1 R_r (R_r for a root)
        offsets = rest.copy()
        child = parent_idx >= 0
        offsets[child] = np.linalg.inv(rest[parent_idx[child]]) @ rest[child]
        # P_r = A^-1 W_b (W0_b^-1 A R_r): the constant right factor once
        a = profile.rig.armature_matrix
        w0 = profile.body.skeleton.rest_frames
        right = tf.rigid_inverse(w0[canonical]) @ a @ rest[mapped]
        driven_k = np.full(len(names), -1, dtype=np.int64)
        driven_k[mapped] = np.arange(len(mapped))
        depth = depths(parent_idx)
        free = np.zeros(len(names), dtype=bool)  # mapped bones that take a translation
        for r in mapped:
            p = parent_idx[r]
            while p >= 0 and driven_k[p] < 0:
                p = parent_idx[p]
            free[r] = p < 0 or follow_joints
        levels = []
        for d in range(int(depth.max()) + 1 if len(depth) else 0):
            at = np.flatnonzero(depth == d)
            dr = at[driven_k[at] >= 0]
            ca = at[driven_k[at] < 0]
            levels.append(_Level(dr, parent_idx[dr], driven_k[dr], free[dr], ca,
                                 parent_idx[ca]))
        lin = a[:3, :3]
        gram = lin.T @ lin
        similarity = bool(np.allclose(gram, np.eye(3) * gram[0, 0], atol=1e-9 * gram[0, 0])
                          and np.allclose(a[3], (0, 0, 0, 1)))
        return cls(profile, names, parent_idx, rest, mapped, canonical, free[mapped], offsets,
                   right, tuple(levels), similarity)

    @property
    def mapped_names(self) -> tuple[str, ...]:
        return tuple(self.rig_bones[i] for i in self.mapped)

    def armature_pose_from_canonical_world(self, frames: ArrayLike,
                                           base_basis: ArrayLike | None = None
                                           ) -> tuple[Array, Array]:
        """Canonical world frames (..., B, 4, 4) -> (pose matrices (..., R, 4, 4) in armature
        space, bases (..., R, 4, 4)) of every rig bone. Unmapped bones keep ``base_basis``
        (R, 4, 4) (identity when None)."""
        w = np.asarray(frames, dtype=np.float64)
        batch = w.shape[:-3]
        n = len(self.rig_bones)
        # Worked bone-major, (R, F, 4, 4): a depth's gathers from its parents and its products
        # then run on whole contiguous blocks of frames, not on a few bones strided through
        # every frame.
        by_bone = np.moveaxis(w.reshape(-1, *w.shape[-3:]), 1, 0)
        a_inv = np.linalg.inv(self.profile.rig.armature_matrix)
        target = a_inv @ by_bone[self.canonical] @ self._right[:, None]
        base = np.broadcast_to(np.eye(4) if base_basis is None else
                               np.asarray(base_basis, dtype=np.float64), (n, 4, 4))
        frame_count = by_bone.shape[1]
        pose = np.empty((n, frame_count, 4, 4))
        basis = np.empty((n, frame_count, 4, 4))
        rigid = self._rigid and (base_basis is None or all_rigid(
            base[np.setdiff1d(np.arange(n), self.mapped)]))
        # One vectorised step per depth of the rig's tree, parents before children.
        for lv in self._levels:
            if lv.driven.size:
                carried = self._carried(pose, lv.driven, lv.driven_parent)
                b = self._relative(carried, target[lv.driven_k], rigid)
                if not lv.driven_free.all():
                    b[~lv.driven_free, :, :3, 3] = 0.0
                basis[lv.driven] = b
                pose[lv.driven] = carried @ b
            if lv.carried.size:
                carried = self._carried(pose, lv.carried, lv.carried_parent)
                basis[lv.carried] = base[lv.carried, None]
                pose[lv.carried] = carried @ base[lv.carried, None]
        return self._batch_first(pose, batch), self._batch_first(basis, batch)

    @staticmethod
    def _batch_first(by_bone: Array, batch: tuple[int, ...]) -> Array:
        """(R, F, 4, 4) -> (*batch, R, 4, 4), a view where the batch is one axis or none."""
        return np.moveaxis(by_bone, 0, 1).reshape(*batch, by_bone.shape[0], 4, 4)

    @staticmethod
    def _relative(carried: Array, target: Array, rigid: bool) -> Array:
        """``carried^-1 @ target`` (..., 4, 4). With a similarity armature matrix and rigid
        bases on the unmapped bones (``rigid``) every pose matrix here is rigid (a rigid motion
        conjugated by a similarity is rigid): then ``[Rc^T Rt | Rc^T (tt - tc)]``, one 3x3 by
        3x4 product and no inverse."""
        if not rigid:
            return np.linalg.inv(carried) @ target
        rt = np.swapaxes(carried[..., :3, :3], -1, -2)
        out = np.empty_like(target)
        np.matmul(rt, target[..., :3, :], out=out[..., :3, :])
        out[..., :3, 3:] -= rt @ carried[..., :3, 3:]
        out[..., 3, :] = target[..., 3, :]
        return out

    def _carried(self, pose: Array, bones: NDArray[np.int64],
                 parents: NDArray[np.int64]) -> Array:
        """Where ``bones`` would be with an identity basis, (len(bones), F, 4, 4) from the
        bone-major ``pose`` (R, F, 4, 4): P_p R_p^-1 R_r (R_r for roots)."""
        offsets = self._offsets[bones, None]
        has = parents >= 0
        if has.all():  # the usual case below the roots: one stacked product
            return pose[parents] @ offsets
        out = np.broadcast_to(offsets, (len(bones), *pose.shape[1:])).copy()
        if has.any():
            out[has] = pose[parents[has]] @ offsets[has]
        return out

    def basis_from_canonical_world(self, frames: ArrayLike,
                                   base_basis: ArrayLike | None = None) -> Array:
        """Bases (..., R, 4, 4) of every rig bone for canonical world frames (..., B, 4, 4)."""
        return self.armature_pose_from_canonical_world(frames, base_basis)[1]

    def basis_from_local(self, local_quats: ArrayLike, root: ArrayLike,
                         base_basis: ArrayLike | None = None) -> Array:
        """Bases (..., R, 4, 4) for the solver's output: rest-relative local rotations
        (..., B, 4) (w, x, y, z) and the root bone's head (..., 3)."""
        pose = world_from_local(self.profile.body.skeleton, local_quats, root)
        return self.basis_from_canonical_world(pose.frames, base_basis)

    def basis_chains(self, base_basis: ArrayLike | None = None) -> BasisChains:
        """:meth:`basis_from_local` with ``base_basis`` (R, 4, 4) (identity when None) fixed,
        as a product chain per mapped bone (see :class:`BasisChains`), built once."""
        return BasisChains.build(self, base_basis)


@dataclass(frozen=True, eq=False)
class BasisChains:
    """The bases of one rig's mapped bones straight from the solver's output, the bases of
    its unmapped bones fixed: what a live session writes every tick.

    A mapped bone r (canonical bone b) has the basis ``B_r = (P_a K_r)^-1 T_r``, with
    ``T_r = A^-1 W_b Right_r`` its target pose, ``P_a = T_a`` the pose of its nearest mapped
    ancestor a (canonical bone c), and ``K_r`` the rest offsets and fixed bases of the
    unmapped bones between them (constant). So

        B_r = K_r^-1 Right_a^-1 (W_c^-1 W_b) Right_r,

    and ``W_c^-1 W_b`` is the product of the canonical local frames on the path from c to b
    (up to their common ancestor inverted, then down), each a constant rest-local frame times
    the bone's local rotation. A bone with no mapped ancestor has ``B_r = K_r^-1 A^-1 W_b
    Right_r``, ``W_b`` from the canonical root, whose head is the solver's root location.

    Every chain is thus ``C_0 V_1 C_1 ... V_L C_L``: ``constants`` (L + 1, M, 4, 4) multiplied
    together once, at build, and per frame ``V``, a local rotation, its transpose, the root's
    translation or the identity (``factors`` (L, M), shorter chains padded with the identity):
    2 L stacked products a frame and no walk through the tree. A bone that takes no
    translation (``follow_joints=False``) keeps its chain's rotation, which does not depend on
    where its ancestors are (with ``follow_joints`` every ancestor is translated: ``P_a = T_a``).

    ``base`` (R, 4, 4): the bases of every rig bone, those of the mapped ones replaced per
    frame."""

    pose_map: RigPoseMap
    base: Array
    constants: Array
    factors: NDArray[np.int64]
    _untranslated: NDArray[np.int64]

    @classmethod
    def build(cls, pose_map: RigPoseMap, base_basis: ArrayLike | None = None) -> BasisChains:
        n = len(pose_map.rig_bones)
        base = np.array(np.broadcast_to(np.eye(4) if base_basis is None else
                                        np.asarray(base_basis, dtype=np.float64), (n, 4, 4)))
        canonical = _CanonicalFactors.of(pose_map)
        driven_k = np.full(n, -1, dtype=np.int64)
        driven_k[pose_map.mapped] = np.arange(len(pose_map.mapped))
        right_inverse = np.linalg.inv(pose_map._right)
        chains = []
        for k, (r, b) in enumerate(zip(pose_map.mapped, pose_map.canonical, strict=True)):
            fixed, ancestor = _fixed_below_mapped(pose_map, base, driven_k, int(r))
            if ancestor < 0:
                middle = [np.linalg.inv(pose_map.profile.rig.armature_matrix),
                          *canonical.world(int(b))]
            else:
                ka = driven_k[ancestor]
                middle = [right_inverse[ka],
                          *canonical.relative(int(pose_map.canonical[ka]), int(b))]
            chains.append(alternating([np.linalg.inv(fixed), *middle, pose_map._right[k]]))
        length = max((len(f) for _, f in chains), default=0)
        constants = np.broadcast_to(np.eye(4), (length + 1, len(chains), 4, 4)).copy()
        factors = np.full((length, len(chains)), canonical.layout.identity, dtype=np.int64)
        for k, (consts, facs) in enumerate(chains):
            constants[:len(consts), k] = consts
            factors[:len(facs), k] = facs
        return cls(pose_map, base, constants, factors,
                   np.flatnonzero(~pose_map.translated))

    def mapped_bases(self, local_quats: ArrayLike, root: ArrayLike) -> Array:
        """Bases (..., M, 4, 4) of the mapped bones (``pose_map.mapped``) for the solver's
        output: rest-relative local rotations (..., B, 4) (w, x, y, z) and the root bone's
        head (..., 3). Made for a frame or a few (a live tick); a take goes faster through
        :meth:`take_bases`."""
        q, root = self._checked(local_quats, root)
        batch = np.broadcast_shapes(q.shape[:-2], root.shape[:-1])
        table = _factor_table(q, root, batch)
        out = np.array(np.broadcast_to(self.constants[0], (*batch, *self.constants.shape[1:])))
        for step, index in enumerate(self.factors):
            out = out @ table[..., index, :, :] @ self.constants[step + 1]
        if self._untranslated.size:
            out[..., self._untranslated, :3, 3] = 0.0
        return out

    def take_bases(self, local_quats: ArrayLike, root: ArrayLike) -> Array:
        """:meth:`mapped_bases` of a whole take: bases (F, M, 4, 4) of the mapped bones from
        local rotations (F, B, 4) (w, x, y, z) and root heads (F, 3).

        The same chains, worked one step at a time and only on the bones whose chain has a
        factor at that step (most chains have one or two): a rotation factor multiplies the
        first three columns by a 3x3 rotation made from just that bone's quaternion
        (conjugated for a transposed factor), the root's translation adds one matrix-vector
        product, the first step's left factor is the constant itself. Where
        :meth:`mapped_bases` builds the 4x4 rotation and its transpose of every canonical
        bone for every frame and multiplies the padded chains whole, this touches each frame's
        arrays a few times (on 900 frames of a 50-bone rig, 6 ms where the tree walk of
        :meth:`RigPoseMap.basis_from_local` took 21 to 34). It goes through the take
        ``TAKE_BLOCK`` frames at a time, so that a step's temporaries stay in the processor's
        cache."""
        q, root = self._checked(local_quats, root)
        if q.ndim != 3 or root.shape != (len(q), 3):
            raise ValueError(f"expected local rotations (F, B, 4) and roots (F, 3) of the "
                             f"same F frames, got {q.shape} and {root.shape}")
        out = np.empty((len(q), self.constants.shape[1], 4, 4))
        layout = _FactorLayout(q.shape[1])
        steps = [np.flatnonzero(index != layout.identity) for index in self.factors]
        factors = np.concatenate([index[bones] for index, bones in zip(
            self.factors, steps, strict=True)]) if steps else np.zeros(0, dtype=np.int64)
        for start in range(0, len(q), TAKE_BLOCK):
            block = slice(start, start + TAKE_BLOCK)
            out[block] = np.moveaxis(self._block_bases(q[block], root[block], layout, steps,
                                                       factors), 0, 1)
        return out

    def _block_bases(self, q: Array, root: Array, layout: _FactorLayout,
                     steps: list[NDArray[np.int64]], factors: NDArray[np.int64]) -> Array:
        """:meth:`take_bases` of a few frames, bone-major (M, F, 4, 4): ``steps`` the bones
        with a factor at each step, ``factors`` those factors one step after the other. Bone-
        major, a bone's matrices over the frames are one (4 F, 4) block, and the products with
        its step's constant one matrix product each."""
        frames, mapped = len(q), self.constants.shape[1]
        out = np.empty((mapped, frames, 4, 4))
        # chains without a factor (none in practice) are their first constant
        idle = np.setdiff1d(np.arange(mapped), steps[0] if steps else np.zeros(0, np.int64))
        out[idle] = self.constants[0, idle, None]
        rotations = _factor_rotations(q, factors, layout)  # (all steps' factors, F, 3, 3)
        done = 0
        for step, bones in enumerate(steps):
            every = bones.size == mapped
            if step == 0:  # the first constant, the same on every frame
                left = self.constants[0, bones, None]
            elif every:
                left = out
            else:
                left = out[bones]
            factor = factors[done:done + bones.size]
            part = np.empty((bones.size, frames, 4, 4))
            np.matmul(left[..., :3], rotations[done:done + bones.size], out=part[..., :3])
            part[..., 3] = left[..., 3]
            moved = np.flatnonzero(factor == layout.root_translation)
            if moved.size:
                part[moved, :, :, 3:] += left[moved, :, :, :3] @ root[None, :, :, None]
            done += bones.size
            flat = part.reshape(bones.size, 4 * frames, 4)
            if every:
                np.matmul(flat, self.constants[step + 1], out=out.reshape(mapped, -1, 4))
            else:
                out[bones] = (flat @ self.constants[step + 1, bones]).reshape(part.shape)
        if self._untranslated.size:
            out[self._untranslated, :, :3, 3] = 0.0
        return out

    def _checked(self, local_quats: ArrayLike, root: ArrayLike) -> tuple[Array, Array]:
        """Local rotations (..., B, 4) and root (..., 3) as float arrays; ValueError when B is
        not the canonical skeleton's bone count or the root not 3-vectors."""
        q = np.asarray(local_quats, dtype=np.float64)
        root = np.asarray(root, dtype=np.float64)
        b = len(self.pose_map.profile.body.skeleton.topology.bones)
        if q.shape[-2:] != (b, 4) or root.shape[-1:] != (3,):
            raise ValueError(f"expected local rotations (..., {b}, 4) and a root (..., 3), "
                             f"got {q.shape} and {root.shape}")
        return q, root

    def basis_from_local(self, local_quats: ArrayLike, root: ArrayLike) -> Array:
        """Bases (..., R, 4, 4) of every rig bone, as :meth:`RigPoseMap.basis_from_local`
        gives them with this ``base``."""
        mapped = self.mapped_bases(local_quats, root)
        out = np.array(np.broadcast_to(self.base, (*mapped.shape[:-3], *self.base.shape)))
        out[..., self.pose_map.mapped, :, :] = mapped
        return out


@dataclass(frozen=True)
class _FactorLayout:
    """Where a chain's per-frame factors sit in :func:`_factor_table` for ``bones`` canonical
    bones: each bone's rotation then its transpose, the identity, the root translation."""

    bones: int

    def rotation(self, bone: int) -> int:
        return 2 * bone

    def transposed(self, bone: int) -> int:
        return 2 * bone + 1

    @property
    def identity(self) -> int:
        return 2 * self.bones

    @property
    def root_translation(self) -> int:
        return 2 * self.bones + 1


def _quadratic_rotation_terms() -> Array:
    """(16, 32): the products ``q_a q_b`` of a unit quaternion (w, x, y, z), flattened (a, b),
    -> its rotation as a 4x4 matrix and that matrix's transpose, each flattened."""
    w, x, y, z = range(4)
    entries = {  # (row, column): [(coefficient, a, b), ...]
        (0, 0): [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)],
        (0, 1): [(2, x, y), (-2, w, z)], (0, 2): [(2, x, z), (2, w, y)],
        (1, 0): [(2, x, y), (2, w, z)], (1, 2): [(2, y, z), (-2, w, x)],
        (1, 1): [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)],
        (2, 0): [(2, x, z), (-2, w, y)], (2, 1): [(2, y, z), (2, w, x)],
        (2, 2): [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)],
        (3, 3): [(1, w, w), (1, x, x), (1, y, y), (1, z, z)],  # |q|^2: 1 once divided
    }
    terms = np.zeros((4, 4, 2, 4, 4))
    for (i, j), products in entries.items():
        for coefficient, a, b in products:
            terms[a, b, 0, i, j] += coefficient
            terms[a, b, 1, j, i] += coefficient
    return terms.reshape(16, 32)


_ROTATION_TERMS = _quadratic_rotation_terms()
_TABLE_TAIL = np.stack([np.eye(4), np.eye(4)])


def _factor_table(quats: Array, root: Array, batch: tuple[int, ...]) -> Array:
    """The per-frame chain factors (..., 2 B + 2, 4, 4) in :class:`_FactorLayout`'s order,
    from local rotations (..., B, 4) (w, x, y, z; normalised here) and the root (..., 3): the
    rotation matrices as one product of the quaternions' quadratic terms."""
    b = quats.shape[-2]
    products = quats[..., :, None] * quats[..., None, :]
    products /= np.einsum("...ii->...", products)[..., None, None]
    table = np.empty((*batch, 2 * b + 2, 4, 4))
    table[..., :2 * b, :, :] = (products.reshape(*quats.shape[:-1], 16) @ _ROTATION_TERMS
                                ).reshape(*quats.shape[:-2], 2 * b, 4, 4)
    table[..., 2 * b:, :, :] = _TABLE_TAIL
    table[..., 2 * b + 1, :3, 3] = root
    return table


def _factor_rotations(quats: Array, factors: NDArray[np.int64], layout: _FactorLayout
                      ) -> Array:
    """The rotations (N, F, 3, 3) of chain factors (N,) (:class:`_FactorLayout` indices, no
    identity) over frames of local rotations (F, B, 4) (w, x, y, z; normalised here): a bone's
    rotation, its transpose (the conjugate's), or none for the root's translation. Worked
    entry by entry on whole (N, F) arrays of each quaternion component, not on small axes."""
    is_root = factors == layout.root_translation
    # component-major (4, N, F): each component one contiguous array
    w, x, y, z = quats.transpose(2, 1, 0)[:, np.where(is_root, 0, factors // 2)]
    transposed = (factors % 2 == 1) & ~is_root
    x[transposed] *= -1.0
    y[transposed] *= -1.0
    z[transposed] *= -1.0
    w[is_root] = 1.0
    x[is_root] = y[is_root] = z[is_root] = 0.0
    s = 2.0 / (w * w + x * x + y * y + z * z)
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    out = np.empty((*w.shape, 3, 3))
    out[..., 0, 0] = 1.0 - (yy + zz)
    out[..., 0, 1] = xy - wz
    out[..., 0, 2] = xz + wy
    out[..., 1, 0] = xy + wz
    out[..., 1, 1] = 1.0 - (xx + zz)
    out[..., 1, 2] = yz - wx
    out[..., 2, 0] = xz - wy
    out[..., 2, 1] = yz + wx
    out[..., 2, 2] = 1.0 - (xx + yy)
    return out


def _fixed_below_mapped(pose_map: RigPoseMap, base: Array, driven_k: NDArray[np.int64],
                        bone: int) -> tuple[Array, int]:
    """``K`` (4, 4): the product of rest offsets and ``base`` bases from the nearest mapped
    ancestor of rig bone ``bone`` (or from the rig's root) down to ``bone``, and that ancestor
    (-1: none)."""
    fixed = pose_map._offsets[bone]
    p = pose_map.parents[bone]
    while p >= 0 and driven_k[p] < 0:
        fixed = pose_map._offsets[p] @ base[p] @ fixed
        p = pose_map.parents[p]
    return fixed, int(p)


@dataclass(frozen=True, eq=False)
class _CanonicalFactors:
    """The canonical skeleton's frames as chains of constants (4, 4) and factor indices
    (:class:`_FactorLayout`): ``parents`` (B,), ``rest_local`` (B, 4, 4) each bone's rest
    frame in its parent's, ``root_rest`` the root's rest rotation alone."""

    parents: tuple[int, ...]
    rest_local: Array
    rest_local_inverse: Array
    root_rest: Array
    layout: _FactorLayout

    @classmethod
    def of(cls, pose_map: RigPoseMap) -> _CanonicalFactors:
        skeleton = pose_map.profile.body.skeleton
        parents = tuple(skeleton.topology.parent_indices)
        roots = [b for b, p in enumerate(parents) if p < 0]
        if roots != [0]:
            raise ValueError(f"expected a canonical skeleton whose one root is bone 0; got "
                             f"roots {roots}")
        rest_local = rest_local_frames(skeleton)
        root_rest = rest_local[0].copy()
        root_rest[:3, 3] = 0.0
        return cls(parents, rest_local, np.linalg.inv(rest_local), root_rest,
                   _FactorLayout(len(parents)))

    def down(self, bone: int) -> list[Array | int]:
        """``W_p^-1 W_b`` with p the parent of b (b's world frame for the root)."""
        if bone == 0:
            return [self.layout.root_translation, self.root_rest, self.layout.rotation(0)]
        return [self.rest_local[bone], self.layout.rotation(bone)]

    def up(self, bone: int) -> list[Array | int]:
        """``W_b^-1 W_p``: :meth:`down` inverted (b not the root)."""
        return [self.layout.transposed(bone), self.rest_local_inverse[bone]]

    def world(self, bone: int) -> list[Array | int]:
        """``W_b``: down from the root."""
        return [item for b in reversed(ancestry(self.parents, bone)) for item in self.down(b)]

    def relative(self, start: int, end: int) -> list[Array | int]:
        """``W_start^-1 W_end``: up to the common ancestor, then down."""
        above, below = canonical_path(self.parents, start, end)
        return ([item for b in above for item in self.up(b)]
                + [item for b in below for item in self.down(b)])


