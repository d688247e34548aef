"""Posing the performer: forward kinematics on rotation matrices and small analytic IK.

Poses are built as rest-relative local rotations ``(F, B, 3, 3)`` and a root (pelvis head)
position ``(F, 3)`` for F frames at once, exactly the quantities of ``core.pose.world_from_local``,
so the truth is always a proper skeleton: the final poses go through the core FK.

- :class:`PoseBuilder` sets the trunk (pelvis, a spine bend spread over the vertebrae, the neck),
  places a wrist or an ankle with a given hand or foot orientation by two-bone IK (the elbow or
  knee on the side of a pole direction, the hinge kept a pure rotation about the bone's +X), and
  curls and splays the fingers.
- :func:`hand_pose_for_touch` finds the hand frame that puts a toucher (a fingertip marker or the
  palm centre) on a skin point, pointing into the skin, with the hand turned toward a preferred
  direction.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.geometry import transforms as tf
from ..core.model.body_model import Skeleton
from ..core.model.humanoid import FINGERS, finger_bone_name
from ..core.model.pose import BodyPose, _depth_levels, rest_local_frames, world_from_local

Array = NDArray[np.float64]

REACH_MARGIN = 1e-4
"""Metres kept off a fully stretched limb, so the elbow or knee side stays defined."""


class UnreachableError(ValueError):
    """An IK target further than the limb can reach."""


@dataclass(frozen=True, eq=False)
class Rig:
    """The fixed arrays of one skeleton that posing needs."""

    skeleton: Skeleton

    @cached_property
    def rest_local(self) -> Array:
        """(B, 4, 4) each bone's rest frame in its parent's rest frame."""
        return rest_local_frames(self.skeleton)

    @cached_property
    def parents(self) -> NDArray[np.int64]:
        return np.array(self.skeleton.topology.parent_indices, dtype=np.int64)

    def index(self, bone: str) -> int:
        return self.skeleton.topology.bone_index[bone]

    def frames(self, local: Array, root: Array) -> Array:
        """World frames (F, B, 4, 4) from local rotations (F, B, 3, 3) and root (F, 3)."""
        f = local.shape[0]
        rest = self.rest_local
        local4 = np.broadcast_to(rest, (f, *rest.shape)).copy()
        local4[..., :3, :3] = rest[:, :3, :3] @ local
        out = np.empty_like(local4)
        out[:, 0] = local4[:, 0]
        out[:, 0, :3, 3] = root
        for idx, parent in _depth_levels(self.skeleton.topology):
            out[:, idx] = out[:, parent] @ local4[:, idx]
        return out

    def pose(self, local: Array, root: Array) -> BodyPose:
        """The exact core FK of local rotations (F, B, 3, 3) and root (F, 3)."""
        return world_from_local(self.skeleton, tf.quat_wxyz_from_matrix(local), root)


def smoothstep(u: ArrayLike) -> Array:
    """Ease in and out on [0, 1]: 3u^2 - 2u^3 (clamped)."""
    x = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def rotvec_matrix(rotvec: ArrayLike) -> Array:
    """Rotations (..., 3, 3) of rotation vectors (..., 3) (axis times angle, radians)."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1)
    return tf.axis_angle_matrix(np.where(angle[..., None] > 1e-15, v, [1.0, 0.0, 0.0]), angle)


def _axis_rotation(angle: ArrayLike, axis: int) -> Array:
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((*a.shape, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def rotation_x(angle: ArrayLike) -> Array:
    """Rotations (..., 3, 3) by ``angle`` (...) radians about +X."""
    return _axis_rotation(angle, 0)


def rotation_y(angle: ArrayLike) -> Array:
    """Rotations (..., 3, 3) by ``angle`` (...) radians about +Y."""
    return _axis_rotation(angle, 1)


def rotation_z(angle: ArrayLike) -> Array:
    """Rotations (..., 3, 3) by ``angle`` (...) radians about +Z."""
    return _axis_rotation(angle, 2)


class PoseBuilder:
    """Local rotations (F, B, 3, 3) and root (F, 3) of F frames, built up part by part.

    Parts must be set parents first (trunk, then legs and arms, then fingers): the IK of a limb
    reads where its root joint is from the current frames."""

    def __init__(self, rig: Rig, frames: int) -> None:
        self.rig = rig
        self.count = frames
        b = len(rig.skeleton.topology.bones)
        self.local = np.broadcast_to(np.eye(3), (frames, b, 3, 3)).copy()
        self.root = np.broadcast_to(rig.skeleton.rest_frames[0, :3, 3], (frames, 3)).copy()

    @classmethod
    def from_arrays(cls, rig: Rig, local: Array, root: Array) -> PoseBuilder:
        builder = cls(rig, local.shape[0])
        builder.local = local.copy()
        builder.root = root.copy()
        return builder

    def frames(self) -> Array:
        return self.rig.frames(self.local, self.root)

    def _vec(self, value: ArrayLike) -> Array:
        return np.broadcast_to(np.asarray(value, dtype=np.float64), (self.count, 3))

    def _rot(self, value: ArrayLike) -> Array:
        return np.broadcast_to(np.asarray(value, dtype=np.float64), (self.count, 3, 3))

    def set_world_rotation(self, bone: str, world: ArrayLike, parent_world: Array | None = None,
                           frames: Array | None = None) -> None:
        """Make ``bone``'s world rotation ``world`` (F, 3, 3) given its parent's world rotation
        (F, 3, 3) (read from ``frames`` or the current pose when not given)."""
        i = self.rig.index(bone)
        p = self.rig.parents[i]
        w = self._rot(world)
        rest = self.rig.rest_local[i, :3, :3]
        if p < 0:
            self.local[:, i] = rest.T @ w
            return
        if parent_world is None:
            frames = self.frames() if frames is None else frames
            parent_world = frames[:, p, :3, :3]
        self.local[:, i] = np.swapaxes(parent_world @ rest, -1, -2) @ w

    # ----------------------------------------------------------------------------- the trunk

    def set_trunk(self, root: ArrayLike | None = None, pelvis: ArrayLike | None = None,
                  spine: ArrayLike | None = None, neck: ArrayLike | None = None) -> None:
        """Root position (F, 3); pelvis world rotation relative to rest (F, 3, 3) (applied in
        world axes); ``spine`` a rotation vector (F, 3), in the pelvis's rest-aligned axes,
        spread evenly over the vertebrae; ``neck`` a rotation vector for the head likewise."""
        sk = self.rig.skeleton
        if root is not None:
            self.root = self._vec(root).copy()
        if pelvis is not None:
            self.set_world_rotation("pelvis", self._rot(pelvis) @ sk.rest_frames[0, :3, :3])
        names = sk.topology.spine_bone_names
        if spine is not None:
            w = self._vec(spine) / len(names)
            for name in names:
                i = self.rig.index(name)
                self.local[:, i] = rotvec_matrix(w @ sk.rest_frames[i, :3, :3])
        if neck is not None:
            i = self.rig.index("head")
            self.local[:, i] = rotvec_matrix(self._vec(neck) @ sk.rest_frames[i, :3, :3])

    # ------------------------------------------------------------------------------ the limbs

    def _two_bone(self, upper: str, lower: str, end: str, target: Array, end_world: Array,
                  pole: Array, frames: Array, strict: bool) -> None:
        rig = self.rig
        iu, il = rig.index(upper), rig.index(lower)
        l1 = rig.skeleton.lengths[iu]
        l2 = rig.skeleton.lengths[il]
        start = frames[:, iu, :3, 3]
        offset = target - start
        d = np.linalg.norm(offset, axis=-1)
        far = d > l1 + l2 - REACH_MARGIN
        near = d < abs(l1 - l2) + REACH_MARGIN
        if strict and np.any(far | near):
            k = int(np.flatnonzero(far | near)[0])
            raise UnreachableError(
                f"{upper}/{lower}: target {np.round(target[k], 4).tolist()} is {d[k]:.4f} m from "
                f"the limb root; reachable range is {abs(l1 - l2):.4f}..{l1 + l2:.4f} m")
        d = np.clip(d, abs(l1 - l2) + REACH_MARGIN, l1 + l2 - REACH_MARGIN)
        u = tf.normalized(offset)
        p = pole - np.sum(pole * u, axis=-1, keepdims=True) * u
        p = tf.normalized(p)
        a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
        h = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
        joint = start + a[:, None] * u + h[:, None] * p
        hinge = tf.normalized(np.cross(p, u))
        reached = start + d[:, None] * u
        upper_world = tf.rotation_from_axes_zx(joint - start, hinge)
        lower_world = tf.rotation_from_axes_zx(reached - joint, hinge)
        parent = frames[:, rig.parents[iu], :3, :3]
        self.set_world_rotation(upper, upper_world, parent)
        self.set_world_rotation(lower, lower_world, upper_world)
        self.set_world_rotation(end, end_world, lower_world)

    def arm_ik(self, side: str, wrist: ArrayLike, hand: ArrayLike, elbow_pole: ArrayLike,
               frames: Array | None = None, strict: bool = True) -> None:
        """Put wrist ``side`` at ``wrist`` (F, 3) with the hand's world rotation ``hand``
        (F, 3, 3), the elbow toward ``elbow_pole`` (F, 3) (a direction)."""
        frames = self.frames() if frames is None else frames
        self._two_bone(f"upperarm_{side}", f"forearm_{side}", f"hand_{side}", self._vec(wrist),
                       self._rot(hand), self._vec(elbow_pole), frames, strict)

    def leg_ik(self, side: str, ankle: ArrayLike, foot: ArrayLike, knee_pole: ArrayLike,
               frames: Array | None = None, strict: bool = True) -> None:
        """Put ankle ``side`` at ``ankle`` (F, 3) with the foot's world rotation ``foot``
        (F, 3, 3), the knee toward ``knee_pole`` (F, 3)."""
        frames = self.frames() if frames is None else frames
        self._two_bone(f"thigh_{side}", f"shin_{side}", f"foot_{side}", self._vec(ankle),
                       self._rot(foot), self._vec(knee_pole), frames, strict)

    def plant_feet(self, frames: Array | None = None, strict: bool = True) -> None:
        """Both feet at their rest place and orientation on the floor, knees forward."""
        frames = self.frames() if frames is None else frames
        rest = self.rig.skeleton.rest_frames
        for side in ("l", "r"):
            i = self.rig.index(f"foot_{side}")
            pelvis_fwd = frames[:, 0, :3, :3] @ np.array([0.0, -1.0, 0.0])
            pole = pelvis_fwd + np.array([0.0, -0.5, 0.0])
            self.leg_ik(side, rest[i, :3, 3], rest[i, :3, :3], pole, frames, strict)

    def set_local(self, bone: str, rotation: ArrayLike) -> None:
        """Set ``bone``'s rest-relative local rotation (F, 3, 3) directly."""
        self.local[:, self.rig.index(bone)] = self._rot(rotation)

    # ----------------------------------------------------------------------------- the hands

    def set_fingers(self, side: str, curl: ArrayLike, splay: ArrayLike | None = None) -> None:
        """Curl each finger: ``curl`` (F, 5) or (5,) radians at each of its three joints, in
        :data:`FINGERS` order; ``splay`` (F, 5) radians of spread at the base (about +Y)."""
        c = np.broadcast_to(np.asarray(curl, dtype=np.float64), (self.count, len(FINGERS)))
        sp = (np.zeros_like(c) if splay is None else
              np.broadcast_to(np.asarray(splay, dtype=np.float64), c.shape))
        for k, finger in enumerate(FINGERS):
            for seg, w in zip(("01", "02", "03"), joint_shares(finger), strict=True):
                rot = rotation_x(w * c[:, k])
                if seg == "01":
                    rot = rotation_y(sp[:, k]) @ rot
                self.set_local(finger_bone_name(finger, seg, side), rot)


def joint_shares(finger: str) -> tuple[float, float, float]:
    """How a finger's curl spreads over its three joints: the thumb's first joint bends less
    than its middle one, the other fingers' last joint a little less."""
    return (0.6, 1.0, 0.8) if finger == "thumb" else (1.0, 1.0, 0.9)


def mean_flexion(finger: str, curl: float) -> float:
    """The mean joint flexion (radians) of ``finger`` curled by ``curl``."""
    return float(curl * np.mean(joint_shares(finger)))


def hand_rotation_aligning(local_axis: ArrayLike, world_axis: ArrayLike, local_hint: ArrayLike,
                           world_hint: ArrayLike) -> Array:
    """Rotation (F, 3, 3) taking ``local_axis`` (3,) onto ``world_axis`` (F, 3) exactly and
    ``local_hint`` (3,) as close as it can to ``world_hint`` (F, 3)."""
    la = tf.normalized(np.asarray(local_axis, dtype=np.float64))
    lh = np.asarray(local_hint, dtype=np.float64)
    lh = tf.normalized(lh - np.dot(lh, la) * la)
    local_basis = np.stack([la, lh, np.cross(la, lh)], axis=-1)
    wa = tf.normalized(world_axis)
    wh = np.asarray(world_hint, dtype=np.float64)
    wh = wh - np.sum(wh * wa, axis=-1, keepdims=True) * wa
    weak = np.linalg.norm(wh, axis=-1) < 1e-6
    if np.any(weak):
        fallback = np.cross(wa, [0.0, 0.0, 1.0])
        fallback = np.where((np.linalg.norm(fallback, axis=-1) < 1e-6)[..., None],
                            np.cross(wa, [1.0, 0.0, 0.0]), fallback)
        wh = np.where(weak[..., None], fallback, wh)
    wh = tf.normalized(wh)
    world_basis = np.stack([wa, wh, np.cross(wa, wh)], axis=-1)
    return world_basis @ local_basis.T
