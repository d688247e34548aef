"""How the avatar's arms keep contacts that their decoded targets put out of reach.

Each target is decoded from the elements near it, so on a body of other proportions the
targets of one arm need not fit its bone lengths (an elbow target a few centimetres beyond a
forearm from the hand target, a fingertip target beyond its finger's reach round a thick upper
arm). The solver's limb stage (``solver``, step 5) runs these, F frames at a time; one line each:

- :func:`contact_weight`: how much a performer's target touches something, from its nearness.
- :func:`fingertips_reach`: a hand free of contact moves toward fingertip targets beyond its
  straight fingers' reach.
- :func:`assist_reach`: an arm whose elbow touches: its hand gives way toward the elbow target
  (:func:`held_by_fingertips` bounds it), its clavicle turns so the shoulder reaches.
- :func:`held_by_fingertips`: a hand giving way moves no further than its touching fingertips
  can follow.
- :func:`other_arm_share`: how far the first-solved hand's fingertip targets are kept out of
  the other arm before that arm is placed: by its share of the tips' contacts.
- :class:`FingersUnderElbow`: how far the first-solved hand's fingertips on the other arm are
  decoded again once that arm is placed, the fingers the other elbow rests on included as far as
  that elbow missed its target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..conventions import DISTANCE_EPSILON
from ..model.pose import BodyPose
from .ik import FingerChains, clavicle_reach_turn, effector_given_way, elbow_goal, solve_fingers

Array = NDArray[np.float64]

CONTACT_NEAR = 0.01
"""Metres: a performer's target this near an element it may touch is fully in contact (the
quality report's contact distance)."""

CONTACT_FAR = 0.03
"""Metres: from this far on a target is not in contact; in between its contact weight falls
smoothly (so the reach assist eases in and out as a contact is approached and left)."""

HAND_FREE = 0.06
"""Metres: a hand whose frame targets are all this far from anything they may touch is free to
give way to its fingertips (:func:`fingertips_reach`); from :data:`CONTACT_FAR` in it is not:
those targets sit on the back and edges of the hand, 2 to 4 cm off a surface the palm lies
on."""

FINGERTIP_FOLLOW = 0.008
"""Metres: the most a hand giving way to its elbow may add to how far a touching fingertip
misses its target (:func:`held_by_fingertips`). In the heavy body's arms-crossed hold the right
hand gave way 2 cm toward its elbow's target, along its own axis (the wrist is folded over the
other arm), and the short pinky, already at its flexion cap round the thick upper arm, missed
its target by 2 to 3 cm."""

ELBOW_MISS_FROM = 0.01
ELBOW_MISSED = 0.025
"""Metres: an elbow that ends this far (from :data:`ELBOW_MISS_FROM`, smoothly) from its target
on the other hand's fingers no longer holds those fingers where they are
(:class:`FingersUnderElbow`)."""


@dataclass(frozen=True, eq=False)
class Limb:
    """One limb's bones and targets. ``clavicle`` the bone the reach assist turns (-1: none,
    a leg); ``effector_targets`` every target on the effector (its frame's three and, for a
    hand, the fingertips): how near the effector is to a contact; ``side`` the hand's side
    ("": a leg)."""

    upper: int
    lower: int
    effector: int
    children: NDArray[np.int64]
    frame_targets: NDArray[np.int64]
    frame_local: Array
    pole_target: int
    user_upper: int
    clavicle: int
    effector_targets: NDArray[np.int64]
    side: str


@dataclass(frozen=True, eq=False)
class HandFingers:
    """One hand's five fingers: ``metacarpals`` (5,) and ``phalanges`` (5, 3) bone indices,
    ``tip_targets`` (5,) target indices, ``chains`` their IK chains."""

    metacarpals: NDArray[np.int64]
    phalanges: NDArray[np.int64]
    tip_targets: NDArray[np.int64]
    chains: FingerChains


def smoothstep(x: Array) -> Array:
    """0 up to ``x`` = 0, 1 from 1, smoothstep in between (...)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def contact_weight(distance: Array) -> Array:
    """1 up to :data:`CONTACT_NEAR`, 0 from :data:`CONTACT_FAR`, smoothstep in between (...)."""
    return smoothstep((CONTACT_FAR - distance) / (CONTACT_FAR - CONTACT_NEAR))


def hand_free(frame_near: Array) -> Array:
    """How free (...) a hand is of contact, from the nearness (..., 3) of its frame targets:
    0 where one is within :data:`CONTACT_FAR` of what it may touch, 1 where all are
    :data:`HAND_FREE` off, smoothstep in between."""
    return smoothstep((np.min(frame_near, axis=-1) - CONTACT_FAR) / (HAND_FREE - CONTACT_FAR))


def _base_offsets(fingers: HandFingers, limb: Limb, pose: BodyPose, frame_rot: Array
                  ) -> Array:
    """The finger bases' offsets (F, 5, 3) from the hand's origin with the hand turned to
    ``frame_rot`` (F, 3, 3): they keep their place in the hand's frame at ``pose``."""
    hand = pose.frames[:, limb.effector]
    offsets = pose.frames[:, fingers.phalanges[:, 0]][..., :3, 3] - hand[:, None, :3, 3]
    local = np.einsum("fji,fkj->fki", hand[:, :3, :3], offsets)
    return np.einsum("fij,fkj->fki", frame_rot, local)


def fingertips_reach(fingers: HandFingers, limb: Limb, pose: BodyPose, decoded: Array,
                     near: Array, frame_rot: Array, frame_org: Array) -> Array:
    """The hand's origin (F, 3) from its fitted frame (``frame_rot`` (F, 3, 3), ``frame_org``
    (F, 3)), moved so that touching fingertips whose decoded targets (``decoded`` (F, P, 3))
    lie beyond a straight finger's reach get there; ``near`` (F, P) how near each of the
    performer's targets is to touching.

    The hand's frame comes from its three targets and each fingertip from its own, decoded
    from the elements each is near; on a body of other proportions they need not be a finger
    apart (fingertip to fingertip on a heavy body: the target 2.5 cm beyond the straight
    index), and Eq. 3 can only straighten the finger. So a hand free of contact
    (:data:`HAND_FREE`) gives way along each fingertip's excess over its straight length, by
    the fingertip's contact weight (:func:`contact_weight`): the excesses' share-weighted
    mean, scaled by the largest share. A hand near a surface does not: its palm is on it,
    and moving it toward fingertip targets beyond reach would sink it in. The finger bases
    keep their offsets in the hand's frame (the metacarpals turn with it)."""
    tips = fingers.tip_targets
    weight = contact_weight(near[:, tips])  # (F, 5)
    if not np.any(weight > 0.0):
        return frame_org  # no fingertip touches: nothing to give way to (the common case)
    bases = frame_org[:, None] + _base_offsets(fingers, limb, pose, frame_rot)
    reach = decoded[:, tips] - bases
    distance = np.sqrt(np.sum(reach * reach, axis=-1))
    straight = fingers.chains.lengths.sum(axis=-1)
    beyond = np.maximum(distance - straight, 0.0) / np.where(distance > 0.0, distance, 1.0)
    free = hand_free(near[:, limb.frame_targets])
    share = np.where(beyond > 0.0, weight * free[:, None], 0.0)
    total = np.sum(share, axis=-1)
    scale = np.max(share, axis=-1) / np.where(total > 0.0, total, 1.0)
    shift = np.einsum("fk,fki->fi", share * beyond, reach) * scale[:, None]
    return frame_org + shift


def held_by_fingertips(fingers: HandFingers, limb: Limb, pose: BodyPose, decoded: Array,
                       near: Array, frame_rot: Array, before: Array, after: Array) -> Array:
    """The hand's origin (F, 3) moved from ``before`` toward ``after`` (F, 3) (where giving way
    to its elbow would put it), no further than its touching fingertips can follow: the hand
    (turned to ``frame_rot`` (F, 3, 3)) goes the whole way where that adds at most
    :data:`FINGERTIP_FOLLOW` to any touching fingertip's miss of its target (``decoded``
    (F, P, 3); the miss weighted by the tip's contact weight from ``near`` (F, P)), and
    FINGERTIP_FOLLOW / (the miss added) of the way where it adds more: as though the miss grew
    in proportion to the way, which it does where a finger is at its reach or caps from the
    start, and which goes less far (adds less) where a finger reaches them on the way. The
    fingers are solved from both places, as the finger stage will solve them."""
    tips = fingers.tip_targets
    weight = contact_weight(near[:, tips])  # (F, 5)
    if not np.any(weight > 0.0):
        return after  # no fingertip holds the hand
    bases = (np.stack([before, after])[:, :, None]
             + _base_offsets(fingers, limb, pose, frame_rot)[None])  # (2, F, 5, 3)
    # the metacarpals keep their orientation relative to the hand
    hand = pose.frames[:, None, limb.effector, :3, :3]
    metacarpals = frame_rot[:, None] @ (np.swapaxes(hand, -1, -2)
                                        @ pose.frames[:, fingers.metacarpals, :3, :3])
    target = decoded[:, tips]
    _, reached = solve_fingers(fingers.chains, np.broadcast_to(metacarpals, (2, *metacarpals
                                                                              .shape)),
                               bases, np.broadcast_to(target, (2, *target.shape)))
    miss = np.sqrt(np.sum((reached - target) ** 2, axis=-1))  # (2, F, 5)
    added = np.max(weight * np.maximum(miss[1] - miss[0], 0.0), axis=-1)
    way = np.where(added > FINGERTIP_FOLLOW,
                   FINGERTIP_FOLLOW / np.where(added > 0.0, added, 1.0), 1.0)
    return before + way[:, None] * (after - before)


def assist_reach(lengths: Array, rot: Array, pose: BodyPose, decoded: Array, near: Array,
                 arms: list[Limb], hands: list[HandFingers | None], frame_rot: Array,
                 shoulder: Array, effector: Array) -> tuple[Array, Array]:
    """The reach assist of A ``arms`` whose elbows touch something (F frames): the shoulders
    (F, A, 3) and effector targets (F, A, 3) to solve them from, with each arm's clavicle
    turned in ``rot`` (F, B, 3, 3) (in place) to carry its shoulder there. ``lengths`` (B,)
    the bone lengths; ``hands`` each arm's fingers (None: none), ``frame_rot`` (F, A, 3, 3)
    each hand's fitted rotation.

    The elbow follows its target only through the swivel, which can put it there only where
    the target lies an upper arm from the shoulder and a forearm from the effector. On a body
    of other proportions (a deeper chest) the decoded targets are neither; so, weighted by
    how much the performer's elbow touches (:func:`contact_weight`):

    - the effector gives way toward a forearm from the elbow target, by the elbow's share of
      the two contacts (1/d^2 weights, as the egocentric weights: a hand hovering 4 cm from
      anything yields to an elbow on the chest; a hand touching as closely as the elbow does
      meets it halfway), no further than the hand's touching fingertips can follow
      (:func:`held_by_fingertips`);
    - the clavicle turns about its head (at most :data:`ik.CLAVICLE_TURN_CAP`) so that the
      shoulder is an upper arm from the nearest point the forearm reaches to the elbow target,
      where the swivel then places the elbow."""
    elbow_index = np.array([limb.pole_target for limb in arms])
    weight = contact_weight(near[:, elbow_index])
    if not np.any(weight > 0.0):
        return shoulder, effector  # no elbow touches: nothing to assist (the common case)
    l1 = lengths[np.array([limb.upper for limb in arms])]
    l2 = lengths[np.array([limb.lower for limb in arms])]
    elbow = decoded[:, elbow_index]
    elbow_sq = np.maximum(near[:, elbow_index], DISTANCE_EPSILON) ** 2
    hand_sq = np.maximum(np.min(near[:, np.stack([limb.effector_targets for limb in arms])],
                                axis=-1), DISTANCE_EPSILON) ** 2
    share = weight * hand_sq / (hand_sq + elbow_sq)
    given = effector_given_way(effector, elbow, l2, share)
    for k, (limb, fingers) in enumerate(zip(arms, hands, strict=True)):
        if fingers is not None and np.any(share[:, k] > 0.0):
            given[:, k] = held_by_fingertips(fingers, limb, pose, decoded, near,
                                             frame_rot[:, k], effector[:, k], given[:, k])
    effector = given
    clavicle = np.array([limb.clavicle for limb in arms])
    head = pose.frames[:, clavicle][..., :3, 3]
    turn = clavicle_reach_turn(head, shoulder, elbow_goal(effector, elbow, l2), l1, weight)
    rot[:, clavicle] = turn @ rot[:, clavicle]
    shoulder = head + np.einsum("...ij,...j->...i", turn, shoulder - head)
    return shoulder, effector


def other_arm_share(to_other_arm: Array, to_settled: Array) -> Array:
    """The other arm's share (...) of a fingertip's contacts, from the performer's distances
    (metres, (...) each, unsigned: a tip inside an element is as near it as its depth) to the
    nearest element of the other arm and to the nearest of the trunk, head and legs: 1/d^2
    weights, as the egocentric weights, d clamped to [DISTANCE_EPSILON, 1 m] (no element:
    1 m).

    The first-solved hand's fingertip targets are decoded on the raw pose, where the other
    arm is not yet placed, and kept out of the solid elements there; out of the other arm
    only by this share. A tip on the chest under the other arm (the left pinky and ring in
    the arms-crossed hold, 5 to 7 mm from the chest and 18 to 25 mm inside the crude right
    forearm and upper arm, whose capsules overlap the chest where that arm rests on it)
    keeps to the chest: on the tall body its target was decoded 3 cm inside the raw right
    upper arm and pushed 2 to 3 cm along the chest out of it, and the right elbow, decoded on
    the left fingers, followed it off."""
    other = np.clip(to_other_arm, DISTANCE_EPSILON, 1.0)
    settled = np.clip(to_settled, DISTANCE_EPSILON, 1.0)
    return settled * settled / (settled * settled + other * other)


@dataclass(frozen=True, eq=False)
class FingersUnderElbow:
    """How far (F, 5) each fingertip of the first-solved hand is decoded again once the other
    arm is placed: ``touch`` (F, 5) how much the tip touches the other arm (its target was
    decoded where that arm no longer is), ``held`` (F, 5) how much the other arm's fingertips
    or hand touch the finger, ``under_elbow`` (F, 5) how much the other arm's elbow does (from
    the performer's nearness, :func:`contact_weight`).

    A finger something of the other arm rests on was where that was decoded from: moving it
    would leave that behind (and two fingertips touching would chase each other). But an
    elbow that missed its target on the finger by :data:`ELBOW_MISSED` is not there: the
    finger then follows the arm it holds, which brings it back under the elbow (the heavy
    body's arms-crossed hold: the right elbow ends 2 to 3 cm from its target on the left
    fingers, its forearm too short for the target and the hand's grip)."""

    touch: Array
    held: Array
    under_elbow: Array

    def weight(self, elbow_miss: Array) -> Array:
        """The weights (F, 5), given how far (F,) the other arm's elbow ended from its
        target (metres)."""
        missed = smoothstep((elbow_miss - ELBOW_MISS_FROM) / (ELBOW_MISSED - ELBOW_MISS_FROM))
        resting = np.maximum(self.held, self.under_elbow * (1.0 - missed[:, None]))
        return self.touch * (1.0 - resting)
