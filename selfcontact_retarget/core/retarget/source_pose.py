"""A source pose known whole (a mocap clip's bone frames on its fitted body) made into the
solver's source pose: the spine bent uniformly as the reconstruction bends it from trackers,
and the clavicles joined as the reconstruction joins them.

The trunk (the bend, the spine's and the clavicles' frames) is found for every frame at once
(:func:`source_trunk`, a few small arrays); the pose itself, the clip's bone frames with that
trunk put in, is made a block of frames at a time (:meth:`SourceTrunk.user_pose`), so that a
long clip is never copied whole (a 10,000-frame clip's 68 bone frames are 87 MB)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry import transforms as tf
from ..model.humanoid import SIDES
from ..model.pose import BodyPose
from .ik import bent_spine, solve_spine_bend
from .reconstruction import UserPose, UserRig, join_spine

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class SourceTrunk:
    """The trunk of F source frames as the solver takes it: ``bend`` (F, 3) the spine's
    uniform bend, ``bones`` (T,) the trunk bones it sets (the vertebrae, then both
    clavicles), their world ``frames`` (F, T, 4, 4) and ``lengths`` (F, T)."""

    bend: Array
    bones: NDArray[np.int64]
    frames: Array
    lengths: Array

    def user_pose(self, pose: BodyPose, rows: slice = slice(None)) -> UserPose:
        """Frames ``rows`` of ``pose`` (the F frames this trunk was found on) as the solver's
        source: every bone of the pose's, the trunk's put in (a copy; ``pose`` is kept)."""
        frames = pose.frames[rows].copy()
        lengths = np.array(pose.lengths[rows], dtype=np.float64, copy=True)
        frames[:, self.bones] = self.frames[rows]
        lengths[:, self.bones] = self.lengths[rows]
        return UserPose(BodyPose(pose.topology, frames, lengths), self.bend[rows])


def source_trunk(rig: UserRig, pose: BodyPose) -> SourceTrunk:
    """The trunk of ``pose`` (F frames of the source body's bone frames): its spine bent
    uniformly from the pelvis to its skull base, carrying its shoulder line (the bend the
    reconstruction finds from trackers, which the avatar's raw pose spreads over the avatar's
    vertebrae), and the clavicles joining the clavicle vertebra to the shoulders."""
    lay = rig.layout
    topo = rig.topology
    ip = rig.index("pelvis")
    pelvis = pose.frames[:, ip]
    delta = pelvis[:, :3, :3] @ rig.rest[ip, :3, :3].T
    spine_root = pelvis[:, :3, 3] + rig.lengths[ip] * pelvis[:, :3, 2]
    # (each joint is the head of the bone that starts there)
    skull = pose.frames[:, rig.index("head"), :3, 3]
    shoulders = {side: pose.frames[:, rig.index(f"upperarm_{side}"), :3, 3] for side in SIDES}
    line = tf.normalized(shoulders["l"] - shoulders["r"])
    bend = solve_spine_bend(delta, spine_root, lay.spine_rest, lay.spine_lengths, skull,
                            line, rig.rest_shoulder_line, topo.clavicle_vertebra)
    spine_rot, joints = join_spine(*bent_spine(delta, spine_root, lay.spine_rest,
                                               lay.spine_lengths, bend), skull)
    clavicles = [rig.index(f"clavicle_{side}") for side in SIDES]
    bones = np.array([*lay.spine, *clavicles], dtype=np.int64)
    n = len(lay.spine)
    frames = np.empty((len(pelvis), len(bones), 4, 4))
    lengths = np.empty((len(pelvis), len(bones)))
    frames[:, :n] = tf.rigid_from_rotation_translation(spine_rot, joints[:, :-1])
    lengths[:, :n] = np.linalg.norm(joints[:, 1:] - joints[:, :-1], axis=-1)
    head = joints[:, topo.clavicle_vertebra]
    for k, (side, ic) in enumerate(zip(SIDES, clavicles, strict=True)):
        hint = tf.rotate_vectors(spine_rot[:, topo.clavicle_vertebra - 1],
                                 rig.rest_relative[ic, :3, 0])
        frame = frames[:, n + k]
        frame[:] = pose.frames[:, ic]
        frame[:, :3, :3] = tf.rotation_from_axes_zx(shoulders[side] - head, hint)
        frame[:, :3, 3] = head
        lengths[:, n + k] = np.linalg.norm(shoulders[side] - head, axis=-1)
    return SourceTrunk(bend, bones, frames, lengths)


def user_pose_of(rig: UserRig, pose: BodyPose) -> UserPose:
    """``pose`` (F frames of the source body's bone frames) as the solver's source, whole:
    its trunk (:func:`source_trunk`) put in, every other bone kept."""
    return source_trunk(rig, pose).user_pose(pose)
