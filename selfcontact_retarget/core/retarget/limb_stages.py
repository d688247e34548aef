"""The limb and finger stages of the avatar IK (DESIGN section 2, step 5), as the methods
:class:`solver.RetargetSolver` takes from :class:`LimbStages`: two-bone IK and effector frames
of stacked limbs with their reach assists, then the fingers by Eq. 3 and realignment, fingertips
and hands kept out of the solid elements. They read the arrays the solver builds once."""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..kernels import solver as solver_kernels
from ..kernels.arrays import writable
from ..model.humanoid import SIDES
from ..model.pose import BodyPose
from ..model.skin_regions import bone_regions, region_limbs
from .arm_contacts import CONTACT_FAR, Limb, assist_reach, fingertips_reach
from .avatar_rig import AvatarRig, FingerArrays, LimbStack
from .egocentric import EgocentricMap
from .ik import FingerChains, solve_fingers
from .skin_solid import (
    FARTHEST_HAND_MOVE,
    HELD_HAND_MOVE,
    SKIN_SINK,
    PosedSolid,
    SkinSolid,
    SkinTrack,
)
from .solid import SolidElements, pushed_out

Array = NDArray[np.float64]


FINGERTIP_ON_TARGET = 0.001
"""Metres: a fingertip this near its (pushed-out) target needs no check of its own
penetration (:meth:`RetargetSolver._solve_fingers`)."""

TIP_KEEP_OUT_PASSES = 3
"""How many times a fingertip kept out of the solid elements is aimed again by what it still
sinks (:meth:`RetargetSolver._tips_kept_out`): a capped finger's tip comes out by the part of
each push its free joints can follow."""

ELBOW_LYING = 0.02
"""Metres: a performer's elbow whose joint lies this much nearer an element than its own
forearm's radius has its forearm along (in) that element rather than touching it at a point
(a hand on the opposite shoulder, the forearm across the chest: its joint 30 to 37 mm inside
its skin; an elbow on the knee: within 12 mm of its skin). Such an elbow swings to lie on the
skin it touches (:meth:`LimbStages._forearms_out_of_skin`); one that touches at a point stays
where it is (swung, the elbow left the knee: its gap p95 27 to 37 mm on two avatars)."""

PRESSED_YAW_GIVE = np.radians(15.0)
"""Radians a finger's yaw caps give way by when a solid element pushes its tip out
(:meth:`RetargetSolver._tips_kept_out`): a fingertip pressed sideways against a body spreads
past what the finger reaches by itself (its passive abduction), rather than sinking in."""


class LimbStages:
    """The limb and finger stages of :class:`solver.RetargetSolver` (its ``_avatar``,
    ``_limb_stacks``, ``_hand_frames`` and ``_fingertips``, built in its ``__init__``)."""

    _avatar: AvatarRig
    _limb_stacks: dict[tuple[Limb, ...], LimbStack]
    _hand_frames: dict[str, tuple[NDArray[np.int64], EgocentricMap, SolidElements]]
    _fingertips: dict[str, tuple[NDArray[np.int64], EgocentricMap, SolidElements]]
    _skin_solid: SkinSolid | None
    _elbow_depth: dict[str, float]
    _touchable: NDArray[np.bool_]
    ego: EgocentricMap

    @cached_property
    def _bone_limbs(self) -> NDArray[np.int64]:
        """The limb (B + 1,) of each avatar bone, as the skin region that stands for it
        (``skin_regions.bone_regions``, ``skin_regions.region_limbs``)."""
        return region_limbs()[bone_regions(self._avatar.topology)]

    @cached_property
    def _pressed_chains(self) -> dict[str, FingerChains]:
        """Each hand's finger chains with their yaw caps widened by :data:`PRESSED_YAW_GIVE`,
        for tips pushed out of a solid element (built once)."""
        give = np.array([-PRESSED_YAW_GIVE, PRESSED_YAW_GIVE, 0.0, 0.0])
        fingers = self._avatar.fingers or {}
        return {s: dataclasses.replace(hand.chains, limits=hand.chains.limits + give)
                for s, hand in fingers.items()}

    @cached_property
    def _hand_arrays(self) -> dict[str, FingerArrays]:
        """Each hand's fingers as the compiled limb kernel takes them (built once)."""
        fingers = self._avatar.fingers or {}
        return {s: FingerArrays.of(hand) for s, hand in fingers.items()}

    def _solve_limbs(self, rot: Array, pose: BodyPose, decoded: Array, near: Array,
                     allowed: Array, user_frames: Array, limbs: list[Limb],
                     finger_sides: list[str], track: SkinTrack | None = None,
                     distances: Array | None = None) -> None:
        """Two-bone IK and effector frames of ``limbs``, then the fingers of ``finger_sides``,
        writing world rotations into ``rot`` (F, B, 3, 3) in place. ``near`` (F, P) how near
        each of the performer's targets is to an element it may touch
        (:func:`nearness.nearness`): an arm whose elbow touches is helped to reach
        (:func:`arm_contacts.assist_reach`), a hand whose fingertip touches gives way to it
        (:func:`arm_contacts.fingertips_reach`); a hand so moved is kept out of the solid
        elements as its targets are (``allowed`` (F, P), :func:`pushed_out`); ``track`` the
        skin keep-out's state from frame to frame (:class:`.skin_solid.SkinTrack`; None: each
        frame afresh); ``distances`` (F, P, E) the performer's signed distances of every
        target to every element, for what its elbows touch (:meth:`_elbow_touches`; None:
        nothing)."""
        av = self._avatar
        # every limb at once, stacked on a limb axis L (the limbs share no bone)
        stack = self._limb_stacks.get(tuple(limbs))
        if stack is None:
            stack = self._limb_stacks[tuple(limbs)] = LimbStack.of(av, limbs)
        if av.fingers is not None and len(finger_sides) != 1:
            raise ValueError(f"expected the fingers of one side placed with the limbs, got "
                             f"{finger_sides}")
        self._place_limbs(stack, rot, pose, decoded, near, allowed, user_frames, limbs,
                          finger_sides, track, distances)

    def _place_limbs(self, stack: LimbStack, rot: Array, pose: BodyPose, decoded: Array,
                     near: Array, allowed: Array, user_frames: Array, limbs: list[Limb],
                     finger_sides: list[str], track: SkinTrack | None = None,
                     distances: Array | None = None) -> None:
        """:meth:`_solve_limbs` by the compiled kernels (``solver_kernels``): the frames
        fitted, the reach assists (numpy code, where a target they answer to touches), then
        the limbs and the fingers of the one side in ``finger_sides`` placed in one call."""
        av = self._avatar
        f, count = decoded.shape[0], len(limbs)
        frames = writable(pose.frames)
        decoded = writable(decoded)
        near = writable(near)
        frame_rot, frame_org = np.empty((f, count, 3, 3)), np.empty((f, count, 3))
        root = np.empty((f, count, 3))
        solver_kernels.fit_limbs_kernel(frames, decoded, stack.upper, stack.frame_targets,
                                        stack.frame_local, frame_rot, frame_org, root)
        if stack.contact_targets.size and solver_kernels.any_below(
                near, stack.contact_targets, CONTACT_FAR):
            self._reach_assists(stack, limbs, rot, pose, decoded, near, allowed, frame_rot,
                                frame_org, root)
        hand = self._hand_arrays[finger_sides[0]] if av.fingers is not None \
            else FingerArrays.none()
        solid = None
        if self._skin_solid is not None and stack.arms.size:
            solid = self._skin_solid.at(frames)
            self._hands_out_of_skin(solid, stack, limbs, frame_rot, frame_org, decoded, near,
                                    track)
        placed = np.empty(frames.shape) if hand.fingers else np.empty((1, 1, 4, 4))
        n = f if hand.fingers else 1
        meta, bases = np.empty((n, 5, 3, 3)), np.empty((n, 5, 3))
        tips, off = np.empty((n, 5, 3)), np.zeros(n, dtype=bool)
        before = rot.copy() if solid is not None else rot
        solver_kernels.place_limbs_kernel(
            frames, decoded, near, writable(user_frames), stack.upper, stack.lower,
            stack.effector, stack.children, stack.pole_targets, stack.user_upper,
            stack.upper_lengths, stack.lower_lengths, frame_rot, frame_org, root, rot,
            hand.fingers, hand.metacarpals, hand.phalanges, hand.tip_targets, *hand.chains,
            FINGERTIP_ON_TARGET ** 2, CONTACT_FAR, av.parents, av.rest_offsets, placed, meta,
            bases, tips, off)
        if solid is not None:
            self._arms_swung_out(solid, stack, limbs, frames, decoded, near, user_frames,
                                 frame_rot, frame_org, root, rot, before, hand, track, distances,
                                 placed, meta, bases, tips, off)
        if hand.fingers and off.any():
            at = BodyPose(pose.topology, placed, av.frame_lengths(f))
            self._tips_kept_out(finger_sides[0], rot, at, allowed, tips, meta, bases,
                                np.flatnonzero(off))

    def _arms_swung_out(self, solid: PosedSolid, stack: LimbStack, limbs: list[Limb],
                        frames: Array, decoded: Array, near: Array, user_frames: Array,
                        frame_rot: Array, frame_org: Array, root: Array, rot: Array,
                        before: Array, hand: FingerArrays, track: SkinTrack | None,
                        distances: Array | None, *placed_out: Array) -> None:
        """The arms among ``limbs`` whose forearm, as placed, sinks into the avatar's skin
        (``solid``) placed again with their elbows swung out
        (:meth:`_forearms_out_of_skin`), from the same fitted hands (``frame_rot``,
        ``frame_org``, ``root`` (F, L, ...)): only the arms, their upper and lower bones
        started again from where they were before they were placed (``before``, the
        rotations (F, B, 3, 3) then; the hand turns its children relative to itself, and is
        already turned). ``placed_out`` the placing
        kernel's outputs (its frames, the metacarpals, finger bases, tips and missed
        frames), written again."""
        arms = [k for k in stack.arms if limbs[k].side]
        if not arms:
            return
        aim = self._forearms_out_of_skin(solid, stack, limbs, rot, root, decoded, near, track,
                                         distances)
        if aim is None:
            return
        key = tuple(limbs[k] for k in arms)
        sub = self._limb_stacks.get(key)
        if sub is None:
            sub = self._limb_stacks[key] = LimbStack.of(self._avatar, list(key))
        # (the two-bone IK reads an upper bone's rotation as it stood before)
        upper_lower = np.concatenate([stack.upper[arms], stack.lower[arms]])
        rot[:, upper_lower] = before[:, upper_lower]
        av = self._avatar
        solver_kernels.place_limbs_kernel(
            frames, aim, near, writable(user_frames), sub.upper, sub.lower, sub.effector,
            sub.children, sub.pole_targets, sub.user_upper, sub.upper_lengths,
            sub.lower_lengths, np.ascontiguousarray(frame_rot[:, arms]),
            np.ascontiguousarray(frame_org[:, arms]), np.ascontiguousarray(root[:, arms]),
            rot, hand.fingers, hand.metacarpals, hand.phalanges, hand.tip_targets,
            *hand.chains, FINGERTIP_ON_TARGET ** 2, CONTACT_FAR, av.parents, av.rest_offsets,
            *placed_out)

    def _elbow_held(self, near: Array, elbow: int, side: str) -> NDArray[np.bool_]:
        """Where (F,) the performer's elbow (target ``elbow``) touches something or nearly,
        by its nearness ``near`` (F, P): within :data:`CONTACT_FAR` of its skin, the
        performer's forearm radius beyond its joint. The avatar's elbow is then held to it:
        it does not swing, and its hand is carried out of the skin a shorter way."""
        return near[:, elbow] < CONTACT_FAR + self._elbow_depth[side]

    def _elbow_touches(self, distances: Array, side: str) -> NDArray[np.int64]:
        """The limb (F,) (as the region that stands for it, ``skin_regions.region_limbs``;
        -1: none) of the element the performer's elbow of ``side`` is nearest to among those
        it may touch, from the signed ``distances`` (F, P, E) of every target to every
        element."""
        pole = self._avatar.limbs[side][0].pole_target
        d = np.where(self._touchable[pole], np.abs(distances[:, pole]), np.inf)
        nearest = np.argmin(d, axis=1)
        bone = self.ego.destination_elements.bones[nearest]
        found = np.isfinite(d[np.arange(len(d)), nearest]) & (bone >= 0)
        return np.where(found, self._bone_limbs[np.maximum(bone, 0)], -1)

    @cached_property
    def _hand_targets(self) -> dict[str, NDArray[np.int64]]:
        """Each side's hand targets (its frame's and its fingertips'), built once."""
        out = {}
        for side in SIDES:
            hand = [self._avatar.limbs[side][0].frame_targets]
            if self._avatar.fingers is not None:
                hand.append(self._avatar.fingers[side].tip_targets)
            out[side] = np.concatenate(hand)
        return out

    def _hand_on_upper_arm(self, distances: Array | None, side: str, count: int
                           ) -> NDArray[np.bool_]:
        """Where (F,) one of the performer's other hand's targets lies within
        :data:`CONTACT_FAR` of the upper arm of ``side``, by the signed ``distances``
        (F, P, E) of every target to every element (None: nowhere in ``count`` frames)."""
        name = f"upperarm_{side}"
        if distances is None or name not in self.ego.names:
            return np.zeros(count, dtype=bool)
        other = self._hand_targets[SIDES[1 - SIDES.index(side)]]
        near = np.abs(distances[:, other, self.ego.names.index(name)])
        return near.min(axis=1) < CONTACT_FAR

    def _skin_groups(self, side: str) -> NDArray[np.int64]:
        """The skin solid's groups the hand and forearm of ``side`` are kept out of: the
        second-solved arm's out of the first arm too, which is placed by then."""
        return self._skin_solid.groups_for(side, side == SIDES[1])

    def _hands_out_of_skin(self, solid: PosedSolid, stack: LimbStack, limbs: list[Limb],
                           frame_rot: Array, frame_org: Array, decoded: Array, near: Array,
                           track: SkinTrack | None = None) -> None:
        """Each arm's hand, fitted to its targets (``frame_rot`` (F, L, 3, 3), ``frame_org``
        (F, L, 3)), carried out of the avatar's skin (``solid``) as one rigid body with its
        fingertip targets (``decoded`` (F, P, 3)), which are then pushed out of the skin
        themselves; in place, no further than :data:`HELD_HAND_MOVE` where the elbow touches
        (``near`` (F, P), :meth:`_elbow_held`). The torso's crude faces cut inside a round
        waist: a hand decoded on them lies inside the waist the viewer sees. With ``track``
        each frame's carry starts from the frame before's (:meth:`.SkinTrack.carry`)."""
        fingers = self._avatar.fingers
        for k in stack.arms:
            side = limbs[k].side
            if not side or not self._skin_solid.sampled[SIDES.index(side), 0]:
                continue
            groups = self._skin_groups(side)
            farthest = np.where(self._elbow_held(near, stack.pole_targets[k], side),
                                HELD_HAND_MOVE, FARTHEST_HAND_MOVE)
            index = SIDES.index(side)
            start = tips_start = carry = None
            if track is not None:
                start, tips_start, carry = track.carry(index, frame_org[:, k])
            shift = solid.rigid_shift(self._skin_solid.hand_local[index], frame_rot[:, k],
                                      frame_org[:, k], groups, farthest, start, carry)
            fitted = frame_org[-1:, k].copy()  # (the last frame's, before its shift)
            frame_org[:, k] += shift
            pushes = None
            if fingers is not None:
                tips = fingers[side].tip_targets
                moved = decoded[:, tips] + shift[:, None]
                decoded[:, tips] = solid.pushed_out(moved, np.full(moved.shape[:-1], SKIN_SINK),
                                                    groups, tips_start, carry)
                pushes = decoded[-1, tips] - moved[-1]
            if track is not None and len(shift):
                track.keep(index, fitted[0], shift[-1], pushes)

    def _forearms_out_of_skin(self, solid: PosedSolid, stack: LimbStack, limbs: list[Limb],
                              rot: Array, root: Array, decoded: Array, near: Array,
                              track: SkinTrack | None = None,
                              distances: Array | None = None) -> Array | None:
        """The targets (F, P, 3) to place the limbs from again so that each arm's forearm,
        as placed (``rot`` (F, B, 3, 3) from ``root`` (F, L, 3)), comes out of the avatar's
        skin (``solid``): its elbow's pole moved so that the elbow swings out. Not where the
        performer's elbow touches something or nearly (``near`` (F, P) within
        :data:`CONTACT_FAR` of its skin, the performer's forearm radius beyond its joint: a
        swing would take the avatar's elbow off it), unless its forearm lies along what it
        touches (:data:`ELBOW_LYING`): then onto the skin of the limb it touches
        (:meth:`_elbow_touches`, from ``distances``), not off it; and not where the other
        hand is on its upper arm (:meth:`_hand_on_upper_arm`: a swing would move it from under
        that hand, the arms crossed). With ``track`` each frame's swing turns
        from the frame before's (:meth:`.SkinTrack.swing_step`). None where no forearm is to
        swing."""
        aim = None
        for k in stack.arms:
            side = limbs[k].side
            if not side:
                continue
            pole = stack.pole_targets[k]
            index = SIDES.index(side)
            start, step = (0.0, None) if track is None else track.swing_step(index)
            held = self._elbow_held(near, pole, side)
            lying = held & (near[:, pole] < self._elbow_depth[side] - ELBOW_LYING)
            poles, moved, swing = solid.forearm_poles(
                rot, root[:, k], stack.upper[k], stack.lower[k], stack.upper_lengths[k],
                stack.lower_lengths[k], side, self._skin_groups(side),
                lying, (held & ~lying) | self._hand_on_upper_arm(distances, side, len(rot)),
                self._elbow_touches(distances, side) if distances is not None and lying.any()
                else np.full(len(rot), -1), start, step)
            if track is not None and len(swing):
                track.keep_swing(index, float(swing[-1]))
            if not moved.any():
                continue
            if aim is None:
                aim = decoded.copy()
            aim[moved, pole] = poles[moved]
        return aim

    def _reach_assists(self, stack: LimbStack, limbs: list[Limb], rot: Array, pose: BodyPose,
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
        tip may sink (:func:`pushed_out`), ``near`` (F, P) how near each of the performer's
        targets is to touching (:func:`nearness.nearness`)."""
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
        aim = pushed_out(sub, solid, tips[off], at, deep)
        again, reached = solve_fingers(chains, meta, base, aim)
        # A finger at a cap cannot follow its tip's push out (the pinky at its yaw cap beside
        # the trunk): its yaw caps give way a little (pressed against a body, not by itself),
        # and the aim is carried on by what the reached tip still needs, so that what the caps
        # leave free (flexion, the finger's reach) takes the tip the rest of the way out.
        for _ in range(TIP_KEEP_OUT_PASSES):
            correction = pushed_out(sub, solid, reached, at, deep) - reached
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
        correction = pushed_out(sub, solid, points, pose, allowed[:, idx]) - points
        largest = np.argmax(np.sum(correction * correction, axis=-1), axis=-1)
        return origin + np.take_along_axis(correction, largest[:, None, None], axis=1)[:, 0]
