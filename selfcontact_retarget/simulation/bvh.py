"""Real captured motion for the performer: read a BVH file and drive the true skeleton with it.

Joints are recognised by name for the common conventions: CMU / MotionBuilder (``Hips``,
``LeftUpLeg``, ``LeftForeArm``, ``LeftHandIndex1``), MPFB / Unreal ``game_engine``
(``pelvis``, ``thigh_l``, ``lowerarm_l``, ``index_01_l``), Character Creator (``CC_Base_L_Thigh``)
and Mixamo (``mixamorig:LeftArm``). The BVH's own rest pose is not trusted (some exporters put
every rotation in the channels): the first frame is taken as the reference, where each performer
bone is aligned to the BVH bone's direction with the least turn (hands and pelvis also by their
across directions), and every later frame applies the BVH joint's rotation since then. The root
follows the BVH hips, scaled by the ratio of leg lengths, starting over the origin.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from ..core.model.humanoid import FINGERS, SIDES
from .kinematics import rotation_x
from .motions import CURL_RELAXED, RATE, Clip, Stage

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

# BVH files are Y up, facing +Z; the project is Z up, facing -Y: (x, y, z) -> (x, -z, y).
BVH_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class BvhError(ValueError):
    """A BVH file that cannot be read or mapped; the message says where and why."""


@dataclass(frozen=True, eq=False)
class Bvh:
    """A parsed BVH: joint ``names`` (J,), ``parents`` (J,) (-1 for the root), ``offsets``
    (J, 3), ``end_sites`` (J, 3) (NaN where a joint has none), the channel names of each
    joint, ``motion`` (F, C) channel values and ``frame_time`` seconds."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: Array
    end_sites: Array
    channels: tuple[tuple[str, ...], ...]
    motion: Array
    frame_time: float

    def global_frames(self) -> tuple[Array, Array]:
        """World rotations (F, J, 3, 3) and positions (F, J, 3) in the BVH's own axes."""
        f = self.motion.shape[0]
        j = len(self.names)
        rot = np.empty((f, j, 3, 3))
        pos = np.empty((f, j, 3))
        column = 0
        for k in range(j):
            local_r = np.broadcast_to(np.eye(3), (f, 3, 3))
            local_t = np.broadcast_to(self.offsets[k], (f, 3)).copy()
            for ch in self.channels[k]:
                values = self.motion[:, column]
                column += 1
                axis = "XYZ".index(ch[0].upper())
                if ch.lower().endswith("position"):
                    local_t[:, axis] += values
                else:
                    a = np.zeros(3)
                    a[axis] = 1.0
                    local_r = local_r @ tf.axis_angle_matrix(np.broadcast_to(a, (f, 3)),
                                                             np.radians(values))
            p = self.parents[k]
            if p < 0:
                rot[:, k] = local_r
                pos[:, k] = local_t
            else:
                rot[:, k] = rot[:, p] @ local_r
                pos[:, k] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
        return rot, pos


def read_bvh(path: str | os.PathLike[str]) -> Bvh:
    """Parse a BVH file; :class:`BvhError` naming the line for anything malformed."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BvhError(f"{p}: cannot read the BVH file: {exc}") from exc
    tokens = re.findall(r"[{}]|[^\s{}]+", text)  # braces are tokens even when glued on
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    end_sites: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    stack: list[int] = []
    i = 0

    def expect(word: str) -> None:
        nonlocal i
        if i >= len(tokens) or tokens[i] != word:
            got = tokens[i] if i < len(tokens) else "the end of the file"
            raise BvhError(f"{p}: expected '{word}', got '{got}'")
        i += 1

    def numbers(n: int) -> list[float]:
        nonlocal i
        try:
            values = [float(t) for t in tokens[i:i + n]]
        except ValueError as exc:
            raise BvhError(f"{p}: expected {n} numbers near '{' '.join(tokens[i:i + n])}'") \
                from exc
        if len(values) != n:
            raise BvhError(f"{p}: the file ends inside the hierarchy")
        i += n
        return values

    expect("HIERARCHY")
    pending_end = False
    while i < len(tokens) and tokens[i] != "MOTION":
        word = tokens[i]
        i += 1
        if word in ("ROOT", "JOINT"):
            names.append(tokens[i])
            i += 1
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            end_sites.append([np.nan, np.nan, np.nan])
            channels.append(())
            stack.append(len(names) - 1)
            pending_end = False
        elif word == "End":
            expect("Site")
            pending_end = True
        elif word == "OFFSET":
            values = numbers(3)
            if pending_end:
                end_sites[stack[-1]] = values
            else:
                offsets[stack[-1]] = values
        elif word == "CHANNELS":
            n = int(numbers(1)[0])
            channels[stack[-1]] = tuple(tokens[i:i + n])
            i += n
        elif word == "}":
            if pending_end:
                pending_end = False
            elif stack:
                stack.pop()
        elif word == "{":
            continue
        else:
            raise BvhError(f"{p}: unexpected '{word}' in the hierarchy")
    if not names:
        raise BvhError(f"{p}: the hierarchy has no joints")
    expect("MOTION")
    expect("Frames:")
    frames = int(numbers(1)[0])
    expect("Frame")
    expect("Time:")
    frame_time = numbers(1)[0]
    count = sum(len(c) for c in channels)
    values = tokens[i:i + frames * count]
    if len(values) < frames * count:
        raise BvhError(f"{p}: the motion has {len(values)} values; {frames} frames of {count} "
                       f"channels need {frames * count}")
    motion = np.array(values, dtype=np.float64).reshape(frames, count)
    if frames < 2 or not frame_time > 0:
        raise BvhError(f"{p}: needs at least 2 frames and a positive frame time")
    return Bvh(tuple(names), tuple(parents), np.array(offsets), np.array(end_sites),
               tuple(channels), motion, float(frame_time))


# ------------------------------------------------------------------------------ name mapping

_DROP = {"cc", "base", "mixamorig", "bip", "bip01", "def", "org", "j", "bip001"}
_PARTS = {
    "clavicle": "clavicle", "shoulder": "clavicle", "collar": "clavicle",
    "arm": "upperarm", "upperarm": "upperarm", "uparm": "upperarm",
    "forearm": "forearm", "lowerarm": "forearm",
    "hand": "hand", "wrist": "hand",
    "upleg": "thigh", "upperleg": "thigh", "thigh": "thigh",
    "leg": "shin", "lowerleg": "shin", "calf": "shin", "shin": "shin",
    "foot": "foot", "ankle": "foot",
    "toebase": "toe", "toe": "toe", "ball": "toe",
    "hips": "hips", "hip": "hips", "pelvis": "pelvis", "head": "head",
}


def canonical_part(name: str) -> tuple[str | None, str] | None:
    """(side or None, part) for a BVH joint name, or None when it is not one the performer
    uses (twist and helper bones, toes, facial bones). Parts: clavicle, upperarm, forearm,
    hand, thigh, shin, foot, toe, hips, pelvis, head, and ``<finger><1..3>``."""
    base = name.split(":")[-1].split("|")[-1]
    words = re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", base)
    words = [w.lower() for w in words]
    if any(w in ("twist", "share", "roll", "end", "nub", "ik", "pole") for w in words):
        return None
    side = None
    kept = []
    for w in words:
        if w in ("l", "left"):
            side = "l"
        elif w in ("r", "right"):
            side = "r"
        elif w not in _DROP:
            kept.append(w)
    if not kept:
        return None
    digits = "".join(w for w in kept if w.isdigit()).lstrip("0")
    letters = "".join(w for w in kept if not w.isdigit())
    letters = {"mid": "middle", "handmid": "middle"}.get(letters, letters)
    for finger in FINGERS:
        if letters in (finger, "hand" + finger) and digits in ("1", "2", "3"):
            return side, f"{finger}{digits}"
    if digits and letters in ("arm", "leg", "foot", "hand"):
        return None
    part = _PARTS.get(letters)
    if part is None:
        return None
    return side, part


def _find_joints(bvh: Bvh) -> dict[tuple[str | None, str], int]:
    found: dict[tuple[str | None, str], int] = {}
    for k, name in enumerate(bvh.names):
        key = canonical_part(name)
        if key is not None and key not in found:
            found[key] = k
    return found


# ------------------------------------------------------------------------------- retargeting


def _first_child(bvh: Bvh, joint: int) -> int | None:
    for k, p in enumerate(bvh.parents):
        if p == joint:
            return k
    return None


def bvh_clip(stage: Stage, bvh: Bvh, name: str = "bvh") -> Clip:
    """The performer moving as the BVH does, resampled to :data:`RATE`."""
    joints = _find_joints(bvh)
    needed = [(s, p) for s in SIDES for p in ("upperarm", "forearm", "hand", "thigh", "shin",
                                               "foot")] + [(None, "head")]
    missing = [f"{p}_{s}" if s else p for s, p in needed if (s, p) not in joints]
    if missing:
        raise BvhError(f"BVH joints for {missing} were not recognised among "
                       f"{list(bvh.names)[:12]}...; expected CMU/MotionBuilder, game_engine, "
                       "Character Creator or Mixamo names")
    rot_b, pos_b = bvh.global_frames()
    # To the project's axes, then turned so the character's left (hips) is +X at frame 0.
    rot = BVH_TO_WORLD @ rot_b @ BVH_TO_WORLD.T
    pos = np.einsum("ij,fkj->fki", BVH_TO_WORLD, pos_b)
    left = pos[0, joints[("l", "thigh")]] - pos[0, joints[("r", "thigh")]]
    yaw = -np.arctan2(left[1], left[0])
    turn = tf.axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.array(yaw))
    rot = turn @ rot
    pos = np.einsum("ij,fkj->fki", turn, pos)

    performer = stage.performer
    sk = performer.skeleton
    topo = sk.topology
    rest = sk.rest_frames
    rest_joints = stage.rest_joints
    pelvis_joint = bvh.parents[joints[("l", "thigh")]]
    head_joint = joints[(None, "head")]

    def tail_of(joint: int) -> Array:
        child = _first_child(bvh, joint)
        if child is not None:
            return pos[:, child]
        site = bvh.end_sites[joint]
        if np.all(np.isfinite(site)):
            return pos[:, joint] + np.einsum("fij,j->fi", rot[:, joint],
                                             BVH_TO_WORLD @ site)
        raise BvhError(f"BVH joint '{bvh.names[joint]}' has no child to aim at")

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
    k = bvh.parents[head_joint]
    while k >= 0 and k != pelvis_joint and k != bvh.parents[pelvis_joint]:
        spine_path.append(k)
        k = bvh.parents[k]
    spine_path = spine_path[::-1]
    hip_across = (rest_joints["hip_l"] - rest_joints["hip_r"],
                  pos[0, joints[("l", "thigh")]] - pos[0, joints[("r", "thigh")]])
    up_bvh = pos[0, head_joint] - pos[0, pelvis_joint]
    drives["pelvis"] = (pelvis_joint, up_bvh, hip_across)
    # The head continues the neck (a head joint's children are face bones, anywhere).
    drives["head"] = (head_joint, pos[0, head_joint] - pos[0, bvh.parents[head_joint]], None)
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
    rest_rel = stage.rig.rest_local[:, :3, :3]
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
    # The root: the BVH hips, scaled by leg length, starting over the origin.
    legs = [(("l", "thigh"), ("l", "shin")), (("l", "shin"), ("l", "foot"))]
    bvh_leg = sum(np.linalg.norm(pos[0, joints[b]] - pos[0, joints[a]]) for a, b in legs)
    perf_leg = sum(sk.lengths[topo.bone_index[n]] for n in ("thigh_l", "shin_l"))
    scale = perf_leg / bvh_leg
    hips = pos[:, pelvis_joint]
    root = rest[0, :3, 3] + scale * (hips - hips[0])
    times = np.arange(f) * bvh.frame_time
    local, root = _resample(local, root, times, RATE)
    # Feet on the floor: the lower ankle sits at its standing height most of the time.
    pose = stage.rig.pose(local, root)
    ankles = np.minimum(pose.joint("ankle_l")[:, 2], pose.joint("ankle_r")[:, 2])
    root[:, 2] -= np.percentile(ankles, 10) - rest_joints["ankle_l"][2]
    log.info("BVH: %d frames at %.1f Hz -> %d frames at %.0f Hz, scale %.4f", f,
             1.0 / bvh.frame_time, len(root), RATE, scale)
    return Clip(name, local, root)


def _basis(direction: Array, across: Array) -> Array:
    """Orthonormal basis (3, 3): z along ``direction``, x along ``across`` made orthogonal."""
    return tf.rotation_from_axes_zx(direction, across)


def _resample(local: Array, root: Array, times: Array, rate: float) -> tuple[Array, Array]:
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
