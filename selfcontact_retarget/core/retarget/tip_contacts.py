"""Fingertips on the other hand's fingers, decoded on what they touch (:class:`TipsOnFingers`).

Eq. 1 blends a target's offsets from every element it sees by the egocentric weights lambda:
1/d^2 times, on a capsule, the sine of the offset's angle to its axis. A fingertip on the end
of the other hand's index lies along that phalanx's axis, so the phalanx it touches weighs
little (lambda 0.1 to 0.6 for the performer's index on index) against the fourteen other
phalanges a few centimetres off, whose offsets, decoded on an avatar's fingers of other
lengths and spread, land 15 to 20 mm from the touched one: the tips ended 11 to 19 mm apart
on the skin (p95) where a rotation copy touches. A fingertip that touches the other hand's
fingers is decoded on the elements it touches instead, as far as it touches them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..conventions import DISTANCE_EPSILON
from ..model.humanoid import SIDES, BoneKind, Topology
from ..model.surface import KIND_FLOOR, KIND_TRIANGLE
from .arm_contacts import CONTACT_FAR, contact_weight, hand_free
from .egocentric import EgocentricMap, Encoding

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Touching:
    """The frames ``rows`` (R,) where a fingertip touches the other hand's fingers, and there
    the tips' unsigned distances (R, T, E) to every element (a tip inside an element is as
    near it as its depth) and each hand's frame targets' unfiltered nearness ``frames``
    (R, 2, 3) (``SIDES`` order), from :meth:`TipsOnFingers.touching`."""

    rows: IntArray
    distances: Array
    frames: Array


@dataclass(frozen=True, eq=False)
class TipsOnFingers:
    """The fingertip targets ``tips`` (T,) of both hands, the elements each may touch
    ``touchable`` (T, E) (its own arm and the floor left out), among them the capsules and
    spheres ``rounded`` (T, E) and the other hand's phalanges ``fingers`` (T, E); per side
    (``SIDES`` order) its hand's frame targets ``frames`` (2, 3) and its tips' rows ``rows``
    (2, 5) in ``tips``."""

    tips: IntArray
    touchable: NDArray[np.bool_]
    rounded: NDArray[np.bool_]
    fingers: NDArray[np.bool_]
    frames: IntArray
    frame_touchable: NDArray[np.bool_]
    rows: IntArray

    @classmethod
    def of(cls, ego: EgocentricMap, topology: Topology, tips: dict[str, IntArray],
           frames: dict[str, IntArray]) -> TipsOnFingers:
        """The tips of ``ego``'s targets (``tips`` per side, target indices (5,); ``frames``
        per side its hand's frame targets (3,)) on the destination ``topology``'s
        elements."""
        bones = ego.destination_elements.bones
        index = np.concatenate([np.asarray(tips[s], dtype=np.int64) for s in SIDES])
        fingers = np.zeros((len(index), len(bones)), dtype=bool)
        rows, row = [], 0
        for s in SIDES:
            other = np.array([b >= 0 and topology.bones[b].kind is BoneKind.PHALANX
                              and topology.bones[b].side != s for b in bones], dtype=bool)
            fingers[row:row + len(tips[s])] = other
            rows.append(np.arange(row, row + len(tips[s])))
            row += len(tips[s])
        body = ego.active & (ego.kinds != KIND_FLOOR)
        touchable = body[index]
        hands = np.array([frames[s] for s in SIDES], dtype=np.int64)
        return cls(index, touchable, touchable & (ego.kinds != KIND_TRIANGLE),
                   fingers & touchable, hands, body[hands], np.array(rows, dtype=np.int64))

    def touching(self, distances: Array) -> Touching | None:
        """Where a tip is within :data:`CONTACT_FAR` of the other hand's fingers, from the
        performer's signed ``distances`` (F, P, E) of every target to every element; None
        where none is (the common case)."""
        if distances.ndim != 3 or distances.shape[-1] != self.fingers.shape[-1]:
            raise ValueError(f"expected signed distances (F, P, E) to {self.fingers.shape[-1]} "
                             f"elements, got an array of shape {distances.shape}")
        near = np.abs(distances[:, self.tips])  # (F, T, E)
        rows = np.flatnonzero(np.any((near < CONTACT_FAR) & self.fingers, axis=(-2, -1)))
        if rows.size == 0:
            return None
        hands = np.abs(distances[rows][:, self.frames])  # (R, 2, 3, E)
        return Touching(rows, near[rows],
                        np.min(np.where(self.frame_touchable, hands, np.inf), axis=-1))

    def nearness(self, near: Array, touching: Touching | None) -> Array:
        """The performer's filtered nearness ``near`` (F, P) (:func:`.nearness.nearness`)
        with each tip of a hand free of contact (:func:`arm_contacts.hand_free`, the share
        its hand gives way to its fingertips by, of the nearer of its frame targets' filtered
        and unfiltered nearness) as near as it is to the other hand's fingers, unfiltered
        (``touching``, :meth:`touching`), where that is nearer. The filter steadies
        a target gliding along the torso's faces, whose nearest face changes from frame to
        frame; the phalanges are capsules. Filtered, a tip reaching the other hand's index
        lagged 6 mm (three frames) behind: its hand gave way to it 14 of the 22 mm its
        straight finger fell short by at the hold's first frame, the tips 9.5 mm apart on the
        skin. Leaving a contact, the filter's lag stays. A hand in contact keeps the filtered
        nearness of its tips, and a hand coming into contact is in it at once: in a clap, the
        hands not yet free by their filtered nearness but coming together fast gave way to
        their tips, and with the skin kept out the tips ended 3 to 4 mm further off the other
        hand's (the average woman's skin gap p95 10.6 mm against 10.0 before)."""
        if touching is None:
            return near
        rows, d = touching.rows, touching.distances
        out = near.copy()
        at = (rows[:, None], self.tips[None, :])
        now = np.min(np.where(self.fingers, d, np.inf), axis=-1)  # (R, T)
        free = np.empty(now.shape)
        for side in range(len(SIDES)):
            hand = np.minimum(near[rows][:, self.frames[side]], touching.frames[:, side])
            free[:, self.rows[side]] = hand_free(hand)[:, None]
        before = near[at]
        out[at] = before - free * np.maximum(before - now, 0.0)
        return out

    def encoding(self, encoding: Encoding, touching: Touching | None) -> Encoding:
        """``encoding`` (one frame axis F) with the weights lambda and lambda_g of each tip
        that touches the other hand's fingers blended, by how much it touches them (the
        largest :func:`arm_contacts.contact_weight` of its distances to them), toward weights
        on the elements it touches alone: each such element by its contact weight over its
        distance squared, the floor by none. The decoding (Eq. 1) is linear in the weights:
        the tip is decoded that share of the way from where the blend of every element puts
        it to where the elements it touches do. ``touching`` where the tips touch
        (:meth:`touching`, of the distances the encoding was made from); the encoding itself
        where none does."""
        if touching is None:
            return encoding  # no fingertip on the other hand's fingers (the common case)
        rows, d = touching.rows, touching.distances
        if encoding.lam.ndim != 3 or (rows.size and rows[-1] >= encoding.lam.shape[0]) \
                or encoding.lam.shape[-1] != d.shape[-1]:
            raise ValueError(f"expected an encoding (F, P, E) of the frames and elements the "
                             f"tips touch in, got weights of shape {encoding.lam.shape}")
        lam = encoding.lam[rows][:, self.tips]
        lam_g = encoding.lam_g[rows][:, self.tips]
        # Touched: what Eq. 1 weighs, and a capsule it does not (a tip on the very end of a
        # phalanx, along its axis; without a weight it has no tau either, and its offset is
        # decoded as it is, not scaled), not a crude face the tip is 1 cm or more behind (in
        # the arms-crossed hold, decoded on the torso's faces behind them the right
        # fingertips ended 10 to 25 mm off the left arm)
        seen = self.touchable & ((lam_g > 0.0) | self.rounded)
        weight = np.where(seen, contact_weight(d), 0.0)
        share = np.max(np.where(self.fingers, weight, 0.0), axis=-1)  # (R, T)
        weight = weight / np.maximum(d, DISTANCE_EPSILON) ** 2
        total = weight.sum(axis=-1, keepdims=True)
        share = np.where(total[..., 0] > 0.0, share, 0.0)[..., None]
        touched = weight / np.where(total > 0.0, total, 1.0)
        out_lam, out_lam_g = encoding.lam.copy(), encoding.lam_g.copy()
        at = (rows[:, None], self.tips[None, :])
        out_lam[at] = lam + share * (touched - lam)
        out_lam_g[at] = lam_g + share * (touched - lam_g)
        return dataclasses.replace(encoding, lam=out_lam, lam_g=out_lam_g)


__all__ = ["TipsOnFingers", "Touching"]
