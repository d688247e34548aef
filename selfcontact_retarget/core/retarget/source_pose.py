"""A source pose known whole (a mocap clip's bone frames on its fitted body) made into the
solver's source pose: the spine bent uniformly as the reconstruction bends it from trackers,
and the clavicles joined as the reconstruction joins them."""

from __future__ import annotations

import numpy as np

from ..geometry import transforms as tf
from ..model.humanoid import SIDES
from ..model.pose import BodyPose
from .ik import bent_spine, solve_spine_bend
from .reconstruction import UserPose, UserRig, join_spine


def user_pose_of(rig: UserRig, pose: BodyPose) -> UserPose:
    """``pose`` (F frames of the source body's bone frames) as the solver's source: its spine
    bent uniformly from the pelvis to its skull base, carrying its shoulder line (the bend
    the reconstruction finds from trackers, which the avatar's raw pose spreads over the
    avatar's vertebrae), and the clavicles joining the clavicle vertebra to the shoulders;
    every other bone is kept."""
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
    frames = pose.frames.copy()
    lengths = np.array(pose.lengths, dtype=np.float64, copy=True)
    frames[:, lay.spine] = tf.rigid_from_rotation_translation(spine_rot, joints[:, :-1])
    lengths[:, lay.spine] = np.linalg.norm(joints[:, 1:] - joints[:, :-1], axis=-1)
    head = joints[:, topo.clavicle_vertebra]
    for side in SIDES:
        ic = rig.index(f"clavicle_{side}")
        hint = tf.rotate_vectors(spine_rot[:, topo.clavicle_vertebra - 1],
                                 rig.rest_relative[ic, :3, 0])
        frames[:, ic, :3, :3] = tf.rotation_from_axes_zx(shoulders[side] - head, hint)
        frames[:, ic, :3, 3] = head
        lengths[:, ic] = np.linalg.norm(shoulders[side] - head, axis=-1)
    return UserPose(BodyPose(topo, frames, lengths), bend)
