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

The rig precomputed from a profile is :mod:`.user_rig`'s; the per-frame work runs in a handful
of compiled kernels (``kernels.reconstruction`` and the IK kernels), the only implementation.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..folded_log import FoldedLog
from ..formats.frame import (
    FINGER_CHANNELS,
    FINGERTIP_MARKERS,
    TRACKER_ROLES,
    TrackerFrame,
)
from ..formats.take import Take
from ..kernels import ik as ik_kernels
from ..kernels import reconstruction as reconstruction_kernels
from ..kernels.arrays import elementwise, writable
from ..kernels.reconstruction import MARKER_FADE_TIME
from ..model.pose import BodyPose
from .user_rig import (
    REQUIRED_ROLES,
    KernelLayout,
    ReconstructionLayout,
    StackedFingers,
    UserRig,
    finger_chains_of,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["MARKER_FADE_TIME", "REQUIRED_ROLES", "KernelLayout", "ReconstructionLayout",
           "StackedFingers", "UserRig", "finger_chains_of"]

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
        ours, theirs = _shared_columns(TRACKER_ROLES, h.roles)
        poses[:, ours] = take.poses[:, theirs]
        valid[:, ours] = take.pose_valid[:, theirs]
        markers = np.zeros((f, len(FINGERTIP_MARKERS), 3))
        mvalid = np.zeros((f, len(FINGERTIP_MARKERS)), dtype=bool)
        ours, theirs = _shared_columns(FINGERTIP_MARKERS, h.markers)
        markers[:, ours] = take.markers[:, theirs]
        mvalid[:, ours] = take.marker_valid[:, theirs]
        curls = np.full((f, len(FINGER_CHANNELS)), np.nan)
        ours, theirs = _shared_columns(FINGER_CHANNELS, h.curls)
        curls[:, ours] = take.curls[:, theirs]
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
            roles, got = _present(frame.poses, _ROLE_SLOT)
            if roles:
                poses[i, roles] = [pose.matrix for pose in got]
                valid[i, roles] = [pose.valid for pose in got]
            slots, seen = _present(frame.markers, _MARKER_SLOT)
            if slots:
                markers[i, slots] = [marker.position for marker in seen]
                mvalid[i, slots] = [marker.valid for marker in seen]
            columns, read = _present(frame.curls, _CURL_SLOT)
            if columns:
                curls[i, columns] = read
        return cls(np.array([fr.time for fr in frames], dtype=np.float64), poses, valid,
                   markers, mvalid, curls)


_ROLE_SLOT = {role: r for r, role in enumerate(TRACKER_ROLES)}
_MARKER_SLOT = {name: m for m, name in enumerate(FINGERTIP_MARKERS)}
_CURL_SLOT = {name: c for c, name in enumerate(FINGER_CHANNELS)}
"""Each tracker role's, marker's and curl channel's column in :class:`TrackerArrays`."""


def _shared_columns(names: Sequence[str], present: Sequence[str]
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The columns (N,) among ``names`` of the N of them that ``present`` holds, and their
    columns (N,) there (the first where one stands twice)."""
    pairs = [(i, list(present).index(name)) for i, name in enumerate(names) if name in present]
    ours = np.array([i for i, _ in pairs], dtype=np.int64)
    return ours, np.array([k for _, k in pairs], dtype=np.int64)


def _present(channels: Mapping[str, Any], slot_of: Mapping[str, int]
             ) -> tuple[list[int], list[Any]]:
    """The columns (``slot_of`` by name) and values of ``channels`` that have a column and a
    value (not None), in the channels' order."""
    got = [(slot, value) for name, value in channels.items()
           if value is not None and (slot := slot_of.get(name)) is not None]
    return [slot for slot, _ in got], [value for _, value in got]


def usable_poses(poses: Array, valid: BoolArray) -> BoolArray:
    """(F, R): valid and a proper rigid transform (finite, last row 0 0 0 1, orthonormal
    rotation within 1e-3)."""
    return ik_kernels.usable_poses(poses, valid)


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
    events: FoldedLog = field(default_factory=lambda: FoldedLog(log, "tracking"))

    @classmethod
    def empty(cls) -> HoldState:
        return cls(np.broadcast_to(np.eye(4), (len(TRACKER_ROLES), 4, 4)).copy(),
                   np.zeros(len(TRACKER_ROLES), dtype=bool),
                   np.zeros((len(FINGERTIP_MARKERS), 3)),
                   np.zeros(len(FINGERTIP_MARKERS), dtype=bool),
                   np.full(len(FINGERTIP_MARKERS), np.nan),
                   np.full(len(FINGER_CHANNELS), np.nan))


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
                state.events.event(logging.INFO, "back", name, "%s '%s' is back at t=%.3f s",
                                   what, name, times[first])
                state.reported.discard(name)
                if not column[first:].all():
                    lost = first + int(np.argmin(column[first:]))
                    state.events.event(logging.WARNING, "lost", name,
                                       "%s '%s' lost at t=%.3f s; holding its last pose", what,
                                       name, times[lost])
                    state.reported.add(name)
        elif not all_good[k]:
            lost = int(np.argmin(column))
            state.events.event(logging.WARNING, "lost", name,
                               "%s '%s' missing or invalid at t=%.3f s; holding its last pose",
                               what, name, times[lost])
            state.reported.add(name)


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
    held poses between calls (a fresh one when None). A handful of compiled calls
    (``kernels.reconstruction`` and the IK kernels), in the order of the module's docstring."""
    state = HoldState.empty() if state is None else state
    k = rig.kernel_layout
    f, r = data.pose_valid.shape
    n, nf = len(k.spine), len(k.hands)
    # the kernels update the state's arrays in place: they must be ones they can write
    state.poses, state.markers_local = writable(state.poses), writable(state.markers_local)
    state.marker_times, state.curls = writable(state.marker_times), writable(state.curls)
    state.has_pose = writable(state.has_pose, np.bool_)
    state.has_marker = writable(state.has_marker, np.bool_)
    usable = np.empty((f, r), dtype=bool)
    filled, bones = np.empty((f, r, 4, 4)), np.empty((f, r, 4, 4))
    pelvis_rot, delta = np.empty((f, 3, 3)), np.empty((f, 3, 3))
    pelvis_org, skull, spine_root, line = (np.empty((f, 3)) for _ in range(4))
    shoulders = np.empty((f, 2, 3))
    bad = reconstruction_kernels.trunk_kernel(
        writable(data.poses), writable(data.pose_valid, np.bool_), state.poses,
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
    times = writable(data.times)
    meta_rot, bases = np.empty((f, nf, 3, 3)), np.empty((f, nf, 3))
    flex, seen_time, marker_tips = np.empty((f, nf)), np.empty((f, nf)), np.empty((f, nf, 3))
    curl_known, marker_known = np.empty((f, nf), dtype=bool), np.empty((f, nf), dtype=bool)
    curled = reconstruction_kernels.finger_holds_kernel(
        times, writable(data.markers), writable(data.marker_valid, np.bool_),
        writable(data.curls), state.markers_local, state.has_marker, state.marker_times,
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


def join_spine(rotations: Array, joints: Array, end: Array) -> tuple[Array, Array]:
    """The spine (rotations (F, N, 3, 3), joints (F, N + 1, 3)) turned about its root and
    rescaled so that its last joint is exactly ``end`` (F, 3): bones rescaled to join."""
    return ik_kernels.join_spine(rotations, joints, end)


def marker_fade_weight(elapsed: Array) -> Array:
    """The weight (same shape as ``elapsed``, in [0, 1]) of the curl estimate in a lost
    marker's target, ``elapsed`` seconds after it was last seen: ``1 - exp(-elapsed / tau)``
    with tau = :data:`MARKER_FADE_TIME`. Zero for a marker seen now, for time running backwards
    and for non-finite times (the held position stays: nothing is invented from bad clocks)."""
    return elementwise(reconstruction_kernels.fade_weight_kernel, elapsed)
