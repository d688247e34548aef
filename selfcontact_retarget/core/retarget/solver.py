"""RetargetSolver: tracker frames in, an avatar pose out, self-contacts kept.

``RetargetSolver(user, avatar).step(frame)`` for live use and ``.solve(take)`` for whole takes
run the same vectorised functions (a live frame is a batch of one), so both give the same poses.
Per batch of frames (DESIGN section 2):

1. reconstruct the performer (``reconstruction``);
2. encode the targets on the performer's surface elements (``egocentric``);
3. the avatar's raw pose: the performer's bone orientations on the avatar skeleton, its sacrum
   at the performer's scaled by the ratio of standing sacrum heights, its spine bent by the
   performer's uniform bend spread over its own vertebrae;
4. decode the targets on the avatar's raw pose (Eq. 1, with tau'/tau);
5. avatar IK: hands and feet from their three targets (rigid fit), two-bone IK of the four
   limbs with the swivel blend (an arm whose elbow touches something first turns its clavicle
   so the elbow can reach its target, ``arm_contacts``), fingers by Eq. 3 and realignment;
   the trunk stays raw. The right arm's targets are decoded a second time on the pose with the
   legs and the left arm solved, so that limbs touching each other meet where the other one
   ended up;
6. local rotations (w, x, y, z) of every avatar bone relative to its rest, and the root location.

Nothing here raises mid-take for bad input: missing or invalid trackers are held (with a
warning), and a frame whose result is not finite is replaced by the last good one (warning).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..formats.frame import TrackerFrame
from ..formats.profiles import AvatarProfile, UserProfile
from ..formats.take import Take
from ..geometry import transforms as tf
from ..kernels import solver as solver_kernels
from ..model.body_model import BodyModel
from ..model.humanoid import FINGERS, SIDES, Topology, finger_bone_name
from ..model.pose import BodyPose, local_from_world
from ..model.surface import (
    KIND_CAPSULE,
    KIND_FLOOR,
    KIND_SPHERE,
    ClosedShell,
    ClosestPoints,
    PosedSurface,
)
from .arm_contacts import (
    CONTACT_FAR,
    CONTACT_NEAR,
    FingersUnderElbow,
    HandFingers,
    Limb,
    assist_reach,
    contact_weight,
    fingertips_reach,
    other_arm_share,
)
from .egocentric import EgocentricMap, Encoding, decode, encode_posed, limb_of_bone
from .ik import (
    THUMB_TURN,
    FingerChains,
    bent_spine,
    rigid_fit,
    rotation_about,
    solve_fingers,
    solve_spine_bend,
    solve_two_bone,
)
from .metrics import SolveDetail
from .reconstruction import (
    HoldState,
    TrackerArrays,
    UserPose,
    UserRig,
    finger_chains_of,
    join_spine,
    reconstruct,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

DEFAULT_CHUNK = 64
"""Frames per vectorised batch in :meth:`RetargetSolver.solve` (bounds memory; about the
fastest size on a machine with a few MB of cache per core)."""

SKIN_GIVE = 0.003
"""Metres: the deepest a decoded target may sink into an avatar element it touches (skin
gives a few millimetres under a fingertip), however deep the performer's own target sank."""

DEFAULT_SWEEPS = 1
"""Gauss-Seidel sweeps over the arms (see ``RetargetSolver._ik``). More sweeps were measured
to oscillate between two touching arms rather than settle, so one is the default."""


FINGERTIP_ON_TARGET = 0.001
"""Metres: a fingertip this near its (pushed-out) target needs no check of its own
penetration (:meth:`RetargetSolver._solve_fingers`)."""

TIP_KEEP_OUT_PASSES = 3
"""How many times a fingertip kept out of the solid elements is aimed again by what it still
sinks (:meth:`RetargetSolver._tips_kept_out`): a capped finger's tip comes out by the part of
each push its free joints can follow."""

PRESSED_YAW_GIVE = np.radians(15.0)
"""Radians a finger's yaw caps give way by when a solid element pushes its tip out
(:meth:`RetargetSolver._tips_kept_out`): a fingertip pressed sideways against a body spreads
past what the finger reaches by itself (its passive abduction), rather than sinking in."""


@dataclass(frozen=True, eq=False)
class AvatarFrames:
    """Retargeted poses for F frames: ``local_quats`` (F, B, 4) (w, x, y, z) rest-relative,
    ``root`` (F, 3) the root bone's head in the world, ``times`` (F,), and ``bone_names`` (B,)
    the avatar's canonical bones in that order. ``held`` (F,) marks frames replaced by the last
    good one because their result was not finite."""

    bone_names: tuple[str, ...]
    times: Array
    local_quats: Array
    root: Array
    held: NDArray[np.bool_]


@dataclass
class _LiveState:
    hold: HoldState = field(default_factory=HoldState.empty)
    last_quats: Array | None = None
    last_root: Array | None = None
    warned_nan: bool = False
    near: Array | None = None
    near_time: float = 0.0


class RetargetSolver:
    """Retargets one performer (``user``) onto one avatar (``avatar``, an AvatarProfile or a
    bare BodyModel with its standing ``avatar_sacrum_height``)."""

    def __init__(self, user: UserProfile, avatar: AvatarProfile | BodyModel,
                 avatar_sacrum_height: float | None = None, chunk: int = DEFAULT_CHUNK,
                 sweeps: int = DEFAULT_SWEEPS) -> None:
        if isinstance(avatar, AvatarProfile):
            body = avatar.body
            height = avatar.sacrum_height if avatar_sacrum_height is None else \
                avatar_sacrum_height
        else:
            body = avatar
            if avatar_sacrum_height is None:
                raise ValueError("a bare avatar BodyModel needs avatar_sacrum_height (metres)")
            height = avatar_sacrum_height
        if not (np.isfinite(height) and height > 0):
            raise ValueError(f"avatar sacrum height must be a positive number of metres, got "
                             f"{height}")
        self.user = user
        self.avatar_body = body
        self.rig = UserRig.build(user)
        self.ego = EgocentricMap.build(user.body, body)
        if self.ego.missing:
            log.warning("surface elements %s are on only one of the bodies; they are left out "
                        "of the egocentric coordinates", list(self.ego.missing))
        for part in (*user.body.missing, *body.missing):
            log.warning("'%s' was not calibrated (%s); the solver does without it",
                        part.name, part.reason)
        self.scale = float(height) / float(user.sacrum_height)
        self.chunk = int(chunk)
        self._avatar = _AvatarRig.build(body, self.ego, user.body)
        # The pelvis bone runs from the hip centre to the first spine joint, which each rig
        # places its own way (an upright Mixamo "Hips", a game_engine pelvis leaning back 25
        # degrees): it turns from its own rest as the performer's turns from theirs, rather
        # than copying the performer's world orientation.
        user_rest_pelvis = user.body.skeleton.rest_frames[self._avatar.user_pelvis, :3, :3]
        self._pelvis_from_user = (user_rest_pelvis.T
                                  @ self._avatar.rest_world[self._avatar.pelvis])
        self.sweeps = int(sweeps)
        self._arm_targets = {}
        for s in SIDES:
            idx = np.array([k for k, t in enumerate(self.ego.targets) if t.limb == f"arm_{s}"],
                           dtype=np.int64)
            self._arm_targets[s] = (idx, EgocentricMap.build(
                user.body, body, [self.ego.targets[k] for k in idx]))
        self._hand_frames = {}
        for s in SIDES:
            idx = self._avatar.limbs[s][0].frame_targets
            sub = EgocentricMap.build(user.body, body, [self.ego.targets[k] for k in idx])
            self._hand_frames[s] = (idx, sub, _SolidElements.of(sub))
        # The elements a reached fingertip is kept out of: those that stay where they are once
        # a hand is solved (the trunk is the raw pose's, the legs are solved first), not the
        # other arm's, which may move after it.
        topo = body.topology
        settled = np.array([b < 0 or not (limb_of_bone(topo, topo.bone_names[b]) or "")
                            .startswith("arm_") for b in self.ego.destination_elements.bones])
        self._fingertips = {}
        first = self._avatar.fingers[SIDES[0]].tip_targets if self._avatar.fingers else None
        if first is not None:
            sub = EgocentricMap.build(user.body, body, [self.ego.targets[k] for k in first])
            self._tips_decoded = (first, sub, _SolidElements.of(sub))
            bone_of = self.ego.destination_elements.bones
            limb_of = np.array([limb_of_bone(topo, topo.bone_names[b]) if b >= 0 else ""
                                for b in bone_of])
            fingers = [np.flatnonzero(np.isin(bone_of, [topo.bone_index[finger_bone_name(
                f, seg, SIDES[0])] for seg in ("01", "02", "03")])) for f in FINGERS]
            other_limb = self._avatar.limbs[SIDES[1]][0]
            resting = np.array([k for k in self._arm_targets[SIDES[1]][0]
                                if k != other_limb.pole_target], dtype=np.int64)
            self._again = (first, np.flatnonzero(limb_of == f"arm_{SIDES[1]}"), resting,
                           other_limb.pole_target, fingers)
        else:
            self._again = None
        if self._avatar.fingers is not None:
            for s in SIDES:
                idx = self._avatar.fingers[s].tip_targets
                sub = EgocentricMap.build(user.body, body, [self.ego.targets[k] for k in idx])
                sub = dataclasses.replace(sub, active=sub.active & settled)
                self._fingertips[s] = (idx, sub, _SolidElements.of(sub))
        self._touchable = self.ego.active & (self.ego.kinds != KIND_FLOOR)
        if self._again is not None:
            # (5, E) the trunk's, head's and legs' elements the first hand's fingertips touch
            tips = self._again[0]
            self._tips_settled = self._fingertips[SIDES[0]][1].active & self._touchable[tips]
            in_a_row = bool(np.all(np.diff(tips) == 1))
            self._first_tips_span = slice(int(tips[0]), int(tips[-1]) + 1) if in_a_row \
                else tips
        self._solid_full = _SolidElements.of(self.ego, source=True)
        self._solid = _SolidElements.of(self.ego)
        self._arm_solid = {s: _SolidElements.of(sub) for s, (_, sub) in
                           self._arm_targets.items()}
        self._live = _LiveState()
        self._limb_stacks: dict[tuple[Limb, ...], _LimbStack] = {}

    # ------------------------------------------------------------------------------ API

    @property
    def bone_names(self) -> tuple[str, ...]:
        return self.avatar_body.topology.bone_names

    def reset(self) -> None:
        """Forget held trackers and poses (a new take or a new live session)."""
        self._live = _LiveState()

    def step(self, frame: TrackerFrame) -> tuple[Array, Array]:
        """One live frame -> local rotations (B, 4) (w, x, y, z) and root location (3,)."""
        result = self._solve_arrays(TrackerArrays.from_frames([frame]), self._live)
        return result.local_quats[0], result.root[0]

    def solve(self, take: Take | TrackerArrays,
              progress: Callable[[int, int], None] | None = None) -> AvatarFrames:
        """Every frame of ``take``, vectorised in chunks; ``progress(done, total)`` is called
        after each chunk. Starts from a fresh hold state (as :meth:`reset` does)."""
        return self.solve_with_detail(take, progress, detail=False)[0]

    def solve_with_detail(self, take: Take | TrackerArrays,
                          progress: Callable[[int, int], None] | None = None,
                          detail: bool = True) -> tuple[AvatarFrames, list[SolveDetail]]:
        """:meth:`solve`, also returning the per-chunk :class:`SolveDetail` when ``detail``."""
        data = take if isinstance(take, TrackerArrays) else TrackerArrays.from_take(take)
        state = _LiveState()
        parts: list[AvatarFrames] = []
        details: list[SolveDetail] = []
        total = len(data)
        for start in range(0, total, self.chunk):
            piece = _slice(data, start, min(total, start + self.chunk))
            out = self._solve_arrays(piece, state, details if detail else None)
            parts.append(out)
            if progress is not None:
                progress(start + len(piece), total)
        return _joined(parts, self.bone_names), details

    # -------------------------------------------------------------------------- the work

    def solve_poses(self, user: UserPose, times: Array,
                    progress: Callable[[int, int], None] | None = None,
                    detail: bool = False) -> tuple[AvatarFrames, list[SolveDetail]]:
        """The avatar's poses for F source poses known whole (a mocap clip's: no trackers, no
        reconstruction; see :meth:`user_pose_of`) at ``times`` (F,), in chunks like
        :meth:`solve`; with ``detail`` also the per-chunk :class:`SolveDetail`."""
        state = _LiveState()
        parts: list[AvatarFrames] = []
        details: list[SolveDetail] = []
        total = len(times)
        for start in range(0, total, self.chunk):
            stop = min(total, start + self.chunk)
            piece = UserPose(user.pose[start:stop], user.spine_bend[start:stop])
            parts.append(self._solve_user(piece, times[start:stop], state,
                                          details if detail else None))
            if progress is not None:
                progress(stop, total)
        return _joined(parts, self.bone_names), details

    def user_pose_of(self, pose: BodyPose) -> UserPose:
        """A source pose known whole (F frames of the source body's bone frames) as the
        solver's source: its spine bent uniformly from the pelvis to its skull base, carrying
        its shoulder line (the bend :func:`reconstruct` finds from trackers, which the avatar's
        raw pose spreads over the avatar's vertebrae), and the clavicles joining the clavicle
        vertebra to the shoulders, as reconstruction joins them; every other bone is kept."""
        rig = self.rig
        lay = rig.layout
        topo = rig.topology
        ip = rig.index("pelvis")
        pelvis = pose.frames[:, ip]
        delta = pelvis[:, :3, :3] @ rig.rest[ip, :3, :3].T
        spine_root = pelvis[:, :3, 3] + rig.lengths[ip] * pelvis[:, :3, 2]
        # (each joint is the head of the bone that starts there)
        skull = pose.frames[:, rig.index("head"), :3, 3]
        shoulders = {side: pose.frames[:, rig.index(f"upperarm_{side}"), :3, 3]
                     for side in SIDES}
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

    def _solve_arrays(self, data: TrackerArrays, state: _LiveState,
                      details: list[SolveDetail] | None = None) -> AvatarFrames:
        return self._solve_user(reconstruct(self.rig, data, state.hold), data.times, state,
                                details)

    def _solve_user(self, user: UserPose, times: Array, state: _LiveState,
                    details: list[SolveDetail] | None = None) -> AvatarFrames:
        """Steps 2 to 6 (see the module docstring) for the source's poses ``user``."""
        ego = self.ego
        user_pose = user.pose
        user_targets = ego.source_targets.positions(user_pose)
        user_joints = user_pose.joint_positions()
        posed = ego.source_elements.at_pose(user_pose)
        # one closest-point query serves the encoding and the performer's own penetration
        user_res = posed.closest(user_targets)
        encoding = encode_posed(ego, posed, user_targets, user_joints, ego.source_chains,
                                user_res)
        # How deep the performer's own targets sink into its solid elements: tracking and
        # calibration error (a fingertip 10 to 30 mm inside the other arm), which the avatar
        # reproduces only as far as skin gives under a touch.
        source_depth, _ = _penetration(self._solid_full, posed, user_targets, user_res)
        near = _nearness(self._touchable, user_res.distances, times, state)
        raw = self._raw_pose(user)
        avatar, decoded = self._ik(user_pose.frames, raw, encoding,
                                   np.minimum(source_depth, SKIN_GIVE), near,
                                   self._fingertips_again(user_res.distances),
                                   user_res.distances)
        quats, root = local_from_world(self.avatar_body.skeleton, avatar)
        held = _hold_non_finite(quats, root, state, times)
        if details is not None:
            # (the directions served the decoding; a report keeps every chunk's encoding)
            kept = dataclasses.replace(encoding, directions=None)
            details.append(SolveDetail(user_pose, user_targets, kept, raw, avatar, decoded))
        return AvatarFrames(self.bone_names, times, quats, root, held)

    def _raw_pose(self, user: UserPose) -> BodyPose:
        """The performer's world bone orientations on the avatar skeleton (F frames)."""
        av = self._avatar
        u = user.pose
        f = u.frames.shape[0]
        rot = np.empty((f, av.bone_count, 3, 3))
        if solver_kernels.ik_compiled() and av.parents_first:
            root, frames = np.empty((f, 3)), np.empty((f, av.bone_count, 4, 4))
            k = self._raw_arrays
            solver_kernels.raw_pose_kernel(
                _writable(u.frames), av.copied, av.copied_from, av.user_pelvis, av.pelvis,
                k.pelvis_from_user, self.scale, k.pelvis_rest, av.pelvis_length, av.spine,
                k.spine_rest, k.spine_lengths, _writable(user.spine_bend), k.clavicles,
                k.user_rest_relative, av.rest_rot, av.parents, av.rest_offsets, rot, root,
                frames)
            return BodyPose(av.topology, frames, av.frame_lengths(f))
        rot[:, av.copied] = u.frames[:, av.copied_from, :3, :3]
        rot[:, av.pelvis] = u.frames[:, av.user_pelvis, :3, :3] @ self._pelvis_from_user
        root = u.frames[:, av.user_pelvis, :3, 3] * self.scale
        # the spine: the performer's uniform bend spread over the avatar's own vertebrae
        pelvis_rot = rot[:, av.pelvis]
        delta = pelvis_rot @ av.rest_world[av.pelvis].T
        spine_root = root + av.pelvis_length * pelvis_rot[:, :, 2]
        spine_rot, _ = bent_spine(delta, spine_root, av.rest_world[av.spine],
                                  av.spine_lengths, user.spine_bend)
        rot[:, av.spine] = spine_rot
        # Clavicles keep their rotation from rest relative to the vertebra they hang from:
        # the clavicle vertebra sits at different heights of different spines, so a world copy
        # of the performer's (long, steep) clavicle would lift a short-backed avatar's
        # shoulders.
        for user_c, user_parent, avatar_c, avatar_parent in av.clavicles:
            user_local = (self.rig.rest_relative[user_c, :3, :3].T
                          @ np.swapaxes(u.frames[:, user_parent, :3, :3], -1, -2)
                          @ u.frames[:, user_c, :3, :3])
            rot[:, avatar_c] = rot[:, avatar_parent] @ av.rest_rot[avatar_c] @ user_local
        return av.forward(rot, root)

    @cached_property
    def _again_arrays(self) -> tuple[NDArray[np.int64], ...]:
        """:meth:`_fingertips_again`'s indices as its kernel takes them (built once): the
        tips, the other arm's elements, its resting targets, its elbow (1,) and each finger's
        elements (5, K), -1 padded."""
        tips, other_arm, resting, elbow, fingers = self._again
        width = max([e.size for e in fingers] + [1])
        padded = np.full((len(fingers), width), -1, dtype=np.int64)
        for k, e in enumerate(fingers):
            padded[k, :e.size] = e
        return (np.asarray(tips, dtype=np.int64), np.asarray(other_arm, dtype=np.int64),
                np.asarray(resting, dtype=np.int64), np.array([elbow], dtype=np.int64), padded)

    @cached_property
    def _pressed_chains(self) -> dict[str, FingerChains]:
        """Each hand's finger chains with their yaw caps widened by :data:`PRESSED_YAW_GIVE`,
        for tips pushed out of a solid element (built once)."""
        give = np.array([-PRESSED_YAW_GIVE, PRESSED_YAW_GIVE, 0.0, 0.0])
        fingers = self._avatar.fingers or {}
        return {s: dataclasses.replace(hand.chains, limits=hand.chains.limits + give)
                for s, hand in fingers.items()}

    @cached_property
    def _hand_arrays(self) -> dict[str, _FingerArrays]:
        """Each hand's fingers as the compiled limb kernel takes them (built once)."""
        fingers = self._avatar.fingers or {}
        return {s: _FingerArrays.of(hand) for s, hand in fingers.items()}

    @cached_property
    def _raw_arrays(self) -> _RawPoseArrays:
        av = self._avatar
        return _RawPoseArrays(
            np.ascontiguousarray(self._pelvis_from_user),
            np.ascontiguousarray(av.rest_world[av.pelvis]),
            np.ascontiguousarray(av.rest_world[av.spine]),
            np.ascontiguousarray(av.spine_lengths.reshape(1, -1)),
            np.array(av.clavicles, dtype=np.int64).reshape(-1, 4),
            np.ascontiguousarray(self.rig.rest_relative[:, :3, :3]))

    def _fingertips_again(self, distances: Array) -> FingersUnderElbow | None:
        """How far each fingertip of the first-solved hand is decoded again on the pose with
        the other arm placed (:meth:`_ik`), from the performer's signed ``distances``
        (F, P, E) of every target to every element: as much as the tip touches the other arm
        (its targets alone were decoded where that arm no longer is), and not where a target
        of the other arm touches the finger, the elbow only as far as it reached its target
        (:class:`arm_contacts.FingersUnderElbow`). None without fingers."""
        if self._again is None:
            return None
        tips, other_arm, resting, elbow, fingers = self._again
        if solver_kernels.compiled() and distances.ndim == 3:
            touch, held, under = (np.empty((distances.shape[0], tips.size)) for _ in range(3))
            solver_kernels.fingertips_again_kernel(
                _writable(distances), *self._again_arrays, CONTACT_FAR,
                CONTACT_FAR - CONTACT_NEAR, touch, held, under)
            return FingersUnderElbow(touch, held, under)
        far = np.full(distances.shape[:1] + tips.shape, np.inf)
        tip_near = (np.min(np.abs(distances[:, tips][..., other_arm]), axis=-1)
                    if other_arm.size else far)
        near = np.abs(distances[:, resting])
        held = np.stack([np.min(near[..., e], axis=(-2, -1)) if e.size else far[:, 0]
                         for e in fingers], axis=-1)
        at_elbow = np.abs(distances[:, elbow])
        under = np.stack([np.min(at_elbow[..., e], axis=-1) if e.size else far[:, 0]
                          for e in fingers], axis=-1)
        return FingersUnderElbow(contact_weight(tip_near), contact_weight(held),
                                 contact_weight(under))

    def _ik(self, user_frames: Array, raw: BodyPose, encoding: Encoding,
            allowed: Array, near: Array, again: FingersUnderElbow | None = None,
            distances: Array | None = None) -> tuple[BodyPose, Array]:
        """The avatar's final pose and the decoded targets (F, P, 3); ``allowed`` (F, P) how
        deep each decoded target may sink into the avatar (as deep as the performer's did);
        ``near`` (F, P) how near each of the performer's targets is to touching
        (:func:`_source_nearness`); ``again`` how far the first-solved hand's fingertips are
        decoded again once the other arm is placed (:meth:`_fingertips_again`); ``distances``
        (F, P, E) the performer's signed distances of every target to every element (None:
        the first hand's fingertips are kept out of the raw pose's other arm wholly,
        :meth:`_first_tips_kept_out`).

        Limbs that touch each other are solved in turn (Gauss-Seidel sweeps): the legs from
        targets decoded on the raw pose; then each arm from its targets decoded again on the
        pose as it stands, left then right, ``self.sweeps`` times, so that a hand on the other
        hand (or arm) lands where that one ended up rather than where it was in the raw
        pose."""
        av = self._avatar
        rot = raw.frames[..., :3, :3].copy()
        root = raw.frames[:, 0, :3, 3]
        posed = self.ego.destination_elements.at_pose(raw)
        unpushed = decode(self.ego, encoding, raw, posed)
        decoded = _pushed_out(self.ego, self._solid, unpushed, raw, allowed, posed)
        if distances is not None:
            self._first_tips_kept_out(decoded, unpushed, raw, allowed, distances)
        # The first sweep's left arm is solved from targets decoded on the raw pose, as the legs
        # are, and no leg bone is an ancestor of an arm bone: the three limbs go in one stacked
        # call, exactly as they would one after the other.
        self._solve_limbs(rot, raw, decoded, near, allowed, user_frames,
                          [av.limbs["l"][1], av.limbs["r"][1], av.limbs[SIDES[0]][0]],
                          [SIDES[0]])
        pose = raw
        for sweep in range(self.sweeps):
            for s in SIDES:
                if sweep == 0 and s == SIDES[0]:
                    continue
                pose = av.forward(rot, root)
                idx, sub = self._arm_targets[s]
                posed = sub.destination_elements.at_pose(pose)
                decoded[:, idx] = _pushed_out(
                    sub, self._arm_solid[s], decode(sub, encoding, pose, posed, rows=idx), pose,
                    allowed[:, idx], posed)
                self._solve_limbs(rot, pose, decoded, near, allowed, user_frames,
                                  [av.limbs[s][0]], [s])
        if again is None or self.sweeps == 0 or not np.any(again.touch > 0.0):
            return av.forward(rot, root), decoded
        pose = av.forward(rot, root)
        other = av.limbs[SIDES[1]][0]
        miss = pose.frames[:, other.lower, :3, 3] - decoded[:, other.pole_target]
        weight = again.weight(np.sqrt(np.sum(miss * miss, axis=-1)))
        if not np.any(weight > 0.0):
            return pose, decoded
        # The first hand's fingertips on the other arm were decoded before that arm moved
        # (the arms-crossed hold, where the heavy body's clavicle turn carries the upper arm
        # away from under them): decoded again on the pose as it ends, as far as ``weight``
        # says (a finger the other elbow rests on too, once that elbow missed its target), and
        # the fingers solved again with the hand where it is, so nothing else moves and the
        # two arms cannot chase each other.
        idx, sub, solid = self._tips_decoded
        posed = sub.destination_elements.at_pose(pose)
        redecoded = _pushed_out(sub, solid,
                                decode(sub, encoding, pose, posed, rows=idx),
                                pose, allowed[:, idx], posed)
        decoded[:, idx] += weight[..., None] * (redecoded - decoded[:, idx])
        self._solve_fingers(rot, pose, decoded, allowed, near, SIDES[0])
        return av.forward(rot, root), decoded

    def _first_tips_kept_out(self, decoded: Array, unpushed: Array, raw: BodyPose,
                             allowed: Array, distances: Array) -> None:
        """The first-solved hand's fingertip targets in ``decoded`` (F, P, 3), pushed out of
        the solid elements at the ``raw`` pose from where they were decoded (``unpushed``
        (F, P, 3)), kept out of the other arm there only by its share of each tip's contacts
        (:func:`arm_contacts.other_arm_share`, from the performer's signed ``distances``
        (F, P, E)), out of the trunk and legs wholly (as deep as ``allowed`` (F, P)); in
        place. The other arm is placed after this hand, from targets decoded on it; a tip that
        touches that arm is decoded again once it is (:class:`arm_contacts.FingersUnderElbow`)."""
        if self._again is None:
            return
        tips, other_arm = self._again[0], self._again[1]
        span = self._first_tips_span  # the tips as a slice where they are in a row (views)
        moved = decoded[:, span] != unpushed[:, span]
        if not moved.any():
            return  # no tip sank into anything (the common case)
        rows = np.flatnonzero(np.any(moved, axis=(-2, -1)))
        _, sub, solid = self._fingertips[SIDES[0]]
        at = BodyPose(raw.topology, raw.frames[rows], raw.lengths[rows])
        settled = _pushed_out(sub, solid, unpushed[rows][:, tips], at, allowed[rows][:, tips])
        near = np.abs(distances[rows][:, tips])  # (R, 5, E)
        to_other = (np.min(near[..., other_arm], axis=-1) if other_arm.size
                    else np.full(near.shape[:-1], np.inf))
        to_settled = np.min(np.where(self._tips_settled, near, np.inf), axis=-1)
        share = other_arm_share(to_other, to_settled)[..., None]
        pushed = decoded[rows[:, None], tips]
        decoded[rows[:, None], tips] = settled + share * (pushed - settled)

    def _solve_limbs(self, rot: Array, pose: BodyPose, decoded: Array, near: Array,
                     allowed: Array, user_frames: Array, limbs: list[Limb],
                     finger_sides: list[str]) -> None:
        """Two-bone IK and effector frames of ``limbs``, then the fingers of ``finger_sides``,
        writing world rotations into ``rot`` (F, B, 3, 3) in place. ``near`` (F, P) how near
        each of the performer's targets is to an element it may touch
        (:func:`_source_nearness`): an arm whose elbow touches is helped to reach
        (:func:`arm_contacts.assist_reach`), a hand whose fingertip touches gives way to it
        (:func:`arm_contacts.fingertips_reach`); a hand so moved is kept out of the solid
        elements as its targets are (``allowed`` (F, P), :func:`_pushed_out`)."""
        av = self._avatar
        # every limb at once, stacked on a limb axis L (the limbs share no bone)
        stack = self._limb_stacks.get(tuple(limbs))
        if stack is None:
            stack = self._limb_stacks[tuple(limbs)] = _LimbStack.of(av, limbs)
        if solver_kernels.ik_compiled() and av.parents_first and (
                av.fingers is None or len(finger_sides) == 1):
            self._place_limbs(stack, rot, pose, decoded, near, allowed, user_frames, limbs,
                              finger_sides)
            return
        upper, lower, effector = stack.upper, stack.lower, stack.effector
        world = decoded[:, stack.frame_targets]  # (F, L, 3, 3)
        frame_rot, frame_org = rigid_fit(np.broadcast_to(stack.frame_local, world.shape), world)
        root = pose.frames[:, upper][..., :3, 3]
        self._reach_assists(stack, limbs, rot, pose, decoded, near, allowed, frame_rot,
                            frame_org, root)
        reference = user_frames[:, stack.user_upper][..., :3, 0]
        sol = solve_two_bone(root, rot[:, upper], stack.upper_lengths, stack.lower_lengths,
                             frame_org, decoded[:, stack.pole_targets], reference)
        rot[:, upper], rot[:, lower] = sol.upper, sol.lower
        previous = rot[:, effector].copy()
        rot[:, effector] = frame_rot
        for k, limb in enumerate(limbs):
            if limb.children.size:
                # metacarpals keep their orientation relative to the hand
                turn = frame_rot[:, k] @ np.swapaxes(previous[:, k], -1, -2)
                rot[:, limb.children] = turn[:, None] @ rot[:, limb.children]
        if av.fingers is None:
            return
        placed = av.forward(rot, pose.frames[:, 0, :3, 3])
        for s in finger_sides:
            self._solve_fingers(rot, placed, decoded, allowed, near, s)

    def _place_limbs(self, stack: _LimbStack, rot: Array, pose: BodyPose, decoded: Array,
                     near: Array, allowed: Array, user_frames: Array, limbs: list[Limb],
                     finger_sides: list[str]) -> None:
        """:meth:`_solve_limbs` by the compiled kernels (``solver_kernels``): the frames
        fitted, the reach assists (numpy code, where a target they answer to touches), then
        the limbs and the fingers of the one side in ``finger_sides`` placed in one call."""
        av = self._avatar
        f, count = decoded.shape[0], len(limbs)
        frames = _writable(pose.frames)
        decoded = _writable(decoded)
        near = _writable(near)
        frame_rot, frame_org = np.empty((f, count, 3, 3)), np.empty((f, count, 3))
        root = np.empty((f, count, 3))
        solver_kernels.fit_limbs_kernel(frames, decoded, stack.upper, stack.frame_targets,
                                        stack.frame_local, frame_rot, frame_org, root)
        if stack.contact_targets.size and solver_kernels.any_below(
                near, stack.contact_targets, CONTACT_FAR):
            self._reach_assists(stack, limbs, rot, pose, decoded, near, allowed, frame_rot,
                                frame_org, root)
        hand = self._hand_arrays[finger_sides[0]] if av.fingers is not None \
            else _FingerArrays.none()
        placed = np.empty(frames.shape) if hand.fingers else np.empty((1, 1, 4, 4))
        n = f if hand.fingers else 1
        meta, bases = np.empty((n, 5, 3, 3)), np.empty((n, 5, 3))
        tips, off = np.empty((n, 5, 3)), np.zeros(n, dtype=bool)
        solver_kernels.place_limbs_kernel(
            frames, decoded, near, _writable(user_frames), stack.upper, stack.lower,
            stack.effector, stack.children, stack.pole_targets, stack.user_upper,
            stack.upper_lengths, stack.lower_lengths, frame_rot, frame_org, root, rot,
            hand.fingers, hand.metacarpals, hand.phalanges, hand.tip_targets, *hand.chains,
            FINGERTIP_ON_TARGET ** 2, CONTACT_FAR, av.parents, av.rest_offsets, placed, meta,
            bases, tips, off)
        if hand.fingers and off.any():
            at = BodyPose(pose.topology, placed, av.frame_lengths(f))
            self._tips_kept_out(finger_sides[0], rot, at, allowed, tips, meta, bases,
                                np.flatnonzero(off))

    def _reach_assists(self, stack: _LimbStack, limbs: list[Limb], rot: Array, pose: BodyPose,
                       decoded: Array, near: Array, allowed: Array, frame_rot: Array,
                       frame_org: Array, root: Array) -> None:
        """The reach assists of :meth:`_solve_limbs`, moving the effectors' fitted origins
        ``frame_org`` (F, L, 3) and the arms' roots ``root`` (F, L, 3) in place (their frames
        ``frame_rot`` (F, L, 3, 3)) and turning the clavicles in ``rot`` (F, B, 3, 3)."""
        av = self._avatar
        fitted = frame_org.copy()
        if av.fingers is not None:
            for k, limb in enumerate(limbs):
                if limb.side:
                    frame_org[:, k] = fingertips_reach(av.fingers[limb.side], limb, pose,
                                                       decoded, near, frame_rot[:, k],
                                                       frame_org[:, k])
        arms = stack.arms
        if arms.size:
            hands = [av.fingers[limb.side] if av.fingers is not None and limb.side else None
                     for limb in stack.arm_limbs]
            root[:, arms], frame_org[:, arms] = assist_reach(
                av.lengths, rot, pose, decoded, near, stack.arm_limbs, hands,
                frame_rot[:, arms], root[:, arms], frame_org[:, arms])
            for k in arms:
                if limbs[k].side:
                    frame_org[:, k] = self._hand_kept_out(limbs[k], pose, decoded, allowed,
                                                          frame_org[:, k], fitted[:, k])

    def _solve_fingers(self, rot: Array, placed: BodyPose, decoded: Array, allowed: Array,
                       near: Array, side: str) -> None:
        """The fingers of ``side`` onto their decoded tip targets (``decoded`` (F, P, 3)) from
        their hand as it stands in ``placed`` (whose rotations are ``rot`` (F, B, 3, 3)),
        writing their world rotations into ``rot`` in place; ``allowed`` (F, P) as deep as a
        tip may sink (:func:`_pushed_out`), ``near`` (F, P) how near each of the performer's
        targets is to touching (:func:`_smoothed_nearness`)."""
        fingers = self._avatar.fingers[side]
        meta_rot = rot[:, fingers.metacarpals]
        bases = placed.frames[:, fingers.phalanges[:, 0]][..., :3, 3]
        phal, tips = solve_fingers(fingers.chains, meta_rot, bases,
                                   decoded[:, fingers.tip_targets])
        # A tip target beyond the finger's reach or caps leaves the tip where the straight or
        # capped finger puts it, which can be inside the chest (fingers round a thick upper
        # arm): the tip reached, pushed out as its target was, is aimed at instead. Checked
        # only where it matters: a tip within FINGERTIP_ON_TARGET of its target is as far out
        # as the target already, and one whose performer's tip touches nothing is left be.
        target = decoded[:, fingers.tip_targets]
        miss = np.sum((tips - target) ** 2, axis=-1)
        off = np.flatnonzero(np.any((miss > FINGERTIP_ON_TARGET ** 2)
                                    & (near[:, fingers.tip_targets] < CONTACT_FAR), axis=-1))
        rot[:, fingers.phalanges.reshape(-1)] = phal.reshape(len(phal), -1, 3, 3)
        if off.size:
            self._tips_kept_out(side, rot, placed, allowed, tips, meta_rot, bases, off)

    def _tips_kept_out(self, side: str, rot: Array, placed: BodyPose, allowed: Array,
                       tips: Array, meta_rot: Array, bases: Array, off: NDArray[np.int64]
                       ) -> None:
        """The fingers of ``side`` in frames ``off`` aimed at the tips they reached (``tips``
        (F, 5, 3), from the metacarpals ``meta_rot`` (F, 5, 3, 3) and bases (F, 5, 3) at
        ``placed``) pushed out of the solid elements (:meth:`_solve_fingers`), aimed again
        by what they still sink (:data:`TIP_KEEP_OUT_PASSES`, yaw caps widened by
        :data:`PRESSED_YAW_GIVE`), their world rotations written into ``rot`` (F, B, 3, 3)."""
        fingers = self._avatar.fingers[side]
        idx, sub, solid = self._fingertips[side]
        at = BodyPose(placed.topology, placed.frames[off], placed.lengths[off])
        deep, meta, base = allowed[off][:, idx], meta_rot[off], bases[off]
        chains = self._pressed_chains[side]
        aim = _pushed_out(sub, solid, tips[off], at, deep)
        again, reached = solve_fingers(chains, meta, base, aim)
        # A finger at a cap cannot follow its tip's push out (the pinky at its yaw cap beside
        # the trunk): its yaw caps give way a little (pressed against a body, not by itself),
        # and the aim is carried on by what the reached tip still needs, so that what the caps
        # leave free (flexion, the finger's reach) takes the tip the rest of the way out.
        for _ in range(TIP_KEEP_OUT_PASSES):
            correction = _pushed_out(sub, solid, reached, at, deep) - reached
            if not np.any(correction != 0.0):
                break
            aim = aim + correction
            again, reached = solve_fingers(chains, meta, base, aim)
        rot[off[:, None], fingers.phalanges.reshape(-1)] = again.reshape(len(off), -1, 3, 3)


    def _hand_kept_out(self, limb: Limb, pose: BodyPose, decoded: Array, allowed: Array,
                       origin: Array, fitted: Array) -> Array:
        """The hand's origin (F, 3) moved from where its targets put it (``fitted`` (F, 3)) to
        ``origin`` (F, 3) by the reach assists, carried back out as far as its frame targets
        then sink deeper than ``allowed`` (F, P) into the solid elements at ``pose`` (the
        trunk is the raw pose's throughout): by the largest of their corrections. Giving way
        toward an elbow on the chest would otherwise press the hand into it."""
        moved = origin - fitted
        if not np.any(moved != 0.0):
            return origin  # nothing gave way: the targets were pushed out already
        idx, sub, solid = self._hand_frames[limb.side]
        points = decoded[:, idx] + moved[:, None]
        correction = _pushed_out(sub, solid, points, pose, allowed[:, idx]) - points
        largest = np.argmax(np.sum(correction * correction, axis=-1), axis=-1)
        return origin + np.take_along_axis(correction, largest[:, None, None], axis=1)[:, 0]

# ------------------------------------------------------------------------------ the avatar


@dataclass(frozen=True, eq=False)
class _RawPoseArrays:
    """The raw pose's constants as ``solver_kernels.raw_pose_kernel`` takes them (built
    once): the pelvis's turn from the performer's (3, 3), its rest rotation (3, 3), the
    vertebrae's (N, 3, 3) and lengths (1, N), the clavicles' bones (2, 4) (performer's
    clavicle, its parent, avatar's clavicle, its parent) and the performer's rest rotations
    relative to their parents (B_u, 3, 3)."""

    pelvis_from_user: Array
    pelvis_rest: Array
    spine_rest: Array
    spine_lengths: Array
    clavicles: NDArray[np.int64]
    user_rest_relative: Array


@dataclass(frozen=True, eq=False)
class _LimbStack:
    """L limbs solved together (:meth:`RetargetSolver._solve_limbs`): their bones, targets and
    lengths as arrays over the limb axis (L,), built once per set of limbs. ``frame_targets``
    (L, 3), ``frame_local`` (L, 3, 3); ``arms`` the positions of the arms among them and
    ``arm_limbs`` those limbs."""

    upper: NDArray[np.int64]
    lower: NDArray[np.int64]
    effector: NDArray[np.int64]
    frame_targets: NDArray[np.int64]
    frame_local: Array
    pole_targets: NDArray[np.int64]
    user_upper: NDArray[np.int64]
    upper_lengths: Array
    lower_lengths: Array
    arms: NDArray[np.int64]
    arm_limbs: list[Limb]
    children: NDArray[np.int64]
    """(L, C) each effector's children, -1 padded (the compiled path's)."""
    contact_targets: NDArray[np.int64]
    """The targets whose nearness to a contact can start a reach assist: the hands'
    fingertips and the arms' elbows (the compiled path runs the assists only then)."""

    @classmethod
    def of(cls, av: _AvatarRig, limbs: list[Limb]) -> _LimbStack:
        def ints(values: list[int]) -> NDArray[np.int64]:
            return np.array(values, dtype=np.int64)

        upper = ints([limb.upper for limb in limbs])
        lower = ints([limb.lower for limb in limbs])
        arms = [k for k, limb in enumerate(limbs) if limb.clavicle >= 0]
        width = max(limb.children.size for limb in limbs)
        children = np.full((len(limbs), width), -1, dtype=np.int64)
        for k, limb in enumerate(limbs):
            children[k, :limb.children.size] = limb.children
        contact = [limbs[k].pole_target for k in arms]
        if av.fingers is not None:
            contact += [t for limb in limbs if limb.side
                        for t in av.fingers[limb.side].tip_targets.tolist()]
        return cls(upper, lower, ints([limb.effector for limb in limbs]),
                   ints(np.stack([limb.frame_targets for limb in limbs])),
                   np.ascontiguousarray(np.stack([limb.frame_local for limb in limbs]),
                                        dtype=np.float64),
                   ints([limb.pole_target for limb in limbs]),
                   ints([limb.user_upper for limb in limbs]),
                   np.ascontiguousarray(av.lengths[upper], dtype=np.float64),
                   np.ascontiguousarray(av.lengths[lower], dtype=np.float64), ints(arms),
                   [limbs[k] for k in arms], children, ints(contact))


@dataclass(frozen=True, eq=False)
class _FingerArrays:
    """One hand's fingers as ``solver_kernels.place_limbs_kernel`` takes them: whether there
    are any, the metacarpals (5,), phalanges (5, 3) and tip targets (5,), and the chains'
    arrays (``FingerChains.kernel_arrays``)."""

    fingers: bool
    metacarpals: NDArray[np.int64]
    phalanges: NDArray[np.int64]
    tip_targets: NDArray[np.int64]
    chains: tuple[Array, ...]

    @staticmethod
    def of(hand: HandFingers) -> _FingerArrays:
        return _FingerArrays(True, np.ascontiguousarray(hand.metacarpals, dtype=np.int64),
                             np.ascontiguousarray(hand.phalanges, dtype=np.int64),
                             np.ascontiguousarray(hand.tip_targets, dtype=np.int64),
                             hand.chains.kernel_arrays)

    @staticmethod
    def none() -> _FingerArrays:
        """No fingers: arrays of the kernel's types that it does not read."""
        ints = np.zeros(5, dtype=np.int64)
        return _FingerArrays(False, ints, np.zeros((5, 3), dtype=np.int64), ints,
                             (np.zeros((5, 3, 3, 3)), np.zeros((5, 3)), np.zeros((5, 3, 3)),
                              np.zeros(5), np.zeros((5, 4)), np.zeros((5, 5)), np.zeros(5)))



@dataclass(frozen=True, eq=False)
class _AvatarRig:
    topology: Topology
    bone_count: int
    rest_offsets: Array
    rest_rot: Array
    rest_world: Array
    lengths: Array
    copied: NDArray[np.int64]
    copied_from: NDArray[np.int64]
    user_pelvis: int
    pelvis: int
    pelvis_length: float
    spine: NDArray[np.int64]
    spine_lengths: Array
    limbs: dict[str, tuple[Limb, ...]]
    fingers: dict[str, HandFingers] | None
    clavicles: tuple[tuple[int, int, int, int], ...]
    parents: NDArray[np.int64]
    ancestry: Array
    parents_first: bool
    """Whether every bone's parent comes before it (the compiled forward kinematics walks the
    bones in order)."""
    _frame_lengths: dict[int, Array] = field(default_factory=dict)
    """The bone lengths broadcast to (F, B), per frame count F (a pose's, every step)."""

    @classmethod
    def build(cls, body: BodyModel, ego: EgocentricMap, user_body: BodyModel) -> _AvatarRig:
        topo = body.topology
        user_topology = user_body.topology
        sk = body.skeleton
        user_topo_index = user_topology.bone_index
        parents = np.array(topo.parent_indices)
        rest = sk.rest_frames
        rel = rest.copy()
        rel[1:] = tf.rigid_inverse(rest[parents[1:]]) @ rest[1:]
        spine = np.array([topo.bone_index[n] for n in topo.spine_bone_names], dtype=np.int64)
        copied = [i for i, b in enumerate(topo.bones) if i not in set(spine.tolist())]
        missing = [topo.bones[i].name for i in copied if topo.bones[i].name not in
                   user_topo_index]
        if missing:
            raise ValueError(f"the avatar has bones {missing} that the performer model lacks")
        names = [t.name for t in ego.targets]
        index = topo.bone_index

        def target(name: str) -> int:
            return names.index(name)

        limbs = {}
        for s in SIDES:
            arm_children = np.array([index[finger_bone_name(f, "metacarpal", s)]
                                     for f in FINGERS] if topo.fingers else [], dtype=np.int64)
            hand_len = sk.lengths[index[f"hand_{s}"]]
            foot_len = sk.lengths[index[f"foot_{s}"]]
            hand_targets = [target(f"wrist_{s}"), target(f"hand_end_{s}"),
                            target(f"hand_side_{s}")]
            foot_targets = [target(f"ankle_{s}"), target(f"toe_{s}"), target(f"foot_side_{s}")]

            def local(targets: list[int], length: float) -> Array:
                return np.array([[ego.targets[t].across * length, 0.0,
                                  ego.targets[t].along * length] for t in targets])

            tips = [target(f"{f}_tip_{s}") for f in FINGERS if f"{f}_tip_{s}" in names]
            limbs[s] = (
                Limb(index[f"upperarm_{s}"], index[f"forearm_{s}"], index[f"hand_{s}"],
                      arm_children, np.array(hand_targets), local(hand_targets, hand_len),
                      target(f"elbow_{s}"), user_topo_index[f"upperarm_{s}"],
                      index[f"clavicle_{s}"], np.array(hand_targets + tips), s),
                Limb(index[f"thigh_{s}"], index[f"shin_{s}"], index[f"foot_{s}"],
                      np.zeros(0, dtype=np.int64), np.array(foot_targets),
                      local(foot_targets, foot_len), target(f"knee_{s}"),
                      user_topo_index[f"thigh_{s}"], -1, np.array(foot_targets), ""),
            )
        fingers = None
        if topo.fingers and all(f"{f}_tip_{s}" in names for f in FINGERS for s in SIDES):
            fingers = {}
            for s in SIDES:
                fingers[s] = HandFingers(
                    np.array([index[finger_bone_name(f, "metacarpal", s)] for f in FINGERS]),
                    np.array([[index[finger_bone_name(f, seg, s)] for seg in ("01", "02", "03")]
                              for f in FINGERS]),
                    np.array([target(f"{f}_tip_{s}") for f in FINGERS]),
                    _neutral_finger_chains(finger_chains_of(topo, rest, sk.lengths, s), body,
                                           user_body, s))
        return cls(
            topology=topo, bone_count=len(topo.bones), rest_offsets=rel[:, :3, 3].copy(),
            rest_rot=rel[:, :3, :3].copy(), rest_world=rest[:, :3, :3].copy(),
            lengths=sk.lengths.copy(),
            copied=np.array(copied, dtype=np.int64),
            copied_from=np.array([user_topo_index[topo.bones[i].name] for i in copied],
                                 dtype=np.int64),
            user_pelvis=user_topo_index["pelvis"], pelvis=index["pelvis"],
            pelvis_length=float(sk.lengths[index["pelvis"]]), spine=spine,
            spine_lengths=sk.lengths[spine].copy(), limbs=limbs, fingers=fingers,
            clavicles=tuple(
                (user_topo_index[f"clavicle_{s}"],
                 user_topology.parent_indices[user_topo_index[f"clavicle_{s}"]],
                 index[f"clavicle_{s}"], topo.parent_indices[index[f"clavicle_{s}"]])
                for s in SIDES),
            parents=np.maximum(parents, 0), ancestry=_ancestry(topo.parent_indices),
            parents_first=bool(np.all(parents[1:] < np.arange(1, len(parents)))
                               and (parents[1:] >= 0).all()))

    def forward(self, rot: Array, root: Array) -> BodyPose:
        """World frames (F, B, 4, 4) from world rotations (F, B, 3, 3) and the root's head
        (F, 3): each bone's head at its rest offset in its parent's frame."""
        if solver_kernels.compiled() and self.parents_first:
            frames = np.empty((*rot.shape[:2], 4, 4))
            solver_kernels.forward_kernel(_writable(rot), _writable(root), self.parents,
                                          self.rest_offsets, frames)
            return BodyPose(self.topology, frames, self.frame_lengths(rot.shape[0]))
        # Every bone's head offset in the world at once (its rest offset turned by its
        # parent), then each head as the root plus the offsets along its ancestry: one
        # product with a fixed 0/1 matrix instead of a loop over the tree's depth levels.
        r = rot[:, self.parents]
        off = self.rest_offsets
        world = (r[..., 0] * off[:, 0:1] + r[..., 1] * off[:, 1:2] + r[..., 2] * off[:, 2:3])
        org = root[:, None, :] + self.ancestry @ world
        frames = tf.rigid_from_rotation_translation(rot, org)
        return BodyPose(self.topology, frames, self.frame_lengths(rot.shape[0]))

    def frame_lengths(self, count: int) -> Array:
        """The bone lengths broadcast to (F, B) for ``count`` frames (built once per count)."""
        lengths = self._frame_lengths.get(count)
        if lengths is None:
            lengths = np.broadcast_to(self.lengths, (count, self.bone_count))
            self._frame_lengths[count] = lengths
        return lengths


def _neutral_finger_chains(chains: FingerChains, avatar: BodyModel, user: BodyModel,
                           side: str) -> FingerChains:
    """The avatar's finger chains of one hand with the performer's extended fingers as their
    neutral: each first phalanx rests where the performer's does relative to the hand, and the
    two distal joints rest straight (a rig's rest pose usually curls its fingers).

    Eq. 3 takes the distance of a straight finger to its tip, and the realignment's caps are
    about the extended finger; measured from a rig's curled rest they would allow a curled
    finger less flexion and no straightening (a clap's flat fingers were capped 20 to 30
    degrees short), and a thumb whose rig rest is turned away from the palm would always sit
    at its yaw cap."""
    rest_local = chains.rest_local.copy()
    a_rest = avatar.skeleton.rest_frames[:, :3, :3]
    u_rest = user.skeleton.rest_frames[:, :3, :3]
    a_index, u_index = avatar.topology.bone_index, user.topology.bone_index
    hand = f"hand_{side}"
    for f, finger in enumerate(FINGERS):
        meta, first = (finger_bone_name(finger, seg, side) for seg in ("metacarpal", "01"))
        in_hand = u_rest[u_index[hand]].T @ u_rest[u_index[first]]
        rest_local[f, 0] = a_rest[a_index[meta]].T @ a_rest[a_index[hand]] @ in_hand
    # straighten the distal joints: undo each one's rest flexion about its parent's +X
    z = rest_local[:, 1:, :, 2]
    flexion = np.arctan2(-z[..., 1], z[..., 2])
    rest_local[:, 1:] = rotation_about(np.array([1.0, 0.0, 0.0]), -flexion) @ rest_local[:, 1:]
    turn = np.where([f == "thumb" for f in FINGERS], THUMB_TURN, 0.0) * chains.yaw_sign
    measure = rest_local[:, 0] @ rotation_about(np.array([0.0, 0.0, 1.0]), turn)
    return FingerChains(rest_local, chains.lengths, measure, chains.yaw_sign, chains.limits)


# -------------------------------------------------------------------------------- helpers


def _ancestry(parents: tuple[int, ...]) -> Array:
    """(B, B) 0/1: entry (b, a) is 1 where bone a is b itself or an ancestor of b below the
    root (the root's own offset is its head, so it is left out)."""
    b = len(parents)
    out = np.zeros((b, b))
    for bone in range(b):
        a = bone
        while a > 0:
            out[bone, a] = 1.0
            a = parents[a]
    return out


@dataclass(frozen=True, eq=False)
class _SolidElements:
    """The elements of a map that a target's penetration is measured against (E' of them).
    For the performer, every element, whose closest points the encoding takes anyway; for the
    destination, the capsules, the spheres and the floor, in element order, so that
    :func:`_pushed_out` queries no triangle: no jaw, palm or sole face ever counts, and the
    torso's faces count only for a target inside the closed torso, whose closest points on
    them the shell takes itself (most targets, most of the time, are nowhere near the trunk).
    ``triangles`` (T',) the triangles queried (None: every one); ``kinds`` (E',), ``active``
    (P, E') the map's arrays for those elements; ``torso`` (E',) which of them are the torso's
    faces; ``torso_active`` (P,) the targets that may touch a torso face; ``shell`` the torso
    closed over its open loops, of the body the closest points are taken on."""

    triangles: IntArray | None
    kinds: IntArray
    active: NDArray[np.bool_]
    torso: NDArray[np.bool_]
    torso_active: NDArray[np.bool_]
    shell: ClosedShell | None

    @cached_property
    def touching(self) -> NDArray[np.bool_]:
        """(P, E') the capsules, spheres and floor each target may touch (the torso's faces
        count through the closed shell)."""
        k = self.kinds
        return self.active & ((k == KIND_CAPSULE) | (k == KIND_SPHERE) | (k == KIND_FLOOR))

    @cached_property
    def torso_queried(self) -> bool:
        return bool(self.torso.any())

    @cached_property
    def kernel_arrays(self) -> tuple:
        """These elements as ``solver_kernels.penetration_kernel`` takes them (built once):
        ``touching`` (P, E'), whether there is a shell, its closed triangles (T + K, 3) as
        indices into the posed triangles' flattened vertices, its faces (T,) among the
        triangles, their positions (T,) among the E' elements where they are queried (else
        none), and ``torso_active`` (P,)."""
        none = np.zeros(0, dtype=np.int64)
        if self.shell is None:
            return (self.touching, False, np.zeros((0, 3), dtype=np.int64), none, none,
                    np.ascontiguousarray(self.torso_active))
        shell = self.shell
        flat = shell.corners[shell.triangles]  # (T + K, 3) into the faces' 3 T vertices
        closed = 3 * shell.faces[flat // 3] + flat % 3
        columns = np.flatnonzero(self.torso) if self.torso_queried else none
        return (np.ascontiguousarray(self.touching), True, closed.astype(np.int64),
                shell.faces.astype(np.int64), columns.astype(np.int64),
                np.ascontiguousarray(self.torso_active))

    @cached_property
    def torso_everywhere(self) -> bool:
        return bool(self.torso_active.all())

    @classmethod
    def of(cls, ego: EgocentricMap, source: bool = False) -> _SolidElements:
        """The destination's solid elements, or with ``source`` the performer's, whose
        closest points the encoding takes on every element."""
        torso = ego.torso_faces
        torso_active = ego.active[:, torso].any(axis=-1)
        if source:
            return cls(None, ego.kinds, ego.active, torso, torso_active,
                       ego.source_elements.torso_shell)
        c, s, _ = ego.destination_elements.counts
        keep = np.concatenate([np.arange(c + s), [len(ego.names) - 1]])
        return cls(np.zeros(0, dtype=np.int64), ego.kinds[keep], ego.active[:, keep],
                   torso[keep], torso_active, ego.destination_elements.torso_shell)


def _penetration(solid: _SolidElements, posed: PosedSurface, points: Array,
                 res: ClosestPoints) -> tuple[Array, Array]:
    """Deepest penetration (F, P) of targets ``points`` (F, P, 3) into the solid elements they
    may touch at ``posed``, and the surface point (F, P, 3) it is measured to, from their
    closest points ``res`` on ``solid``'s elements (E' of them): capsules, the skull sphere,
    the floor, and the torso closed over its open loops (the depth of a target inside it is
    the distance to the nearest point of the closed surface, a cap's included)."""
    if solver_kernels.surface_compiled() and (arrays := posed.compiled_arrays) is not None \
            and points.ndim == 3 and res.distances.shape[:-1] == points.shape[:-1]:
        amount, surface = np.empty(points.shape[:-1]), np.empty(points.shape)
        touching, has_shell, closed, faces, columns, torso_active = solid.kernel_arrays
        solver_kernels.penetration_kernel(
            _writable(res.distances), _writable(res.points), touching, _writable(points),
            has_shell, arrays.triangles, closed, faces, columns, torso_active, amount, surface)
        return amount, surface
    depth = np.where(solid.touching, np.maximum(-res.distances, 0.0), 0.0)
    deepest = np.argmax(depth, axis=-1)
    amount = np.maximum.reduce(depth, axis=-1)  # the depth at ``deepest``
    # each target's point at ``deepest``, by one gather from the (F P E, 3) points
    elements = res.points.shape[-2]
    rows = np.arange(0, deepest.size * elements, elements) + deepest.reshape(-1)
    surface = res.points.reshape(-1, 3)[rows].reshape(*deepest.shape, 3)
    if solid.shell is not None:
        if solid.torso_queried:
            torso = solid.torso
            inside, nearest = solid.shell.penetration(posed, points, res.distances[..., torso],
                                                      res.points[..., torso, :])
        else:
            inside, nearest = solid.shell.penetration(posed, points)
        if not solid.torso_everywhere:
            inside = np.where(solid.torso_active, inside, 0.0)
        deeper = inside > amount
        if deeper.any():
            amount = np.where(deeper, inside, amount)
            surface = np.where(deeper[..., None], nearest, surface)
    return amount, surface


def _pushed_out(ego: EgocentricMap, solid: _SolidElements, points: Array, pose: BodyPose,
                allowed: Array, posed: PosedSurface | None = None) -> Array:
    """Decoded targets (F, P, 3) moved toward the surface of the destination's solid element
    they sink deepest into at ``pose``, so that they sink no deeper than ``allowed`` (F, P)
    (the performer's own target did). Eq. 1's blend of offsets can land a touching target
    inside a curved surface that the performer's crude elements do not match (a belly much
    rounder than the performer's). ``posed``: the destination's elements at ``pose`` where
    the caller has them (the decoding's)."""
    if posed is None:
        posed = ego.destination_elements.at_pose(pose)
    if solver_kernels.surface_compiled() and solid.triangles is not None \
            and solid.triangles.size == 0 and (arrays := posed.compiled_arrays) is not None \
            and points.ndim == 3 and arrays.triangles.shape[0] == points.shape[0]:
        out = np.empty(points.shape)
        touching, has_shell, closed, faces, _, torso_active = solid.kernel_arrays
        solver_kernels.pushed_out_kernel(_writable(points), _writable(allowed),
                                         *arrays.elements(), touching, has_shell, closed, faces,
                                         torso_active, out)
        return out
    res = posed.closest(points, solid.triangles, full=False)  # depths and points only
    amount, surface = _penetration(solid, posed, points, res)
    excess = amount - allowed
    share = np.where(excess > 0, excess / np.where(amount > 0, amount, 1.0), 0.0)
    return points + share[..., None] * (surface - points)


def _source_nearness(touchable: NDArray[np.bool_], distances: Array) -> Array:
    """How near (F, P) each of the performer's targets is to the nearest element it may touch,
    metres, from their signed ``distances`` (F, P, E) to the performer's elements;
    ``touchable`` (P, E) the elements each may touch (its own limb and the floor left out)."""
    return np.minimum.reduce(np.where(touchable, np.abs(distances), np.inf), axis=-1)


NEARNESS_SMOOTHING = 0.03
"""Seconds: the time constant of the exponential filter the performer's nearness goes through
before it weighs the reach assists (:func:`_smoothed_nearness`). Longer steadies the shoulder
further (0.05 s: its jitter p95 in the heavy body's shoulder and arms-crossed holds 12 mm
rather than 13) but lags the assist behind the elbow reaching its contact (the tall body's
elbow contact gap p95 26 mm rather than 24)."""

NEARNESS_FAR = 1.0
"""Metres: nearness is capped here before filtering (no target without an element it may
touch, inf, or a held non-finite one reaches the filter's sums; every weight is 0 far sooner)."""


def _nearness(touchable: NDArray[np.bool_], distances: Array, times: Array,
              state: _LiveState) -> Array:
    """:func:`_source_nearness` through :func:`_smoothed_nearness` (F, P), from the signed
    ``distances`` (F, P, E) at ``times`` (F,), continuing from ``state`` (updated in place);
    one compiled call per block of frames where ``solver_kernels`` serve."""
    if not (solver_kernels.compiled() and distances.ndim == 3 and len(times)):
        return _smoothed_nearness(_source_nearness(touchable, distances), times, state)
    out = np.empty(distances.shape[:2])
    for start in range(0, len(times), DEFAULT_CHUNK):
        rows = slice(start, start + DEFAULT_CHUNK)
        block = out[rows]
        previous = state.near is not None
        solver_kernels.nearness_kernel(
            _writable(distances[rows]), touchable, _writable(times[rows]), previous,
            state.near if previous else block[0], state.near_time, NEARNESS_SMOOTHING,
            NEARNESS_FAR, block)
        state.near = block[-1].copy()
        state.near_time = float(times[rows][-1])
    return out


def _smoothed_nearness(near: Array, times: Array, state: _LiveState) -> Array:
    """``near`` (F, P) through a one-pole exponential filter over the frames' ``times`` (F,),
    time constant :data:`NEARNESS_SMOOTHING`, continuing from ``state`` (updated in place):
    y_t = a_t y_(t-1) + (1 - a_t) x_t with a_t = exp(-dt_t / tau).

    The nearness of a target gliding along the torso's faces flickers by a centimetre from one
    frame to the next (the nearest face changes), and the elbow's contact weight, which turns
    the clavicle by up to 30 degrees, flickered with it: the shoulder shook by up to 6 cm a
    frame entering and leaving a hold (its jitter p95 over the heavy body's shoulder and
    arms-crossed holds 21 mm, 13 mm filtered, 8 mm without the assist). Each block of at most
    :data:`DEFAULT_CHUNK` frames is one product with the matrix of the recurrence's weights,
    so a batch of frames and frames one at a time give the same values."""
    x = np.where(np.isfinite(near), np.minimum(near, NEARNESS_FAR), NEARNESS_FAR)
    if len(times) <= DEFAULT_CHUNK:
        return _filtered_block(x, times, state)
    return np.concatenate([_filtered_block(x[k:k + DEFAULT_CHUNK], times[k:k + DEFAULT_CHUNK],
                                           state) for k in range(0, len(times), DEFAULT_CHUNK)])


def _filtered_block(x: Array, times: Array, state: _LiveState) -> Array:
    """:func:`_smoothed_nearness` of one block of frames ``x`` (F, P) at ``times`` (F,)."""
    if len(times) == 0:
        return x
    previous = np.concatenate([[state.near_time], times[:-1]])
    decay = np.maximum(times - previous, 0.0) / NEARNESS_SMOOTHING  # -log a_t
    gain = 1.0 - np.exp(-decay)
    if state.near is None:
        gain[0] = 1.0  # the first frame starts the filter at its own value
    since = np.cumsum(np.concatenate([[0.0], decay[1:]]))  # -log of a_1 ... a_t
    lower = np.tril(np.exp(-np.maximum(since[:, None] - since[None, :], 0.0)))
    y = (lower * gain[None, :]) @ x
    if state.near is not None:
        y += np.exp(-(decay[0] + since))[:, None] * state.near[None, :]
    state.near = y[-1].copy()
    state.near_time = float(times[-1])
    return y


def _joined(parts: list[AvatarFrames], bone_names: tuple[str, ...]) -> AvatarFrames:
    """The chunks of one solve as one (no frames when there are none)."""
    if not parts:
        b = len(bone_names)
        return AvatarFrames(bone_names, np.zeros(0), np.zeros((0, b, 4)), np.zeros((0, 3)),
                            np.zeros(0, dtype=bool))
    return AvatarFrames(bone_names, np.concatenate([p.times for p in parts]),
                        np.concatenate([p.local_quats for p in parts]),
                        np.concatenate([p.root for p in parts]),
                        np.concatenate([p.held for p in parts]))


def _writable(x: Array) -> Array:
    """``x`` as the compiled kernels take it: float64, C-contiguous and writable (a copy only
    where it is not already)."""
    if x.dtype == np.float64 and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C")


def _slice(data: TrackerArrays, start: int, stop: int) -> TrackerArrays:
    return TrackerArrays(data.times[start:stop], data.poses[start:stop],
                         data.pose_valid[start:stop], data.markers[start:stop],
                         data.marker_valid[start:stop], data.curls[start:stop])


def _hold_non_finite(quats: Array, root: Array, state: _LiveState, times: Array
                     ) -> NDArray[np.bool_]:
    """Replace frames with any non-finite value by the last good frame (in place); returns
    which frames were replaced."""
    if len(quats) and np.isfinite(quats).all() and np.isfinite(root).all():
        # every frame good (the common case, in two checks)
        state.last_quats = quats[-1].copy()
        state.last_root = root[-1].copy()
        return np.zeros(len(quats), dtype=bool)
    bad = ~(np.all(np.isfinite(quats), axis=(-2, -1)) & np.all(np.isfinite(root), axis=-1))
    if not bad.any():
        if len(bad):
            state.last_quats = quats[-1].copy()
            state.last_root = root[-1].copy()
        return bad
    for k in range(len(bad)):
        if bad[k]:
            if not state.warned_nan:
                log.warning("the retargeted pose at t=%.3f s is not finite; holding the last "
                            "good pose", times[k])
                state.warned_nan = True
            if state.last_quats is None:
                quats[k] = np.array([1.0, 0.0, 0.0, 0.0])
                root[k] = 0.0
            else:
                quats[k] = state.last_quats
                root[k] = state.last_root
        else:
            state.last_quats = quats[k].copy()
            state.last_root = root[k].copy()
    return bad


# ------------------------------------------------------------------------------ file job


def solve_take_files(user_path: str, avatar_path: str, take_path: str, out_path: str,
                     report_path: str | None = None,
                     progress: Callable[[int, int], None] | None = None) -> dict:
    """Retarget a take file onto an avatar and write the poses (``.npz``: ``bone_names``,
    ``rig_bones`` (the avatar rig's bone for each canonical bone, "" when unmapped),
    ``times``, ``local_quats`` (F, B, 4) (w, x, y, z), ``root`` (F, 3), ``held`` (F,)) and,
    with ``report_path``, the quality report (JSON). Returns the report document (with
    ``frames_per_s``, the solve's throughput without the report's own work)."""
    from ..formats.profiles import load_avatar_profile, load_user_profile
    from ..formats.take import read_take
    from .metrics import quality_report

    user = load_user_profile(user_path)
    avatar = load_avatar_profile(avatar_path)
    take = read_take(take_path)
    for problem in take.problems:
        log.warning("%s: %s", take_path, problem)
    solver = RetargetSolver(user, avatar)
    t0 = time.perf_counter()
    frames, details = solver.solve_with_detail(take, progress, detail=report_path is not None)
    elapsed = time.perf_counter() - t0
    fps = len(frames.times) / elapsed if elapsed > 0 else float("inf")
    write_poses(out_path, frames, avatar)
    doc: dict = {"frames": len(frames.times), "frames_per_s": fps,
                 "held_frames": int(frames.held.sum())}
    if report_path is not None:
        doc = quality_report(solver.ego, details).to_json(fps)
        doc["held_frames"] = int(frames.held.sum())
        doc["user"] = user.name
        doc["avatar"] = avatar.name
        write_json(report_path, doc)
    return doc


def write_poses(out_path: str, frames: AvatarFrames, avatar: AvatarProfile) -> None:
    """The poses as ``solve`` writes them (``.npz``: ``bone_names``, ``rig_bones`` (the avatar
    rig's bone for each canonical bone, "" when unmapped), ``times``, ``local_quats``
    (F, B, 4) (w, x, y, z), ``root`` (F, 3), ``held`` (F,)), replacing the file atomically."""
    from ..formats.files import atomic_output

    rig_bones = np.array([avatar.rig.bone_map.get(b, "") for b in frames.bone_names])
    with atomic_output(out_path) as f:  # a unique temporary file, synced, renamed over
        np.savez(f, bone_names=np.array(frames.bone_names), rig_bones=rig_bones,
                 times=frames.times, local_quats=frames.local_quats, root=frames.root,
                 held=frames.held)


def write_json(path: str, doc: dict) -> None:
    """A report document written to ``path`` atomically."""
    import json

    from ..formats.files import write_text_atomically

    write_text_atomically(path, json.dumps(doc, indent=1))
