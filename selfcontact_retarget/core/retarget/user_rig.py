"""What the reconstruction precomputes from a UserProfile, once: the rig's index arrays and
offsets (:class:`UserRig`), the tracker-local joints and rest placements it reads every frame
(:class:`ReconstructionLayout`), both hands' finger chains on one axis
(:class:`StackedFingers`) and all of it as the compiled kernels take it
(:class:`KernelLayout`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..formats.frame import FINGER_CHANNELS, STANDARD_ROLES, TRACKER_BONES, TRACKER_ROLES
from ..formats.profiles import UserProfile
from ..geometry import transforms as tf
from ..model.humanoid import FINGERS, SIDES, BoneKind, Topology, finger_bone_name
from .ik import FINGER_LIMITS, THUMB_LIMITS, THUMB_TURN, FingerChains, rotation_about

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

REQUIRED_ROLES: tuple[str, ...] = STANDARD_ROLES
"""The tracker roles a profile must wear for the reconstruction."""


@dataclass(frozen=True, eq=False)
class StackedFingers:
    """The ten fingers of both hands on one axis (left hand first, thumb to pinky, as the
    glove channels and fingertip markers are ordered): ``hands`` (10,) each finger's hand
    bone, ``metacarpals`` (10,), ``phalanges`` (10, 3) bone indices, ``channels`` (10,) curl
    and marker columns, and the chains of both hands concatenated; the metacarpals' rest
    rotations (10, 3, 3) and offsets (10, 3) in their hands and their lengths (1, 10, 1)."""

    hands: NDArray[np.int64]
    metacarpals: NDArray[np.int64]
    phalanges: NDArray[np.int64]
    channels: NDArray[np.int64]
    chains: FingerChains
    meta_rest_rot: Array
    meta_rest_offset: Array
    meta_lengths: Array


@dataclass(frozen=True, eq=False)
class UserRig:
    """Everything reconstruction precomputes from a UserProfile (index arrays and offsets)."""

    profile: UserProfile
    topology: Topology
    rest: Array
    lengths: Array
    rest_relative: Array
    bone_in_tracker: Array
    mounted: BoolArray
    joint_in_tracker: dict[tuple[str, str], Array]
    finger_chains: dict[str, FingerChains]
    curl_open: Array
    curl_span: Array
    curl_fist: Array
    has_curl: BoolArray
    rest_shoulder_line: Array

    @classmethod
    def build(cls, profile: UserProfile) -> UserRig:
        topo = profile.body.topology
        sk = profile.body.skeleton
        missing = [r for r in REQUIRED_ROLES if profile.tracker(r) is None]
        if missing:
            raise ValueError(f"the user profile '{profile.name}' has no tracker mount for "
                             f"{missing}; reconstruction needs every one of {list(REQUIRED_ROLES)}")
        if not topo.fingers:
            raise ValueError(f"the user profile '{profile.name}' has no fingers; a performer "
                             "model is the full canonical humanoid")
        bit = np.broadcast_to(np.eye(4), (len(TRACKER_ROLES), 4, 4)).copy()
        mounted = np.zeros(len(TRACKER_ROLES), dtype=bool)
        joints: dict[tuple[str, str], Array] = {}
        for r, role in enumerate(TRACKER_ROLES):
            mount = profile.tracker(role)
            if mount is None:
                continue
            if mount.bone != TRACKER_BONES[role]:
                raise ValueError(f"tracker '{role}' is mounted on '{mount.bone}'; expected "
                                 f"'{TRACKER_BONES[role]}'")
            mounted[r] = True
            bit[r] = mount.bone_in_tracker
            for name, position in mount.joints.items():
                joints[(role, name)] = np.asarray(position, dtype=np.float64)
        rest = sk.rest_frames
        parents = np.array(topo.parent_indices)
        rel = rest.copy()
        rel[1:] = tf.rigid_inverse(rest[parents[1:]]) @ rest[1:]
        # Fingertip markers sit at the very end of the fingertip, one finger radius past the
        # tip joint along the last phalanx: the chains solved onto them are that much longer.
        reach = sk.lengths.copy()
        capsules = {c.bone: c for c in profile.body.capsules}
        for bone in topo.bones:
            if bone.kind == BoneKind.PHALANX and bone.name.split("_")[1] == "03" \
                    and bone.name in capsules:
                reach[topo.bone_index[bone.name]] += capsules[bone.name].radius_tail
        chains = {s: _finger_chains(topo, rest, reach, s) for s in SIDES}
        cal = {c.channel: c for c in profile.curls}
        curl_open = np.array([cal[c].open_value if c in cal else 0.0 for c in FINGER_CHANNELS])
        curl_fist = np.array([cal[c].fist_flexion if c in cal else 0.0
                              for c in FINGER_CHANNELS])
        span = np.array([cal[c].fist_value - cal[c].open_value if c in cal else 0.0
                         for c in FINGER_CHANNELS])
        rest_joints = sk.joint_positions()
        line = rest_joints["shoulder_l"] - rest_joints["shoulder_r"]
        return cls(profile, topo, rest, sk.lengths.copy(), rel, bit, mounted, joints, chains,
                   curl_open, span, curl_fist,
                   np.array([c in cal and cal[c].fist_value != cal[c].open_value
                             for c in FINGER_CHANNELS]), line / np.linalg.norm(line))

    def index(self, bone: str) -> int:
        return self.topology.bone_index[bone]

    @cached_property
    def stacked_fingers(self) -> StackedFingers:
        """Both hands' fingers on one axis (left then right), as the finger kernels take them."""
        def idx(names: list[str]) -> NDArray[np.int64]:
            return np.array([self.index(n) for n in names], dtype=np.int64)

        per_side = [self.finger_chains[s] for s in SIDES]
        meta = idx([finger_bone_name(x, "metacarpal", s) for s in SIDES for x in FINGERS])
        chains = FingerChains(*(np.concatenate([getattr(c, name) for c in per_side])
                                for name in ("rest_local", "lengths", "measure", "yaw_sign",
                                             "limits")))
        return StackedFingers(
            hands=idx([f"hand_{s}" for s in SIDES for _ in FINGERS]),
            metacarpals=meta,
            phalanges=np.array([[self.index(finger_bone_name(x, seg, s))
                                 for seg in ("01", "02", "03")]
                                for s in SIDES for x in FINGERS], dtype=np.int64),
            channels=np.arange(len(SIDES) * len(FINGERS)),
            chains=chains, meta_rest_rot=self.rest_relative[meta, :3, :3].copy(),
            meta_rest_offset=self.rest_relative[meta, :3, 3].copy(),
            meta_lengths=self.lengths[meta][None, :, None].copy())

    def role(self, role: str) -> int:
        return TRACKER_ROLES.index(role)

    @cached_property
    def layout(self) -> ReconstructionLayout:
        """The index arrays and constants :func:`reconstruct` uses every frame."""
        return ReconstructionLayout.build(self)

    @cached_property
    def kernel_layout(self) -> KernelLayout:
        """The rig as the compiled reconstruction takes it (built once)."""
        return KernelLayout.build(self)


@dataclass(frozen=True, eq=False)
class ReconstructionLayout:
    """What :func:`reconstruct` needs of a rig beyond its arrays, worked out once:
    ``mounted_roles`` the names of the worn roles; the tracker-local joints as one table,
    ``joint_roles`` (K,) and ``joint_local`` (K, 3) with ``joint_column`` naming each
    (role, joint) row; ``rest_trackers`` (R, 4, 4) each tracker where its bone's rest pose puts
    it, ``rest_root_inverse`` (4, 4) the inverse of the root tracker's; the spine's bones
    (N,), rest rotations (N, 3, 3) and lengths (N,); ``rest_hips`` (2, 3) the hip joints in
    the pelvis frame (left, right)."""

    mounted_roles: tuple[str, ...]
    joint_roles: NDArray[np.int64]
    joint_local: Array
    joint_column: dict[tuple[str, str], int]
    rest_trackers: Array
    rest_root_inverse: Array
    spine: NDArray[np.int64]
    spine_rest: Array
    spine_lengths: Array
    rest_hips: Array

    @classmethod
    def build(cls, rig: UserRig) -> ReconstructionLayout:
        keys = list(rig.joint_in_tracker)
        rest_trackers = np.stack([rig.rest[rig.index(TRACKER_BONES[role])]
                                  @ tf.rigid_inverse(rig.bone_in_tracker[r])
                                  for r, role in enumerate(TRACKER_ROLES)])
        spine = np.array([rig.index(n) for n in rig.topology.spine_bone_names], dtype=np.int64)
        return cls(
            mounted_roles=tuple(r for r, m in zip(TRACKER_ROLES, rig.mounted, strict=True)
                                if m),
            joint_roles=np.array([rig.role(role) for role, _ in keys], dtype=np.int64),
            joint_local=np.array([rig.joint_in_tracker[k] for k in keys],
                                 dtype=np.float64).reshape(-1, 3),
            joint_column={k: i for i, k in enumerate(keys)},
            rest_trackers=rest_trackers,
            rest_root_inverse=tf.rigid_inverse(rest_trackers[rig.role("root")]),
            spine=spine, spine_rest=rig.rest[spine, :3, :3].copy(),
            spine_lengths=rig.lengths[spine].copy(),
            rest_hips=np.stack([rig.rest_relative[rig.index(f"thigh_{s}"), :3, 3]
                                for s in SIDES]))


@dataclass(frozen=True, eq=False)
class KernelLayout:
    """A rig as the kernels of ``reconstruction_kernels`` read it (contiguous copies, built
    once): ``roles`` (6,), ``bones`` (5,) and ``trunk_joints`` (5,) the trunk's slots and
    ``limbs`` (4, 6), ``limb_joints`` (4, 3) the limbs' table as that module names them, a
    joint's row in the joint table (``joint_roles`` (K,), ``joint_local`` (K, 3)) or -1 where
    the profile did not calibrate it; the rest of the rig's arrays as
    :class:`UserRig`, :class:`ReconstructionLayout` and :class:`StackedFingers` hold them
    (``spine_lengths`` (1, N), ``meta_lengths`` (10,); ``chains`` the finger kernels'
    arrays)."""

    mounted: BoolArray
    roles: NDArray[np.int64]
    bones: NDArray[np.int64]
    clavicle_vertebra: int
    trunk_joints: NDArray[np.int64]
    limbs: NDArray[np.int64]
    limb_joints: NDArray[np.int64]
    joint_roles: NDArray[np.int64]
    joint_local: Array
    bone_in_tracker: Array
    rest_trackers: Array
    rest_root_inverse: Array
    rest: Array
    rest_relative: Array
    lengths: Array
    rest_hips: Array
    spine: NDArray[np.int64]
    spine_rest: Array
    spine_lengths: Array
    rest_shoulder_line: Array
    hands: NDArray[np.int64]
    metacarpals: NDArray[np.int64]
    phalanges: NDArray[np.int64]
    channels: NDArray[np.int64]
    meta_rest_rot: Array
    meta_rest_offset: Array
    meta_lengths: Array
    chains: tuple[Array, ...]
    curl_open: Array
    curl_span: Array
    curl_fist: Array
    has_curl: BoolArray

    @classmethod
    def build(cls, rig: UserRig) -> KernelLayout:
        lay = rig.layout
        fingers = rig.stacked_fingers
        topo = rig.topology

        def column(role: str, name: str) -> int:
            return lay.joint_column.get((role, name), -1)

        limbs = []
        limb_joints = []
        for upper, lower, end, middle, tip in (("upperarm", "forearm", "hand", "elbow", "wrist"),
                                               ("thigh", "shin", "foot", "knee", "ankle")):
            for s in SIDES:
                names = (f"{upper}_{s}", f"{lower}_{s}", f"{end}_{s}")
                limbs.append([rig.role(n) for n in names] + [rig.index(n) for n in names])
                limb_joints.append([column(names[0], f"{middle}_{s}"),
                                    column(names[1], f"{middle}_{s}"),
                                    column(names[2], f"{tip}_{s}")])
        roles = [rig.role(r) for r in ("root", "hmd", "thigh_l", "thigh_r", "upperarm_l",
                                       "upperarm_r")]
        bones = [rig.index(b) for b in ("pelvis", "head", "clavicle_l", "clavicle_r")]
        bones.append(int(lay.spine[topo.clavicle_vertebra - 1]))
        trunk = [column("thigh_l", "hip_l"), column("thigh_r", "hip_r"),
                 column("hmd", "skull_base"), column("upperarm_l", "shoulder_l"),
                 column("upperarm_r", "shoulder_r")]

        def ints(values: object) -> NDArray[np.int64]:
            return np.array(values, dtype=np.int64, order="C")

        def floats(values: object) -> Array:
            return np.array(values, dtype=np.float64, order="C")

        return cls(
            mounted=np.array(rig.mounted, dtype=bool), roles=ints(roles), bones=ints(bones),
            clavicle_vertebra=int(topo.clavicle_vertebra), trunk_joints=ints(trunk),
            limbs=ints(limbs), limb_joints=ints(limb_joints),
            joint_roles=ints(lay.joint_roles),
            joint_local=floats(lay.joint_local).reshape(-1, 3),
            bone_in_tracker=floats(rig.bone_in_tracker),
            rest_trackers=floats(lay.rest_trackers),
            rest_root_inverse=floats(lay.rest_root_inverse), rest=floats(rig.rest),
            rest_relative=floats(rig.rest_relative), lengths=floats(rig.lengths),
            rest_hips=floats(lay.rest_hips), spine=ints(lay.spine),
            spine_rest=floats(lay.spine_rest),
            spine_lengths=floats(lay.spine_lengths).reshape(1, -1),
            rest_shoulder_line=floats(rig.rest_shoulder_line), hands=ints(fingers.hands),
            metacarpals=ints(fingers.metacarpals), phalanges=ints(fingers.phalanges),
            channels=ints(fingers.channels), meta_rest_rot=floats(fingers.meta_rest_rot),
            meta_rest_offset=floats(fingers.meta_rest_offset),
            meta_lengths=floats(fingers.meta_lengths).reshape(-1),
            chains=tuple(floats(a) for a in fingers.chains.kernel_arrays),
            curl_open=floats(rig.curl_open), curl_span=floats(rig.curl_span),
            curl_fist=floats(rig.curl_fist), has_curl=np.array(rig.has_curl, dtype=bool))


def _finger_chains(topo: Topology, rest: Array, lengths: Array, side: str) -> FingerChains:
    index = topo.bone_index
    rest_local = np.zeros((len(FINGERS), 3, 3, 3))
    lens = np.zeros((len(FINGERS), 3))
    measure = np.zeros((len(FINGERS), 3, 3))
    yaw_sign = np.zeros(len(FINGERS))
    limits = np.zeros((len(FINGERS), 4))
    for f, finger in enumerate(FINGERS):
        names = [finger_bone_name(finger, seg, side) for seg in ("metacarpal", "01", "02", "03")]
        for k in range(3):
            parent = rest[index[names[k]], :3, :3]
            child = rest[index[names[k + 1]], :3, :3]
            rest_local[f, k] = parent.T @ child
            lens[f, k] = lengths[index[names[k + 1]]]
        # +X of the hand bones is the character's right for both hands: toward the thumb on the
        # right hand, away from it on the left.
        yaw_sign[f] = 1.0 if side == "r" else -1.0
        turn = THUMB_TURN * yaw_sign[f] if finger == "thumb" else 0.0
        # Measured from the extended finger's own base frame (the metacarpal frame when the
        # finger is aligned with it, as in the seed's model), so that the caps are about the
        # extended pose whatever angle a rig's metacarpals make with its fingers.
        measure[f] = rest_local[f, 0] @ rotation_about(np.array([0.0, 0.0, 1.0]), turn)
        lim = THUMB_LIMITS if finger == "thumb" else FINGER_LIMITS
        limits[f] = (lim.yaw_min, lim.yaw_max, lim.pitch_min, lim.pitch_max)
    return FingerChains(rest_local, lens, measure, yaw_sign, limits)


def finger_chains_of(topology: Topology, rest: Array, lengths: Array, side: str
                     ) -> FingerChains:
    """The finger chains of one hand of any skeleton (rest frames (B, 4, 4), lengths (B,))."""
    return _finger_chains(topology, rest, lengths, side)
