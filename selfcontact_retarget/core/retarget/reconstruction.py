"""Reconstruction (Appendix D): tracker frames and a UserProfile -> the performer's BodyPose.

Vectorised over F frames: the input is a :class:`TrackerArrays` (one frame from a live source,
or a whole take) and the output a BodyPose with frames (F, B, 4, 4) and lengths (F, B).

- Limbs: joints from the calibrated tracker-local offsets; the elbow/knee is the mean of its
  estimates from the upper-bone tracker and (when worn) the forearm/shin tracker; the wrist and
  ankle come from their own tracker only; bones are rescaled to join, keeping their +X.
- Trunk: the sacrum follows the root tracker, its position and lateral direction averaged with
  the hips seen by the thigh trackers; the spine is the performer's rest spine bent uniformly
  (the same rotation at every vertebra: a uniform-curvature arc added to the rest curve) so
  that it reaches the skull base (the HMD) and carries the shoulder line (which sets the
  twist, spread evenly); then rescaled to join exactly. A real spine is not straight at
  rest, and bending the rest curve keeps its shape where an arc would flatten it; as the
  first vertebra turns by only 1/N of the bend, the sacrum needs no second pass. Clavicles
  join the clavicle vertebra to the shoulders.
- Fingers: tip targets from markers, else from glove curls through the per-finger
  calibration, else extended; a lost marker is held in the hand frame and, where the finger
  has a calibrated curl reading, fades to the curl's tip with time constant
  :data:`MARKER_FADE_TIME`; flexion by Eq. 3 and realignment.

Bad input never raises here: an invalid, missing or non-finite tracker pose is replaced by the
last good one (or, before any, by the rest pose relative to the root tracker), a lost marker by
its last position in the hand frame (fading to the curl estimate where there is one).
:class:`HoldState` carries that memory between calls so that live frames and a whole take give
the same poses.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..formats.frame import (
    FINGER_CHANNELS,
    FINGERTIP_MARKERS,
    STANDARD_ROLES,
    TRACKER_BONES,
    TRACKER_ROLES,
    TrackerFrame,
)
from ..formats.profiles import UserProfile
from ..formats.take import Take
from ..geometry import transforms as tf
from ..kernels import ik as ik_kernels
from ..kernels import reconstruction as reconstruction_kernels
from ..model.humanoid import FINGERS, SIDES, BoneKind, Topology, finger_bone_name
from ..model.pose import BodyPose
from .ik import (
    FINGER_FLEXION_CAP,
    FINGER_LIMITS,
    THUMB_LIMITS,
    THUMB_TURN,
    FingerChains,
    bent_spine,
    cross3,
    finger_tips_from_flexion,
    rotation_about,
    rotation_between,
    rotation_from_axes_zx,
    solve_fingers,
    solve_spine_bend,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

REQUIRED_ROLES: tuple[str, ...] = STANDARD_ROLES

MARKER_FADE_TIME: float = 0.25
"""Seconds: the time constant with which a lost fingertip marker's held target fades to the
glove's curl estimate (the weight on the curl is ``1 - exp(-elapsed / MARKER_FADE_TIME)``,
``elapsed`` the time since the marker was last seen). Short occlusions (a fingertip passing
behind the palm, tens of milliseconds) barely move the finger, so it does not twitch toward a
curl estimate that disagrees with the markers by a few millimetres; a marker lost for good
hands the finger to the glove within about a second (98 % after 4 time constants), before the
frozen finger looks dead. The fade is a closed form in the frames' times, not a per-frame
filter, so a live step and a whole take agree exactly whatever the frame rate or chunking."""


# ------------------------------------------------------------------------ tracker arrays


@dataclass(frozen=True, eq=False)
class TrackerArrays:
    """F frames of tracking as arrays in :data:`TRACKER_ROLES`, :data:`FINGERTIP_MARKERS` and
    :data:`FINGER_CHANNELS` order: ``times`` (F,), ``poses`` (F, R, 4, 4), ``pose_valid``
    (F, R), ``markers`` (F, M, 3), ``marker_valid`` (F, M), ``curls`` (F, C) (NaN: none)."""

    times: Array
    poses: Array
    pose_valid: BoolArray
    markers: Array
    marker_valid: BoolArray
    curls: Array

    def __len__(self) -> int:
        return len(self.times)

    @classmethod
    def from_take(cls, take: Take) -> TrackerArrays:
        f = len(take)
        h = take.header
        poses = np.broadcast_to(np.eye(4), (f, len(TRACKER_ROLES), 4, 4)).copy()
        valid = np.zeros((f, len(TRACKER_ROLES)), dtype=bool)
        for r, role in enumerate(TRACKER_ROLES):
            if role in h.roles:
                k = h.roles.index(role)
                poses[:, r] = take.poses[:, k]
                valid[:, r] = take.pose_valid[:, k]
        markers = np.zeros((f, len(FINGERTIP_MARKERS), 3))
        mvalid = np.zeros((f, len(FINGERTIP_MARKERS)), dtype=bool)
        for m, name in enumerate(FINGERTIP_MARKERS):
            if name in h.markers:
                k = h.markers.index(name)
                markers[:, m] = take.markers[:, k]
                mvalid[:, m] = take.marker_valid[:, k]
        curls = np.full((f, len(FINGER_CHANNELS)), np.nan)
        for c, name in enumerate(FINGER_CHANNELS):
            if name in h.curls:
                curls[:, c] = take.curls[:, h.curls.index(name)]
        return cls(take.times.astype(np.float64), poses, valid, markers, mvalid, curls)

    @classmethod
    def from_frames(cls, frames: Sequence[TrackerFrame]) -> TrackerArrays:
        f = len(frames)
        poses = np.broadcast_to(np.eye(4), (f, len(TRACKER_ROLES), 4, 4)).copy()
        valid = np.zeros((f, len(TRACKER_ROLES)), dtype=bool)
        markers = np.zeros((f, len(FINGERTIP_MARKERS), 3))
        mvalid = np.zeros((f, len(FINGERTIP_MARKERS)), dtype=bool)
        curls = np.full((f, len(FINGER_CHANNELS)), np.nan)
        # each frame's channels looked up by name once, then written with one assignment per
        # array (a live step builds one frame: per-channel writes were most of its cost)
        for i, frame in enumerate(frames):
            got = [(r, pose) for role, pose in frame.poses.items()
                   if pose is not None and (r := _ROLE_SLOT.get(role)) is not None]
            if got:
                roles = [r for r, _ in got]
                poses[i, roles] = [pose.matrix for _, pose in got]
                valid[i, roles] = [pose.valid for _, pose in got]
            seen = [(m, marker) for name, marker in frame.markers.items()
                    if marker is not None and (m := _MARKER_SLOT.get(name)) is not None]
            if seen:
                slots = [m for m, _ in seen]
                markers[i, slots] = [marker.position for _, marker in seen]
                mvalid[i, slots] = [marker.valid for _, marker in seen]
            read = [(c, value) for name, value in frame.curls.items()
                    if (c := _CURL_SLOT.get(name)) is not None]
            if read:
                curls[i, [c for c, _ in read]] = [value for _, value in read]
        return cls(np.array([fr.time for fr in frames], dtype=np.float64), poses, valid,
                   markers, mvalid, curls)


_ROLE_SLOT = {role: r for r, role in enumerate(TRACKER_ROLES)}
_MARKER_SLOT = {name: m for m, name in enumerate(FINGERTIP_MARKERS)}
_CURL_SLOT = {name: c for c, name in enumerate(FINGER_CHANNELS)}
"""Each tracker role's, marker's and curl channel's column in :class:`TrackerArrays`."""


def usable_poses(poses: Array, valid: BoolArray) -> BoolArray:
    """(F, R): valid and a proper rigid transform (finite, last row 0 0 0 1, orthonormal
    rotation within 1e-3)."""
    if ik_kernels.compiled():
        return ik_kernels.usable_poses(poses, valid)
    finite = np.all(np.isfinite(poses), axis=(-2, -1))
    safe = np.where(finite[..., None, None], poses, np.eye(4))
    bottom = np.all(np.abs(safe[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])) < 1e-9, axis=-1)
    rot = safe[..., :3, :3]
    gram = np.swapaxes(rot, -1, -2) @ rot
    ortho = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1)) < 1e-3
    return valid & finite & bottom & ortho & (np.linalg.det(rot) > 0)


# ------------------------------------------------------------------------------ holding


@dataclass
class HoldState:
    """What the last frames left behind: the last good pose of each role (R, 4, 4), marker
    positions in their hand's frame (M, 3) and the times they were last seen (M,) (seconds),
    curl readings (C,) and whether each is known; the roles and markers already reported lost
    (so each loss is logged once)."""

    poses: Array
    has_pose: BoolArray
    markers_local: Array
    has_marker: BoolArray
    marker_times: Array
    curls: Array
    reported: set[str] = field(default_factory=set)

    @classmethod
    def empty(cls) -> HoldState:
        return cls(np.broadcast_to(np.eye(4), (len(TRACKER_ROLES), 4, 4)).copy(),
                   np.zeros(len(TRACKER_ROLES), dtype=bool),
                   np.zeros((len(FINGERTIP_MARKERS), 3)),
                   np.zeros(len(FINGERTIP_MARKERS), dtype=bool),
                   np.full(len(FINGERTIP_MARKERS), np.nan),
                   np.full(len(FINGER_CHANNELS), np.nan))


def _forward_fill(values: Array, good: BoolArray, initial: Array, has_initial: BoolArray
                  ) -> tuple[Array, BoolArray]:
    """Along axis 0 (frames): each bad entry takes the last good one before it, or ``initial``
    (per channel) where ``has_initial``. Returns the filled values and whether each is known.
    ``values`` (F, K, ...), ``good`` (F, K)."""
    f = len(good)
    if f == 1:
        # one frame: a bad entry is the initial one or stays as it is (the general path's
        # answer, without its running maximum and gathers)
        use_initial = ~good & has_initial
        shape = use_initial.shape + (1,) * (values.ndim - 2)
        return np.where(use_initial.reshape(shape), initial, values), good | has_initial
    index = np.where(good, np.arange(f)[:, None], -1)
    index = np.maximum.accumulate(index, axis=0)
    known = index >= 0
    cols = np.arange(good.shape[1])[None, :]
    filled = values[np.maximum(index, 0), cols]
    init = np.broadcast_to(initial, filled.shape)
    use_initial = ~known & has_initial[None, :]
    shape = use_initial.shape + (1,) * (values.ndim - 2)
    filled = np.where(use_initial.reshape(shape), init, filled)
    return filled, known | has_initial[None, :]


def _report(state: HoldState, names: Sequence[str], good: BoolArray, what: str,
            times: Array) -> None:
    """Log each channel's loss once (and its return), not every frame."""
    all_good = good.all(axis=0).tolist()
    if not state.reported and all(all_good):
        return
    any_good = good.any(axis=0).tolist()
    for k, name in enumerate(names):
        column = good[:, k]
        if name in state.reported:
            if any_good[k]:
                first = int(np.argmax(column))
                log.info("%s '%s' is back at t=%.3f s", what, name, times[first])
                state.reported.discard(name)
                if not column[first:].all():
                    lost = first + int(np.argmin(column[first:]))
                    log.warning("%s '%s' lost at t=%.3f s; holding its last pose", what, name,
                                times[lost])
                    state.reported.add(name)
        elif not all_good[k]:
            lost = int(np.argmin(column))
            log.warning("%s '%s' missing or invalid at t=%.3f s; holding its last pose", what,
                        name, times[lost])
            state.reported.add(name)


# ------------------------------------------------------------------------------ the model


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
        """Both hands' fingers on one axis (left then right), for :func:`_fingers`."""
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


# ------------------------------------------------------------------------- reconstruction


@dataclass(frozen=True, eq=False)
class UserPose:
    """A reconstructed performer: the pose (F frames) and the spine's uniform bend
    ``spine_bend`` (F, 3) (a rotation vector in the pelvis's rest-aligned axes, see
    ``ik.bent_spine``), which the avatar's raw pose reuses."""

    pose: BodyPose
    spine_bend: Array


def reconstruct(rig: UserRig, data: TrackerArrays, state: HoldState | None = None) -> UserPose:
    """The performer's pose for every frame of ``data``; ``state`` (updated in place) carries
    held poses between calls (a fresh one when None)."""
    state = HoldState.empty() if state is None else state
    if ik_kernels.compiled():
        return _reconstruct_compiled(rig, data, state)
    f = len(data)
    topo = rig.topology
    lay = rig.layout
    usable = usable_poses(data.poses, data.pose_valid)
    _report(state, lay.mounted_roles, usable[:, rig.mounted], "tracker", data.times)
    poses, known = _forward_fill(data.poses, usable, state.poses, state.has_pose)
    poses = _fallback_from_rest(rig, poses, known)
    seen = np.flatnonzero(usable.any(axis=0))
    if seen.size:
        lastgood = np.maximum.accumulate(np.where(usable, np.arange(f)[:, None], -1), axis=0)[-1]
        state.poses[seen] = data.poses[lastgood[seen], seen]
        state.has_pose[seen] = True

    bone_from_tracker = poses @ rig.bone_in_tracker  # (F, R, 4, 4)
    # every calibrated tracker-local joint in the world at once (F, K, 3)
    carriers = poses[:, lay.joint_roles]
    tracked = (np.einsum("...ij,...j->...i", carriers[..., :3, :3], lay.joint_local)
               + carriers[..., :3, 3])

    def tracker_bone(role: str) -> Array:
        return bone_from_tracker[:, rig.role(role)]

    def joint(role: str, name: str) -> Array | None:
        """The joint as the role's tracker sees it (F, 3), None where it was not calibrated."""
        column = lay.joint_column.get((role, name))
        return None if column is None else tracked[:, column]

    def joint_or(role: str, name: str, fallback: Array) -> Array:
        seen_joint = joint(role, name)
        return fallback if seen_joint is None else seen_joint

    b = len(topo.bones)
    rot = np.zeros((f, b, 3, 3))
    org = np.zeros((f, b, 3))
    lengths = np.broadcast_to(rig.lengths, (f, b)).copy()

    # --- pelvis: the root tracker averaged with the hips the thigh trackers see
    root = tracker_bone("root")
    thigh_hips = {s: joint_or(f"thigh_{s}", f"hip_{s}", tracker_bone(f"thigh_{s}")[:, :3, 3])
                  for s in SIDES}
    hip_mid = 0.5 * (thigh_hips["l"] + thigh_hips["r"])
    root_mid = tf.transform_points(root, 0.5 * (lay.rest_hips[0] + lay.rest_hips[1]))
    shift = 0.5 * (hip_mid - root_mid)
    lateral = tf.normalized(root[:, :3, 0] + tf.normalized(thigh_hips["l"] - thigh_hips["r"]))
    pelvis_rot = rotation_from_axes_zx(root[:, :3, 2], lateral)
    pelvis_org = root[:, :3, 3] + shift
    head_frame = tracker_bone("hmd")
    skull = joint_or("hmd", "skull_base", head_frame[:, :3, 3])

    # --- spine: the rest spine bent uniformly so that it ends at the skull base
    ip = rig.index("pelvis")
    spine = lay.spine
    rot[:, ip], org[:, ip] = pelvis_rot, pelvis_org
    shoulders = {s: joint_or(f"upperarm_{s}", f"shoulder_{s}",
                             tracker_bone(f"upperarm_{s}")[:, :3, 3]) for s in SIDES}
    delta = pelvis_rot @ rig.rest[ip, :3, :3].T
    spine_root = pelvis_org + rig.lengths[ip] * pelvis_rot[:, :, 2]
    bend = solve_spine_bend(delta, spine_root, lay.spine_rest, lay.spine_lengths,
                            skull, tf.normalized(shoulders["l"] - shoulders["r"]),
                            rig.rest_shoulder_line, topo.clavicle_vertebra)
    spine_rot, joints = bent_spine(delta, spine_root, lay.spine_rest, lay.spine_lengths, bend)
    spine_rot, joints = join_spine(spine_rot, joints, skull)
    rot[:, spine], org[:, spine] = spine_rot, joints[:, :-1]
    steps = joints[:, 1:] - joints[:, :-1]
    # np.linalg.norm's sum in its order, without its set-up
    lengths[:, spine] = np.sqrt(steps[..., 0] * steps[..., 0] + steps[..., 1] * steps[..., 1]
                                + steps[..., 2] * steps[..., 2])
    ih = rig.index("head")
    rot[:, ih], org[:, ih] = head_frame[:, :3, :3], skull

    # --- clavicles, arms, hands, legs and feet: every bone whose +X comes from a tracker or
    # the spine placed in one call, then the lower bones whose +X their upper bone carries
    clav_vertebra = spine[topo.clavicle_vertebra - 1]
    clav_root = joints[:, topo.clavicle_vertebra]
    first: list[tuple[int, Array, Array, Array]] = []  # (bone, head, tail, +X hint)
    second: list[tuple[int, int, Array, Array]] = []   # (bone, upper bone, head, tail)
    effectors: list[tuple[int, Array, Array]] = []     # (bone, rotation, head)
    for s in SIDES:
        ic = rig.index(f"clavicle_{s}")
        first.append((ic, clav_root, shoulders[s],
                      tf.rotate_vectors(rot[:, clav_vertebra], rig.rest_relative[ic, :3, 0])))
    hips = pelvis_org[:, None] + tf.rotate_vectors(pelvis_rot[:, None], lay.rest_hips)
    limbs = [(s, ("upperarm", "forearm", "hand"), ("elbow", "wrist"), shoulders[s])
             for s in SIDES]
    limbs += [(s, ("thigh", "shin", "foot"), ("knee", "ankle"), hips[:, k])
              for k, s in enumerate(SIDES)]
    for side, bones, joint_names, anchor in limbs:
        # One limb from its anchor joint (F, 3). ``bones`` (anchored, intermediate, effector)
        # are also the roles of their trackers; ``joint_names`` are (middle, effector). The
        # middle joint is the mean of its estimates from the anchored bone's tracker and, when
        # one is worn, the intermediate bone's; the effector comes from its own tracker alone
        # (Appendix D); the two bones are rescaled to join, keeping their local right (no
        # twist).
        upper, lower, end = (f"{name}_{side}" for name in bones)
        middle, tip_name = (f"{j}_{side}" for j in joint_names)
        anchored, effector = tracker_bone(upper), tracker_bone(end)
        tip = joint_or(end, tip_name, effector[:, :3, 3])
        iu, il, ie = rig.index(upper), rig.index(lower), rig.index(end)
        mid = joint(upper, middle)
        if mid is None:
            mid = anchored[:, :3, 3] + rig.lengths[iu] * anchored[:, :3, 2]
        first.append((iu, anchor, mid, anchored[:, :3, 0]))
        if rig.mounted[rig.role(lower)]:
            intermediate = tracker_bone(lower)
            mid = np.mean([mid, joint_or(lower, middle, intermediate[:, :3, 3])], axis=0)
            first[-1] = (iu, anchor, mid, anchored[:, :3, 0])
            first.append((il, mid, tip, intermediate[:, :3, 0]))
        else:
            second.append((il, iu, mid, tip))
        effectors.append((ie, effector[:, :3, :3], tip))
    _place(rot, org, lengths, *_stacked(first))
    if second:
        lower_bones = np.array([x[0] for x in second], dtype=np.int64)
        upper_bones = np.array([x[1] for x in second], dtype=np.int64)
        # the hinge: the lower bone's rest +X carried by the anchored bone (no twist of its own)
        hints = tf.rotate_vectors(rot[:, upper_bones], rig.rest_relative[lower_bones, :3, 0])
        _place(rot, org, lengths, lower_bones, np.stack([x[2] for x in second], axis=1),
               np.stack([x[3] for x in second], axis=1), hints)
    ends = np.array([x[0] for x in effectors], dtype=np.int64)
    rot[:, ends] = np.stack([x[1] for x in effectors], axis=1)
    org[:, ends] = np.stack([x[2] for x in effectors], axis=1)

    _fingers(rig, data, state, rot, org)
    frames = tf.rigid_from_rotation_translation(rot, org)
    return UserPose(BodyPose(topo, frames, lengths), bend)


def _reconstruct_compiled(rig: UserRig, data: TrackerArrays, state: HoldState) -> UserPose:
    """:func:`reconstruct` in a handful of compiled calls (the same poses, to rounding)."""
    k = rig.kernel_layout
    f, r = data.pose_valid.shape
    n, nf = len(k.spine), len(k.hands)
    # the kernels update the state's arrays in place: they must be ones they can write
    state.poses, state.markers_local = _writable(state.poses), _writable(state.markers_local)
    state.marker_times, state.curls = _writable(state.marker_times), _writable(state.curls)
    state.has_pose = _writable(state.has_pose, np.bool_)
    state.has_marker = _writable(state.has_marker, np.bool_)
    usable = np.empty((f, r), dtype=bool)
    filled, bones = np.empty((f, r, 4, 4)), np.empty((f, r, 4, 4))
    pelvis_rot, delta = np.empty((f, 3, 3)), np.empty((f, 3, 3))
    pelvis_org, skull, spine_root, line = (np.empty((f, 3)) for _ in range(4))
    shoulders = np.empty((f, 2, 3))
    bad = reconstruction_kernels.trunk_kernel(
        _writable(data.poses), _writable(data.pose_valid, np.bool_), state.poses,
        state.has_pose, k.mounted, k.rest_trackers, k.rest_root_inverse, k.bone_in_tracker,
        k.roles, k.bones, k.trunk_joints, k.joint_roles, k.joint_local, k.rest, k.lengths,
        k.rest_hips, usable, filled, bones, pelvis_rot, pelvis_org, skull, shoulders, delta,
        spine_root, line)
    if bad or state.reported:
        _report(state, rig.layout.mounted_roles, usable[:, rig.mounted], "tracker", data.times)
    bend = np.empty((f, 3))
    ik_kernels.solve_spine_bend_kernel(delta, spine_root, k.spine_rest, k.spine_lengths, skull,
                                       line, k.rest_shoulder_line, k.clavicle_vertebra,
                                       SPINE_ITERATIONS, bend)
    world, joints = np.empty((f, n, 3, 3)), np.empty((f, n + 1, 3))
    ik_kernels.bent_spine_kernel(delta, spine_root, k.spine_rest, k.spine_lengths, bend, world,
                                 joints)
    spine_rot, spine_joints = np.empty((f, n, 3, 3)), np.empty((f, n + 1, 3))
    ik_kernels.join_spine_kernel(world, joints, skull, spine_rot, spine_joints)
    frames, lengths = np.empty((f, len(k.lengths), 4, 4)), np.empty((f, len(k.lengths)))
    reconstruction_kernels.body_kernel(
        filled, bones, k.mounted, k.roles, k.bones, k.clavicle_vertebra, k.limbs,
        k.limb_joints, k.joint_roles, k.joint_local, k.rest_relative, k.lengths, k.rest_hips,
        k.spine, pelvis_rot, pelvis_org, skull, shoulders, spine_rot, spine_joints, frames,
        lengths)
    times = _writable(data.times)
    meta_rot, bases = np.empty((f, nf, 3, 3)), np.empty((f, nf, 3))
    flex, seen_time, marker_tips = np.empty((f, nf)), np.empty((f, nf)), np.empty((f, nf, 3))
    curl_known, marker_known = np.empty((f, nf), dtype=bool), np.empty((f, nf), dtype=bool)
    curled = reconstruction_kernels.finger_holds_kernel(
        times, _writable(data.markers), _writable(data.marker_valid, np.bool_),
        _writable(data.curls), state.markers_local, state.has_marker, state.marker_times,
        state.curls, k.hands, k.metacarpals, k.channels, k.meta_rest_rot, k.meta_rest_offset,
        k.meta_lengths, k.curl_open, k.curl_span, k.curl_fist, k.has_curl, frames, meta_rot,
        bases, flex, curl_known, marker_tips, marker_known, seen_time)
    tips = marker_tips
    if curled:
        curl_rots, curl_tips = np.empty((f, nf, 3, 3, 3)), np.empty((f, nf, 3))
        ik_kernels.finger_chain_kernel(k.chains[0], k.chains[1], meta_rot, bases, flex, flex,
                                       True, curl_rots, curl_tips)
        tips = np.empty((f, nf, 3))
        reconstruction_kernels.finger_targets_kernel(times, seen_time, curl_known,
                                                     marker_known, marker_tips, curl_tips,
                                                     tips)
    rots, reached = np.empty((f, nf, 3, 3, 3)), np.empty((f, nf, 3))
    ik_kernels.finger_rotations_kernel(*k.chains, meta_rot, bases, tips, rots, reached)
    reconstruction_kernels.phalanges_kernel(k.phalanges, k.lengths, bases, rots, frames)
    return UserPose(BodyPose(rig.topology, frames, lengths), bend)


SPINE_ITERATIONS: int = 8
"""The spine bend's Gauss-Newton iterations (``ik.solve_spine_bend``'s default)."""


def _writable(values: Array, dtype: type = np.float64) -> Array:
    """``values`` as the compiled kernels take them: a C-ordered writable array of ``dtype``
    (itself where it is one already; a read-only or strided array would compile the kernel
    again for its own type)."""
    if (type(values) is np.ndarray and values.dtype == dtype and values.flags.c_contiguous
            and values.flags.writeable):
        return values
    return np.array(values, dtype=dtype, order="C")


def _stacked(bones: list[tuple[int, Array, Array, Array]]
             ) -> tuple[NDArray[np.int64], Array, Array, Array]:
    """(bone, head, tail, hint) rows -> bone indices (K,) and heads, tails, hints (F, K, 3)."""
    return (np.array([x[0] for x in bones], dtype=np.int64),
            *(np.stack([x[k] for x in bones], axis=1) for k in (1, 2, 3)))


def _place(rot: Array, org: Array, lengths: Array, bones: NDArray[np.int64], head: Array,
           tail: Array, x_hint: Array) -> None:
    """Bones ``bones`` (K,) from ``head`` to ``tail`` (F, K, 3), +X from ``x_hint``
    (F, K, 3), rescaled to join."""
    axis = tail - head
    length = np.sqrt(axis[..., 0] * axis[..., 0] + axis[..., 1] * axis[..., 1]
                     + axis[..., 2] * axis[..., 2])
    ok = length > 1e-9
    if not ok.all():
        # A zero-length bone (coincident joints) keeps its rest length along the hint's normal.
        axis = np.where(ok[..., None], axis, cross3(x_hint, np.array([0.0, 0.0, 1.0])) + 1e-9)
    rot[:, bones] = rotation_from_axes_zx(axis, x_hint)
    org[:, bones] = head
    lengths[:, bones] = np.where(ok, length, lengths[:, bones])


def join_spine(rotations: Array, joints: Array, end: Array) -> tuple[Array, Array]:
    """The spine (rotations (F, N, 3, 3), joints (F, N + 1, 3)) turned about its root and
    rescaled so that its last joint is exactly ``end`` (F, 3): bones rescaled to join."""
    if ik_kernels.compiled():
        return ik_kernels.join_spine(rotations, joints, end)
    start = joints[:, 0]
    reach = joints[:, -1] - start
    chord = end - start
    scale = np.linalg.norm(chord, axis=-1) / np.maximum(np.linalg.norm(reach, axis=-1), 1e-12)
    align = rotation_between(reach, chord)
    moved = start[:, None] + scale[:, None, None] * np.einsum("fij,fkj->fki", align,
                                                              joints - start[:, None])
    return align[:, None] @ rotations, moved


def _fallback_from_rest(rig: UserRig, poses: Array, known: BoolArray) -> Array:
    """Roles never seen yet: placed by the rest pose relative to the root tracker (or the rest
    pose itself where the root was never seen either), so the body holds its shape. Only worn
    roles are filled: nothing reads the others."""
    if known[:, rig.mounted].all():
        return poses
    lay = rig.layout
    root = rig.role("root")
    out = poses.copy()
    # world-from-tracker of the root as its rest placement would have it
    root_tracker = np.where(known[:, root, None, None], poses[:, root], lay.rest_trackers[root])
    move = root_tracker @ lay.rest_root_inverse
    for r in np.flatnonzero(rig.mounted):
        missing = ~known[:, r]
        if missing.any():
            out[missing, r] = move[missing] @ lay.rest_trackers[r]
    return out


# -------------------------------------------------------------------------------- fingers


def _fingers(rig: UserRig, data: TrackerArrays, state: HoldState, rot: Array,
             org: Array) -> None:
    """Metacarpals rigid in the hand; phalanges from markers, curls or held, by Eq. 3.

    A lost marker's target is its last position in the hand frame, blended toward the curl
    estimate (the calibrated finger's tip at the curl's flexion) where the finger has a curl
    reading (current or held), by :func:`marker_fade_weight` of the time since it was seen.

    Both hands at once: their ten fingers (left then right, the order of the glove channels
    and markers) are stacked on one axis, each finger carrying its own hand's frame, and every
    finger is solved on its own, so this is the same work as one hand after the other."""
    f = len(data)
    fingers = rig.stacked_fingers
    hand_rot, wrist = rot[:, fingers.hands], org[:, fingers.hands]  # (F, 10, 3, 3), (F, 10, 3)
    meta = fingers.metacarpals
    meta_rot = hand_rot @ fingers.meta_rest_rot
    meta_org = wrist + np.einsum("fkij,kj->fki", hand_rot, fingers.meta_rest_offset)
    rot[:, meta], org[:, meta] = meta_rot, meta_org
    bases = meta_org + fingers.meta_lengths * meta_rot[..., 2]
    chains = fingers.chains
    # extended tips, then curls where the glove gives them, then markers where seen
    cols = fingers.channels
    readings = data.curls[:, cols]
    curl_ok = np.isfinite(readings) & rig.has_curl[cols]
    held_curls, curl_known = _forward_fill(readings, curl_ok, state.curls[cols],
                                           np.isfinite(state.curls[cols]))
    if curl_ok.any():
        last_curl = np.maximum.accumulate(np.where(curl_ok, np.arange(f)[:, None], -1),
                                          axis=0)[-1]
        read = np.flatnonzero(last_curl >= 0)
        state.curls[cols[read]] = readings[last_curl[read], read]
    hand_frame = tf.rigid_from_rotation_translation(hand_rot, wrist)
    world = data.markers[:, cols]
    seen = data.marker_valid[:, cols] & np.all(np.isfinite(world), axis=-1)
    local = tf.transform_points(tf.rigid_inverse(hand_frame),
                                np.where(seen[..., None], world, 0.0))
    held, marker_known = _forward_fill(local, seen, state.markers_local[cols],
                                       state.has_marker[cols])
    # when each marker was last seen (this call's frames, else the state's), for the fade
    last_seen = np.maximum.accumulate(np.where(seen, np.arange(f)[:, None], -1), axis=0)
    earlier_times = state.marker_times[cols]  # (a copy) before this call's frames update them
    if seen.any():
        got = np.flatnonzero(last_seen[-1] >= 0)
        state.markers_local[cols[got]] = local[last_seen[-1, got], got]
        state.marker_times[cols[got]] = data.times[last_seen[-1, got]]
        state.has_marker[cols[got]] = True
    marker_tips = tf.transform_points(hand_frame, held)
    if marker_known.all() and not curl_known.any():
        # Every finger has its marker and none a curl: the curl tips would weigh nothing
        # (the fade is 0 without a curl) and stand in for no lost marker.
        tips = marker_tips
    else:
        span = np.where(rig.curl_span[cols] != 0, rig.curl_span[cols], 1.0)
        t = np.clip((held_curls - rig.curl_open[cols]) / span, 0.0, 1.0)
        flex = np.where(curl_known, t * rig.curl_fist[cols], 0.0)
        flex = np.minimum(np.nan_to_num(flex), FINGER_FLEXION_CAP)
        _, curl_tips = finger_tips_from_flexion(chains, meta_rot, bases, flex, flex)
        seen_time = np.where(last_seen >= 0, data.times[np.maximum(last_seen, 0)],
                             earlier_times)
        # Seen this frame: elapsed is 0 and the weight exactly 0, so the marker is used as is.
        fade = np.where(curl_known, marker_fade_weight(data.times[:, None] - seen_time), 0.0)
        marker_tips = marker_tips + fade[..., None] * (curl_tips - marker_tips)
        tips = np.where(marker_known[..., None], marker_tips, curl_tips)
    phalanx_rot, _ = solve_fingers(chains, meta_rot, bases, tips)
    ids = fingers.phalanges  # (10, 3)
    rot[:, ids.reshape(-1)] = phalanx_rot.reshape(f, -1, 3, 3)
    org[:, ids[:, 0]] = bases
    org[:, ids[:, 1]] = bases + rig.lengths[ids[:, 0]][:, None] * phalanx_rot[:, :, 0, :, 2]
    org[:, ids[:, 2]] = (org[:, ids[:, 1]]
                         + rig.lengths[ids[:, 1]][:, None] * phalanx_rot[:, :, 1, :, 2])


def marker_fade_weight(elapsed: Array) -> Array:
    """The weight (same shape as ``elapsed``, in [0, 1]) of the curl estimate in a lost
    marker's target, ``elapsed`` seconds after it was last seen: ``1 - exp(-elapsed / tau)``
    with tau = :data:`MARKER_FADE_TIME`. Zero for a marker seen now, for time running backwards
    and for non-finite times (the held position stays: nothing is invented from bad clocks)."""
    elapsed = np.asarray(elapsed, dtype=np.float64)
    ok = np.isfinite(elapsed) & (elapsed > 0)
    return np.where(ok, -np.expm1(-np.where(ok, elapsed, 0.0) / MARKER_FADE_TIME), 0.0)
