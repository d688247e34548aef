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
   where the avatar profile has its skin, each hand is carried out of it with its fingertip
   targets and a forearm sinking into it swings its elbow out (``skin_solid``);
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
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..formats.frame import TrackerFrame
from ..formats.profiles import AvatarProfile, UserProfile
from ..formats.take import Take
from ..kernels import solver as solver_kernels
from ..kernels.arrays import writable
from ..model.body_model import BodyModel
from ..model.humanoid import FINGERS, SIDES, finger_bone_name
from ..model.pose import BodyPose, local_from_world
from ..model.surface import KIND_FLOOR
from .arm_contacts import (
    CONTACT_FAR,
    CONTACT_NEAR,
    FingersUnderElbow,
    Limb,
    other_arm_share,
)
from .avatar_rig import AvatarRig, LimbStack, RawPoseArrays
from .egocentric import EgocentricMap, Encoding, decode, encode_posed
from .limb_stages import LimbStages
from .live_state import DEFAULT_CHUNK, LiveState, hold_non_finite, slice_arrays
from .metrics import SolveDetail
from .nearness import nearness
from .reconstruction import TrackerArrays, UserPose, UserRig, reconstruct
from .skin_solid import SkinSolid, SkinTrack
from .solid import SolidElements, penetration, pushed_out
from .source_pose import source_trunk, user_pose_of
from .targets import limb_of_bone
from .tip_contacts import TipsOnFingers

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

SKIN_GIVE = 0.003
"""Metres: the deepest a decoded target may sink into an avatar element it touches (skin
gives a few millimetres under a fingertip), however deep the performer's own target sank."""


DEFAULT_SWEEPS = 1
"""Gauss-Seidel sweeps over the arms (see ``RetargetSolver._ik``). More sweeps were measured
to oscillate between two touching arms rather than settle, so one is the default."""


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


class RetargetSolver(LimbStages):
    """Retargets one performer (``user``) onto one avatar (``avatar``, an AvatarProfile or a
    bare BodyModel with its standing ``avatar_sacrum_height``). With ``skin=True``, where the
    avatar profile has its skin, the hands and forearms are also kept out of it
    (:mod:`.skin_solid`), going on from
    the frame before (:class:`.skin_solid.SkinTrack`). It is opt-in: on the four MPFB avatars
    it brings the hands on the hips from 61-102 mm deep to 2-6 mm and the skin penetration
    p95 from 50-79 mm to 27-45, its jitter p95 within 0.5 mm of the solver's without it; by
    default the solver keeps to the surface elements."""

    def __init__(self, user: UserProfile, avatar: AvatarProfile | BodyModel,
                 avatar_sacrum_height: float | None = None, chunk: int = DEFAULT_CHUNK,
                 sweeps: int = DEFAULT_SWEEPS, skin: bool = False) -> None:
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
        self._avatar = AvatarRig.build(body, self.ego, user.body)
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
            self._hand_frames[s] = (idx, sub, SolidElements.of(sub))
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
            self._tips_decoded = (first, sub, SolidElements.of(sub))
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
                self._fingertips[s] = (idx, sub, SolidElements.of(sub))
        self._touchable = self.ego.active & (self.ego.kinds != KIND_FLOOR)
        # fingertips on the other hand's fingers are decoded on what they touch
        self._tips_on_fingers = (TipsOnFingers.of(
            self.ego, topo, {s: self._avatar.fingers[s].tip_targets for s in SIDES},
            {s: self._avatar.limbs[s][0].frame_targets for s in SIDES})
            if self._avatar.fingers is not None else None)
        if self._again is not None:
            # (5, E) the trunk's, head's and legs' elements the first hand's fingertips touch
            tips = self._again[0]
            self._tips_settled = self._fingertips[SIDES[0]][1].active & self._touchable[tips]
            in_a_row = bool(np.all(np.diff(tips) == 1))
            self._first_tips_span = slice(int(tips[0]), int(tips[-1]) + 1) if in_a_row \
                else tips
        self._solid_full = SolidElements.of(self.ego, source=True)
        self._solid = SolidElements.of(self.ego)
        self._arm_solid = {s: SolidElements.of(sub) for s, (_, sub) in
                           self._arm_targets.items()}
        self._live = LiveState()
        self._limb_stacks: dict[tuple[Limb, ...], LimbStack] = {}
        # The avatar's skin as a solid the hands and forearms are kept out of (``skin=True``
        # and an avatar profile with its skin; else the elements alone).
        self._skin_solid = (SkinSolid.of(avatar.skin, body.topology, body.skeleton.rest_frames)
                            if skin and isinstance(avatar, AvatarProfile)
                            and avatar.skin is not None else None)
        # how far the performer's elbow joint lies inside its skin (its forearm's radius
        # there): a performer's elbow touches where its target is that much nearer
        capsules = {c.bone: c.radius_head for c in user.body.capsules}
        self._elbow_depth = {s: float(capsules.get(f"forearm_{s}", 0.0)) for s in SIDES}

    # ------------------------------------------------------------------------------ API

    @property
    def bone_names(self) -> tuple[str, ...]:
        return self.avatar_body.topology.bone_names

    @property
    def skin_kept_out(self) -> bool:
        """Whether the hands and forearms are kept out of the avatar's skin (``skin=True``,
        an avatar profile with its skin, a rig four-bone skinning follows)."""
        return self._skin_solid is not None

    def reset(self) -> None:
        """Forget held trackers and poses (a new take or a new live session)."""
        self._live = LiveState()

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
        state = LiveState()
        parts: list[AvatarFrames] = []
        details: list[SolveDetail] = []
        total = len(data)
        for start in range(0, total, self.chunk):
            piece = slice_arrays(data, start, min(total, start + self.chunk))
            out = self._solve_arrays(piece, state, details if detail else None)
            parts.append(out)
            if progress is not None:
                progress(start + len(piece), total)
        state.hold.events.flush()  # the take's folded tracking events, counted
        return _joined(parts, self.bone_names), details

    def solve_poses(self, pose: BodyPose, times: Array,
                    progress: Callable[[int, int], None] | None = None,
                    detail: bool = False) -> tuple[AvatarFrames, list[SolveDetail]]:
        """The avatar's poses for F source poses known whole (``pose``: a mocap clip's bone
        frames on the source body, no trackers, no reconstruction) at ``times`` (F,), in
        chunks like :meth:`solve`; with ``detail`` also the per-chunk :class:`SolveDetail`.
        The source's trunk is found for the whole clip at once and each chunk's source pose
        made as it is solved (:mod:`.source_pose`): the same poses as
        ``user_pose_of(pose)`` solved chunk by chunk, without copying the clip whole."""
        total = len(times)
        if pose.frames.ndim != 4 or pose.frames.shape[0] != total:
            raise ValueError(f"expected the source's bone frames (F, B, 4, 4) at F times, got "
                             f"frames of shape {pose.frames.shape} and {total} times")
        trunk = source_trunk(self.rig, pose)
        state = LiveState()
        parts: list[AvatarFrames] = []
        details: list[SolveDetail] = []
        for start in range(0, total, self.chunk):
            stop = min(total, start + self.chunk)
            piece = trunk.user_pose(pose, slice(start, stop))
            parts.append(self._solve_user(piece, times[start:stop], state,
                                          details if detail else None))
            if progress is not None:
                progress(stop, total)
        return _joined(parts, self.bone_names), details

    def user_pose_of(self, pose: BodyPose) -> UserPose:
        """A source pose known whole (F frames of the source body's bone frames) as the
        solver's source, all F frames at once (:func:`.source_pose.user_pose_of`;
        :meth:`solve_poses` makes it a chunk at a time)."""
        return user_pose_of(self.rig, pose)

    # -------------------------------------------------------------------------- the work

    def _solve_arrays(self, data: TrackerArrays, state: LiveState,
                      details: list[SolveDetail] | None = None) -> AvatarFrames:
        return self._solve_user(reconstruct(self.rig, data, state.hold), data.times, state,
                                details)

    def _solve_user(self, user: UserPose, times: Array, state: LiveState,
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
        tips = self._tips_on_fingers
        touching = tips.touching(user_res.distances) if tips is not None else None
        if touching is not None:
            encoding = tips.encoding(encoding, touching)
        # How deep the performer's own targets sink into its solid elements: tracking and
        # calibration error (a fingertip 10 to 30 mm inside the other arm), which the avatar
        # reproduces only as far as skin gives under a touch.
        source_depth, _ = penetration(self._solid_full, posed, user_targets, user_res)
        near = nearness(self._touchable, user_res.distances, times, state)
        if touching is not None:
            near = tips.nearness(near, touching)
        raw = self._raw_pose(user)
        # the skin keep-out goes on from the frame before (its hands' carry, its elbows' swing)
        track = SkinTrack(times, state.skin) if self._skin_solid is not None else None
        avatar, decoded = self._ik(user_pose.frames, raw, encoding,
                                   np.minimum(source_depth, SKIN_GIVE), near,
                                   self._fingertips_again(user_res.distances),
                                   user_res.distances, track)
        if track is not None:
            state.skin = track.state()
        quats, root = local_from_world(self.avatar_body.skeleton, avatar)
        held = hold_non_finite(quats, root, state, times)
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
        root, frames = np.empty((f, 3)), np.empty((f, av.bone_count, 4, 4))
        k = self._raw_arrays
        solver_kernels.raw_pose_kernel(
            writable(u.frames), av.copied, av.copied_from, av.user_pelvis, av.pelvis,
            k.pelvis_from_user, self.scale, k.pelvis_rest, av.pelvis_length, av.spine,
            k.spine_rest, k.spine_lengths, writable(user.spine_bend), k.clavicles,
            k.user_rest_relative, av.rest_rot, av.parents, av.rest_offsets, rot, root, frames)
        return BodyPose(av.topology, frames, av.frame_lengths(f))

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
    def _raw_arrays(self) -> RawPoseArrays:
        av = self._avatar
        return RawPoseArrays(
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
        if distances.ndim != 3:
            raise ValueError(f"expected signed distances (F, P, E), got an array of shape "
                             f"{distances.shape}")
        tips = self._again[0]
        touch, held, under = (np.empty((distances.shape[0], tips.size)) for _ in range(3))
        solver_kernels.fingertips_again_kernel(
            writable(distances), *self._again_arrays, CONTACT_FAR, CONTACT_FAR - CONTACT_NEAR,
            touch, held, under)
        return FingersUnderElbow(touch, held, under)

    def _ik(self, user_frames: Array, raw: BodyPose, encoding: Encoding,
            allowed: Array, near: Array, again: FingersUnderElbow | None = None,
            distances: Array | None = None, track: SkinTrack | None = None
            ) -> tuple[BodyPose, Array]:
        """The avatar's final pose and the decoded targets (F, P, 3); ``allowed`` (F, P) how
        deep each decoded target may sink into the avatar (as deep as the performer's did);
        ``near`` (F, P) how near each of the performer's targets is to touching
        (:func:`nearness.nearness`); ``again`` how far the first-solved hand's fingertips are
        decoded again once the other arm is placed (:meth:`_fingertips_again`); ``distances``
        (F, P, E) the performer's signed distances of every target to every element (None:
        the first hand's fingertips are kept out of the raw pose's other arm wholly,
        :meth:`_first_tips_kept_out`); ``track`` the skin keep-out's state from frame to
        frame (:class:`.skin_solid.SkinTrack`).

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
        decoded = pushed_out(self.ego, self._solid, unpushed, raw, allowed, posed)
        if distances is not None:
            self._first_tips_kept_out(decoded, unpushed, raw, allowed, distances)
        # The first sweep's left arm is solved from targets decoded on the raw pose, as the legs
        # are, and no leg bone is an ancestor of an arm bone: the three limbs go in one stacked
        # call, exactly as they would one after the other.
        self._solve_limbs(rot, raw, decoded, near, allowed, user_frames,
                          [av.limbs["l"][1], av.limbs["r"][1], av.limbs[SIDES[0]][0]],
                          [SIDES[0]], track, distances)
        pose = raw
        for sweep in range(self.sweeps):
            for s in SIDES:
                if sweep == 0 and s == SIDES[0]:
                    continue
                pose = av.forward(rot, root)
                idx, sub = self._arm_targets[s]
                posed = sub.destination_elements.at_pose(pose)
                decoded[:, idx] = pushed_out(
                    sub, self._arm_solid[s], decode(sub, encoding, pose, posed, rows=idx), pose,
                    allowed[:, idx], posed)
                self._solve_limbs(rot, pose, decoded, near, allowed, user_frames,
                                  [av.limbs[s][0]], [s], track, distances)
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
        redecoded = pushed_out(sub, solid,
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
        settled = pushed_out(sub, solid, unpushed[rows][:, tips], at, allowed[rows][:, tips])
        near = np.abs(distances[rows][:, tips])  # (R, 5, E)
        to_other = (np.min(near[..., other_arm], axis=-1) if other_arm.size
                    else np.full(near.shape[:-1], np.inf))
        to_settled = np.min(np.where(self._tips_settled, near, np.inf), axis=-1)
        share = other_arm_share(to_other, to_settled)[..., None]
        pushed = decoded[rows[:, None], tips]
        decoded[rows[:, None], tips] = settled + share * (pushed - settled)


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
