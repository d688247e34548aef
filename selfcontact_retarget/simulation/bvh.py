"""Real captured motion for the performer: a mocap clip (BVH, Acclaim ASF/AMC) drives a body.

Joints are recognised by name (``core.formats.joint_names``). The clip's own rest pose is not
trusted (some exporters put every rotation in the channels): the first frame is taken as the
reference, where each body bone is aligned to the clip bone's direction with the least turn
(hands and pelvis also by their across directions), and every later frame applies the clip
joint's rotation since then. The root follows the clip's hips, scaled by the ratio of leg
lengths, starting over the origin, with the feet on the floor.

:func:`clip_motion` gives the body's local rotations at the clip's own frames (a clip
retargeted directly, ``production.clips``); :func:`bvh_clip` resamples them to the virtual
performer's rate for a simulated session.
"""

from __future__ import annotations

import logging
import os

import numpy as np
from numpy.typing import NDArray

from ..core.formats.bvh import BvhError
from ..core.formats.clip import ClipError, SkeletonClip
from ..core.formats.clip_files import read_clip
from ..core.formats.joint_names import Part, canonical_part, find_joints, missing_parts
from ..core.geometry import transforms as tf
from ..core.model.body_model import Skeleton
from ..core.model.humanoid import FINGERS, SIDES
from .kinematics import Rig, rotation_x
from .motions import CURL_RELAXED, RATE, Clip, Stage

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

__all__ = ["BvhError", "ClipError", "bvh_clip", "canonical_part", "clip_joints", "clip_motion",
           "read_bvh", "resample_motion"]

MAX_SECONDS = 20 * 60.0
"""The longest clip the virtual performer plays (20 minutes: 108,000 frames at its rate)."""


def read_bvh(path: str | os.PathLike[str]) -> SkeletonClip:
    """A clip file (BVH, or an AMC beside its ASF) as skeleton frames."""
    return read_clip(path)


def clip_joints(clip: SkeletonClip) -> dict[Part, int]:
    """The clip's joint of each part; :class:`ClipError` naming what a body needs and lacks."""
    joints = find_joints(clip.names, clip.parents)
    missing = missing_parts(joints)
    if missing:
        raise ClipError(f"{clip.source}: joints for {missing} were not recognised among "
                        f"{list(clip.names)[:12]}...; expected CMU/MotionBuilder, game_engine, "
                        "Character Creator, Mixamo, Bandai or Acclaim names")
    return joints


def bvh_clip(stage: Stage, clip: SkeletonClip, name: str = "bvh") -> Clip:
    """The performer moving as the clip does, resampled to :data:`RATE`."""
    if len(clip) < 2:
        raise ClipError(f"{clip.source}: the performer needs at least 2 frames, got {len(clip)}")
    seconds = (len(clip) - 1) * clip.frame_time
    if seconds > MAX_SECONDS:
        raise ClipError(f"{clip.source}: the clip lasts {seconds:.0f} s; the performer plays at "
                        f"most {MAX_SECONDS:.0f} s")
    local, root = clip_motion(stage.performer.skeleton, stage.rig, clip)
    times = np.arange(len(clip)) * clip.frame_time
    local, root = resample_motion(local, root, times, RATE)
    log.info("clip: %d frames at %.1f Hz -> %d frames at %.0f Hz", len(clip), clip.rate,
             len(root), RATE)
    return Clip(name, local, root)


def clip_motion(skeleton: Skeleton, rig: Rig, clip: SkeletonClip,
                joints: dict[Part, int] | None = None) -> tuple[Array, Array]:
    """The body of ``skeleton`` (the canonical user topology; ``rig`` its posing arrays)
    moving as ``clip`` does, at the clip's frames: local rotations (F, B, 3, 3) and root
    (F, 3), the feet on the floor. Fingers the clip lacks rest relaxed."""
    joints = clip_joints(clip) if joints is None else joints
    rot = clip.rotations
    pos = clip.positions
    # Turned so the character's left (hips) is +X at frame 0.
    left = pos[0, joints[("l", "thigh")]] - pos[0, joints[("r", "thigh")]]
    yaw = -np.arctan2(left[1], left[0])
    turn = tf.axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.array(yaw))
    rot = turn @ rot
    pos = np.einsum("ij,fkj->fki", turn, pos)

    sk = skeleton
    topo = sk.topology
    rest = sk.rest_frames
    rest_joints = sk.joint_positions()
    pelvis_joint = _common_ancestor(clip.parents, joints[("l", "thigh")],
                                    joints[("r", "thigh")])
    head_joint = joints[(None, "head")]
    ends = np.einsum("ij,fkj->fki", turn, clip.ends)

    def tail_of(joint: int) -> Array:
        child = clip.first_child(joint)
        if child is not None:
            return pos[:, child]
        if np.all(np.isfinite(ends[:, joint])):
            return ends[:, joint]
        raise ClipError(f"{clip.source}: joint '{clip.names[joint]}' has no child to aim at")

    # (canonical bone, BVH joint whose rotation drives it, BVH direction at frame 0 (3,),
    # optional across vectors (performer rest, BVH frame 0)).
    drives: dict[str, tuple[int, Array, tuple[Array, Array] | None]] = {}
    for side in SIDES:
        # The clavicles are left to follow the spine: the canonical clavicle starts low on
        # the spine, unlike any rig's, so aiming it along a rig's clavicle would drop the
        # shoulders.
        chain = {"upperarm": "forearm", "forearm": "hand",
                 "thigh": "shin", "shin": "foot", "foot": "toe"}
        for part, child in chain.items():
            j = joints.get((side, part))
            if j is None:
                continue
            c = joints.get((side, child))
            end = pos[0, c] if c is not None else tail_of(j)[0]
            drives[f"{part}_{side}"] = (j, end - pos[0, j], None)
        j = joints[(side, "hand")]
        middle, index, pinky = (joints.get((side, f"{f}1")) for f in ("middle", "index",
                                                                       "pinky"))
        across = None
        if index is not None and pinky is not None:
            across = (rest_joints[f"index_base_{side}"] - rest_joints[f"pinky_base_{side}"],
                      pos[0, index] - pos[0, pinky])
        end = pos[0, middle] if middle is not None else tail_of(j)[0]
        drives[f"hand_{side}"] = (j, end - pos[0, j], across)
        for finger in FINGERS:
            for seg in (1, 2, 3):
                j = joints.get((side, f"{finger}{seg}"))
                if j is None:
                    continue
                nxt = joints.get((side, f"{finger}{seg + 1}"))
                end = pos[0, nxt] if nxt is not None else tail_of(j)[0]
                drives[f"{finger}_0{seg}_{side}"] = (j, end - pos[0, j], None)
    spine_path = []
    k = clip.parents[head_joint]
    while k >= 0 and k != pelvis_joint and k != clip.parents[pelvis_joint]:
        spine_path.append(k)
        k = clip.parents[k]
    spine_path = spine_path[::-1]
    hip_across = (rest_joints["hip_l"] - rest_joints["hip_r"],
                  pos[0, joints[("l", "thigh")]] - pos[0, joints[("r", "thigh")]])
    up_bvh = pos[0, head_joint] - pos[0, pelvis_joint]
    drives["pelvis"] = (pelvis_joint, up_bvh, hip_across)
    # The head continues the neck (a head joint's children are face bones, anywhere).
    drives["head"] = (head_joint, pos[0, head_joint] - pos[0, clip.parents[head_joint]], None)
    if spine_path:
        segment_ends = [*spine_path[1:], head_joint]
        names = topo.spine_bone_names
        for v, bone in enumerate(names):
            s = spine_path[min(len(spine_path) - 1, v * len(spine_path) // len(names))]
            e = segment_ends[spine_path.index(s)]
            segment = pos[0, e] - pos[0, s]
            # Some rigs stack spine joints at one place: aim those along the whole trunk.
            if np.linalg.norm(segment) < 0.02 * np.linalg.norm(up_bvh):
                segment = up_bvh
            drives[bone] = (s, segment, None)

    f = rot.shape[0]
    world = np.empty((f, len(topo.bones), 3, 3))
    local = np.empty_like(world)
    rest_rel = rig.rest_local[:, :3, :3]
    for i, bone in enumerate(topo.bones):
        parent = topo.parent_indices[i]
        inherited = (np.broadcast_to(rest[i, :3, :3], (f, 3, 3)) if parent < 0
                     else world[:, parent] @ rest_rel[i])
        drive = drives.get(bone.name)
        if drive is None:
            world[:, i] = inherited
        else:
            j, direction, across = drive
            r0 = rest[i, :3, :3]
            if bone.name == "pelvis":
                # The pelvis by its hips (across) and the trunk's up.
                perf = _basis(rest_joints["skull_base"] - rest_joints["pelvis"], across[0])
                bvh_b = _basis(direction, across[1])
                start = bvh_b @ perf.T @ r0
            elif across is not None:
                start = _basis(direction, across[1]) @ _basis(r0[:, 2], across[0]).T @ r0
            elif np.linalg.norm(direction) < 1e-9:
                start = inherited[0]
            else:
                start = tf.rotation_between(r0[:, 2], direction) @ r0
            world[:, i] = rot[:, j] @ (rot[0, j].T @ start)
        local[:, i] = np.swapaxes(inherited, -1, -2) @ world[:, i]
    # Fingers the BVH lacks rest relaxed.
    for side in SIDES:
        for k_f, finger in enumerate(FINGERS):
            if (side, f"{finger}1") in joints:
                continue
            for seg in ("01", "02", "03"):
                b = topo.bone_index[f"{finger}_{seg}_{side}"]
                local[:, b] = rotation_x(np.full(f, CURL_RELAXED[k_f]))
    # The root: the clip's hips, scaled by leg length, starting over the origin.
    legs = [(("l", "thigh"), ("l", "shin")), (("l", "shin"), ("l", "foot"))]
    clip_leg = sum(np.linalg.norm(pos[0, joints[b]] - pos[0, joints[a]]) for a, b in legs)
    body_leg = sum(sk.lengths[topo.bone_index[n]] for n in ("thigh_l", "shin_l"))
    hips = pos[:, pelvis_joint]
    root = rest[0, :3, 3] + (body_leg / clip_leg) * (hips - hips[0])
    # Feet on the floor: the lower ankle sits at its standing height most of the time.
    pose = rig.pose(local, root)
    ankles = np.minimum(pose.joint("ankle_l")[:, 2], pose.joint("ankle_r")[:, 2])
    root[:, 2] -= np.percentile(ankles, 10) - rest_joints["ankle_l"][2]
    return local, root


def _common_ancestor(parents: tuple[int, ...], a: int, b: int) -> int:
    """The nearest joint above both ``a`` and ``b`` (the pelvis above the two thighs)."""
    above = set()
    while a >= 0:
        a = parents[a]
        above.add(a)
    while b >= 0 and b not in above:
        b = parents[b]
    return b


def _basis(direction: Array, across: Array) -> Array:
    """Orthonormal basis (3, 3): z along ``direction``, x along ``across`` made orthogonal."""
    return tf.rotation_from_axes_zx(direction, across)


def resample_motion(local: Array, root: Array, times: Array, rate: float) -> tuple[Array, Array]:
    """Local rotations (F, B, 3, 3) and root (F, 3) resampled at ``rate`` (normalised linear
    quaternion interpolation, the short way round)."""
    out_t = np.arange(0.0, times[-1] + 1e-9, 1.0 / rate)
    q = tf.quat_wxyz_from_matrix(local)
    # Keep consecutive quaternions in one hemisphere so interpolation takes the short way.
    for k in range(1, len(q)):
        flip = np.sum(q[k] * q[k - 1], axis=-1) < 0
        q[k, flip] *= -1
    idx = np.clip(np.searchsorted(times, out_t, side="right") - 1, 0, len(times) - 2)
    u = ((out_t - times[idx]) / (times[idx + 1] - times[idx]))[:, None, None]
    qi = (1 - u) * q[idx] + u * q[idx + 1]
    ri = (1 - u[:, :, 0]) * root[idx] + u[:, :, 0] * root[idx + 1]
    return tf.matrix_from_quat_wxyz(qi), ri
