"""BodyPose: the world frame of every bone, and forward kinematics between local and world.

A pose holds world frames ``(..., B, 4, 4)`` and bone lengths ``(..., B)`` in the order of its
topology's bones; the leading axes are frames of a take (or nothing, for one frame). Lengths live
in the pose because the performer's reconstructed bones are rescaled to join (Appendix D); an
avatar's stay at their rest lengths.

Local rotations are relative to the rest pose: with rest frames ``W0`` and parent ``p``,
``R_world[b] = R_world[p] @ (R0[p]^T R0[b]) @ R_local[b]`` and the head of ``b`` sits at its rest
offset in the parent's frame. The identity everywhere gives the rest pose back.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import transforms
from ..kernels import pose as pose_kernels
from .body_model import Skeleton
from .humanoid import Topology

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class BodyPose:
    """World frames (..., B, 4, 4) and lengths (..., B) of every bone of ``topology``."""

    topology: Topology
    frames: Array
    lengths: Array

    def __post_init__(self) -> None:
        n = len(self.topology.bones)
        frames = np.asarray(self.frames, dtype=np.float64)
        lengths = np.asarray(self.lengths, dtype=np.float64)
        if frames.shape[-3:] != (n, 4, 4) or lengths.shape[-1:] != (n,):
            raise ValueError(f"a pose of {n} bones needs frames (..., {n}, 4, 4) and lengths "
                             f"(..., {n}), got {frames.shape} and {lengths.shape}")
        object.__setattr__(self, "frames", frames)
        if lengths.shape != frames.shape[:-2]:
            lengths = np.broadcast_to(lengths, frames.shape[:-2])
        object.__setattr__(self, "lengths", lengths)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.frames.shape[:-3]

    def bone_frame(self, bone: str) -> Array:
        """World frame (..., 4, 4) of ``bone``."""
        return self.frames[..., self.topology.bone_index[bone], :, :]

    def heads(self) -> Array:
        """Head (proximal joint) positions (..., B, 3)."""
        return self.frames[..., :3, 3]

    def tails(self) -> Array:
        """Tail (distal joint) positions (..., B, 3)."""
        return self.frames[..., :3, 3] + self.lengths[..., None] * self.frames[..., :3, 2]

    def joint(self, name: str) -> Array:
        """World position (..., 3) of joint ``name``."""
        try:
            bone, is_tail = self.topology.joint_owner[name]
        except KeyError:
            raise KeyError(f"'{name}' is not a joint of {self.topology.describe()}") from None
        head = self.frames[..., bone, :3, 3]
        if not is_tail:
            return head
        return head + self.lengths[..., bone, None] * self.frames[..., bone, :3, 2]

    def joint_positions(self) -> Array:
        """World positions (..., J, 3) of ``topology.joint_names``, in that order."""
        bones, tails = _joint_owner_arrays(self.topology)
        # Index the bones first: mixing an index array with the integer column would move the
        # joint axis in front of the batch axes.
        owners = self.frames[..., bones, :, :]
        heads = owners[..., :3, 3]
        along = self.lengths[..., bones, None] * owners[..., :3, 2]
        return heads + tails[:, None] * along

    def __getitem__(self, index: int | slice | NDArray[np.int64]) -> BodyPose:
        """The pose of some frames of a batch: ``pose[10]``, ``pose[::2]``."""
        if not self.batch_shape:
            raise IndexError("a single-frame pose cannot be indexed")
        return BodyPose(self.topology, self.frames[index], self.lengths[index])


@lru_cache(maxsize=32)
def _joint_owner_arrays(topology: Topology) -> tuple[NDArray[np.int64], Array]:
    owners = [topology.joint_owner[j] for j in topology.joint_names]
    return (np.array([b for b, _ in owners], dtype=np.int64),
            np.array([1.0 if t else 0.0 for _, t in owners]))


@lru_cache(maxsize=32)
def _depth_levels(topology: Topology) -> tuple[tuple[NDArray[np.int64], NDArray[np.int64]], ...]:
    """Bones grouped by depth below the root (after the root itself): (indices, parents) per
    level, so forward kinematics runs one vectorised step per level rather than per bone."""
    parents = topology.parent_indices
    depth = [0] * len(parents)
    for i, p in enumerate(parents):
        depth[i] = 0 if p < 0 else depth[p] + 1
    levels = []
    for d in range(1, max(depth) + 1):
        idx = np.array([i for i, di in enumerate(depth) if di == d], dtype=np.int64)
        levels.append((idx, np.array([parents[i] for i in idx], dtype=np.int64)))
    return tuple(levels)


def rest_local_frames(skeleton: Skeleton) -> Array:
    """Each bone's rest frame in its parent's rest frame (B, 4, 4); the root's is its world
    rest frame."""
    parents = np.array(skeleton.topology.parent_indices)
    rest = skeleton.rest_frames
    local = rest.copy()
    child = parents >= 0
    local[child] = transforms.rigid_inverse(rest[parents[child]]) @ rest[child]
    return local


def world_from_local(skeleton: Skeleton, local_quats: ArrayLike,
                     root_position: ArrayLike) -> BodyPose:
    """Forward kinematics: rest-relative local rotations (..., B, 4) (w, x, y, z) and the root
    bone's head position (..., 3) -> the world pose (rest lengths)."""
    q = np.asarray(local_quats, dtype=np.float64)
    root = np.asarray(root_position, dtype=np.float64)
    n = len(skeleton.topology.bones)
    if q.shape[-2:] != (n, 4):
        raise ValueError(f"local rotations must be (..., {n}, 4), got {q.shape}")
    batch = np.broadcast_shapes(q.shape[:-2], root.shape[:-1])
    rest_local = rest_local_frames(skeleton)
    local = np.broadcast_to(rest_local, batch + rest_local.shape).copy()
    local[..., :3, :3] = local[..., :3, :3] @ transforms.matrix_from_quat_wxyz(q)
    frames = np.empty((*batch, n, 4, 4))
    frames[..., 0, :, :] = local[..., 0, :, :]
    frames[..., 0, :3, 3] = root
    for idx, parent in _depth_levels(skeleton.topology):
        frames[..., idx, :, :] = frames[..., parent, :, :] @ local[..., idx, :, :]
    lengths = np.broadcast_to(skeleton.lengths, (*batch, n))
    return BodyPose(skeleton.topology, frames, lengths)


def local_from_world(skeleton: Skeleton, pose: BodyPose) -> tuple[Array, Array]:
    """Inverse of :func:`world_from_local` for the rotations: the rest-relative local rotations
    (..., B, 4) (w, x, y, z) and the root's head position (..., 3) of ``pose``."""
    return pose_kernels.local_rotations(pose.frames, _parent_indices(skeleton),
                                        _rest_local_transposed(skeleton))


@lru_cache(maxsize=32)
def _parent_indices(skeleton: Skeleton) -> NDArray[np.int64]:
    """Each bone's parent (B,), -1 for a root (as the compiled kernel takes them)."""
    return np.array(skeleton.topology.parent_indices, dtype=np.int64)


@lru_cache(maxsize=32)
def _rest_local_transposed(skeleton: Skeleton) -> Array:
    """The transposed rest-local rotations (B, 3, 3), once per skeleton."""
    rest_local = rest_local_frames(skeleton)[:, :3, :3]
    return np.ascontiguousarray(np.swapaxes(rest_local, -1, -2))


def rest_pose(skeleton: Skeleton) -> BodyPose:
    """The skeleton's own rest pose as a single-frame BodyPose."""
    return BodyPose(skeleton.topology, skeleton.rest_frames.copy(), skeleton.lengths.copy())
