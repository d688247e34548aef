"""An armature's bones (names and parents) and its mapping onto the canonical humanoid: the
slots a mapping fills, the canonical bone of each slot, and :class:`RigMapping` (bpy-free)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property

from .humanoid import FINGER_SEGMENTS, FINGERS, SIDES, Topology, finger_bone_name, side_name

LIMB_SLOTS: tuple[str, ...] = ("clavicle", "upperarm", "forearm", "hand", "thigh", "shin", "foot")
REQUIRED_LIMB_SLOTS: tuple[str, ...] = ("upperarm", "forearm", "hand", "thigh", "shin", "foot")
FINGER_SLOTS: tuple[str, ...] = ("metacarpal", *FINGER_SEGMENTS)
TOE_SLOT = "toe"
"""Per side, the bone whose head is the toe joint (a ball or toe bone); optional."""


# ------------------------------------------------------------------------------ rig bones


@dataclass(frozen=True)
class RigBones:
    """An armature's bones: names and each bone's parent index (-1 for a root), any order."""

    names: tuple[str, ...]
    parents: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.parents):
            raise ValueError(f"{len(self.names)} bone names but {len(self.parents)} parents")
        if len(set(self.names)) != len(self.names):
            raise ValueError("rig bone names must be unique")
        bad = [p for p in self.parents if not -1 <= p < len(self.names)]
        if bad:
            raise ValueError(f"parent indices must be -1 or in 0..{len(self.names) - 1}, "
                             f"got {bad[0]}")

    @classmethod
    def from_parent_names(cls, bones: Iterable[tuple[str, str | None]]) -> RigBones:
        """From (name, parent name or None) pairs."""
        pairs = list(bones)
        names = tuple(n for n, _ in pairs)
        index = {n: i for i, n in enumerate(names)}
        missing = [p for _, p in pairs if p is not None and p not in index]
        if missing:
            raise ValueError(f"parent bone '{missing[0]}' is not among the rig's bones")
        return cls(names, tuple(-1 if p is None else index[p] for _, p in pairs))

    @cached_property
    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    def parent(self, name: str) -> str | None:
        p = self.parents[self.index[name]]
        return None if p < 0 else self.names[p]

    def ancestors(self, name: str) -> list[str]:
        """The parent of ``name``, its parent, ... up to the root."""
        out: list[str] = []
        current = self.parent(name)
        while current is not None and current not in out:
            out.append(current)
            current = self.parent(current)
        return out

    def children(self, name: str) -> list[str]:
        i = self.index[name]
        return [n for n, p in zip(self.names, self.parents, strict=True) if p == i]

    def depth(self, name: str) -> int:
        return len(self.ancestors(name))


@dataclass(frozen=True)
class RigMapping:
    """An armature mapped onto the canonical humanoid.

    ``bone_map`` maps canonical bone names to rig bone names; ``topology`` is the canonical
    skeleton the rig supports (its vertebra count, its clavicles' vertebra, with or without
    fingers); ``unmapped`` lists required canonical bones no rig bone fills, each with what was
    expected; ``toe_bones`` maps each side to the rig bone whose head is the toe joint (when the
    rig has one); ``score`` in [0, 1] is the share of required bones the preset's names found."""

    preset: str
    score: float
    bone_map: Mapping[str, str]
    topology: Topology | None
    unmapped: tuple[str, ...] = ()
    toe_bones: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    finger_tips: Mapping[str, str] = field(default_factory=dict)
    """Canonical fingertip joint (``index_tip_l``) -> the rig's tip bone past the last
    phalanx, whose head is where the rig puts the fingertip, for rigs that have one."""

    def with_finger_tips(self, tips: Mapping[str, str]) -> RigMapping:
        """This mapping with ``tips`` as its fingertip bones."""
        return replace(self, finger_tips=dict(tips))

    @property
    def complete(self) -> bool:
        """Whether every required bone is mapped (the avatar can be calibrated)."""
        return not self.unmapped and self.topology is not None

    def unmapped_message(self) -> str:
        """One line naming the unmapped required bones (empty when complete)."""
        if self.complete:
            return ""
        return ("required bones are unmapped: " + "; ".join(self.unmapped)
                + ". Map them in the rig mapping panel (or fix the rig) and calibrate again")


def _required_slots() -> list[tuple[str, str | None, str | None]]:
    slots: list[tuple[str, str | None, str | None]] = [("pelvis", None, None),
                                                      ("head", None, None)]
    slots += [(slot, side, None) for side in SIDES for slot in REQUIRED_LIMB_SLOTS]
    return slots


def _all_slots() -> list[tuple[str, str | None, str | None]]:
    slots = _required_slots()
    slots += [(slot, side, None) for side in SIDES for slot in ("clavicle", TOE_SLOT)]
    slots += [(slot, side, finger) for side in SIDES for finger in FINGERS
              for slot in FINGER_SLOTS]
    return slots


def canonical_of_slot(slot: str, side: str | None, finger: str | None) -> str:
    if finger is not None:
        return finger_bone_name(finger, slot, side or "")
    if side is None:
        return slot
    return side_name(slot, side)


def slot_names(topology: Topology) -> tuple[str, ...]:
    """The canonical bones a mapping of ``topology`` can fill, in a stable, readable order
    (trunk, arms, legs, fingers); the panel lists them in this order."""
    names = ["pelvis", *topology.spine_bone_names, "head"]
    for side in SIDES:
        names += [side_name(s, side) for s in ("clavicle", "upperarm", "forearm", "hand")]
    for side in SIDES:
        names += [side_name(s, side) for s in ("thigh", "shin", "foot")]
    if topology.fingers:
        for side in SIDES:
            names += [finger_bone_name(f, seg, side) for f in FINGERS for seg in FINGER_SLOTS]
    return tuple(names)
