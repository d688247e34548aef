"""The canonical humanoid: joints, bones, sides, fingers and shortcut bones.

Every body in the project, the performer's and each avatar's, is described on this topology.
Only two things vary between bodies: the number of vertebrae (the user model has 12; an avatar
has what its rig has, at least 1) and whether the hands have fingers (an avatar may lack them).

Joints are named points; bones are edges from a proximal (head) joint to a distal (tail) joint,
ordered parents first. Shortcut bones join joints that are not bones of the animated skeleton;
they exist only for the kinematic normalisation of the egocentric coordinates.
"""

from __future__ import annotations

import enum
import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property

SIDES: tuple[str, str] = ("l", "r")
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
FINGER_SEGMENTS: tuple[str, str, str] = ("01", "02", "03")

USER_VERTEBRAE = 12
"""Vertebra count of the user model."""

USER_CLAVICLE_VERTEBRA = 5
"""The vertebra (1-based) whose top the user model's clavicles start from."""


class BoneKind(enum.Enum):
    """What part of the body a bone belongs to; drives which solver stage moves it."""

    PELVIS = "pelvis"
    SPINE = "spine"
    HEAD = "head"
    CLAVICLE = "clavicle"
    UPPER_ARM = "upper_arm"
    FOREARM = "forearm"
    HAND = "hand"
    METACARPAL = "metacarpal"
    PHALANX = "phalanx"
    THIGH = "thigh"
    SHIN = "shin"
    FOOT = "foot"


FLEXING_KINDS = frozenset({BoneKind.FOREARM, BoneKind.SHIN, BoneKind.PHALANX})
"""Bones whose local +X is a hinge axis that the calibration must measure or specify."""


@dataclass(frozen=True)
class Bone:
    """One bone of the canonical skeleton: from ``head`` joint to ``tail`` joint."""

    name: str
    parent: str | None
    head: str
    tail: str
    kind: BoneKind
    side: str | None = None
    finger: str | None = None

    @property
    def flexes(self) -> bool:
        """Whether the bone is a hinge (elbow, knee or finger joint) about its local +X."""
        return self.kind in FLEXING_KINDS


@dataclass(frozen=True)
class ShortcutBone:
    """An edge used only by kinematic normalisation, from joint ``head`` to joint ``tail``."""

    name: str
    head: str
    tail: str


def other_side(side: str) -> str:
    """The opposite side: "r" for "l" and "l" for "r"."""
    return "r" if side == "l" else "l"


def side_name(base: str, side: str) -> str:
    """``base`` suffixed with its side, e.g. ``side_name("elbow", "l") == "elbow_l"``."""
    return f"{base}_{side}"


def finger_bone_name(finger: str, segment: str, side: str) -> str:
    """Canonical name of a finger bone: ``index_02_l``; ``segment`` is "metacarpal" or 01..03."""
    return f"{finger}_{segment}_{side}"


def finger_joint_name(finger: str, joint: str, side: str) -> str:
    """Canonical name of a finger joint: ``index_base_l``; ``joint`` in base, j1, j2, tip."""
    return f"{finger}_{joint}_{side}"


def vertebra_bone_name(index: int) -> str:
    """Name of vertebra bone ``index`` (1-based from the pelvis): ``spine_01``."""
    return f"spine_{index:02d}"


def vertebra_joint_name(index: int) -> str:
    """Name of the joint at the top of vertebra ``index`` (1-based): ``vertebra_01``."""
    return f"vertebra_{index:02d}"


@dataclass(frozen=True)
class Topology:
    """The canonical skeleton for a given vertebra count, with or without fingers."""

    vertebrae: int = USER_VERTEBRAE
    clavicle_vertebra: int = USER_CLAVICLE_VERTEBRA
    fingers: bool = True
    _bones: tuple[Bone, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.vertebrae < 1:
            raise ValueError(f"a humanoid needs at least 1 vertebra, got {self.vertebrae}")
        if not 1 <= self.clavicle_vertebra <= self.vertebrae:
            raise ValueError(
                f"clavicle vertebra must be in 1..{self.vertebrae}, got {self.clavicle_vertebra}"
            )
        object.__setattr__(self, "_bones", tuple(self._build_bones()))

    def _build_bones(self) -> Iterator[Bone]:
        yield Bone("pelvis", None, "pelvis", "spine_root", BoneKind.PELVIS)
        below = "spine_root"
        parent = "pelvis"
        for k in range(1, self.vertebrae + 1):
            top = "skull_base" if k == self.vertebrae else vertebra_joint_name(k)
            name = vertebra_bone_name(k)
            yield Bone(name, parent, below, top, BoneKind.SPINE)
            below, parent = top, name
        yield Bone("head", parent, "skull_base", "head_top", BoneKind.HEAD)
        for side in SIDES:
            yield from self._arm(side)
        for side in SIDES:
            yield from self._leg(side)

    def _arm(self, side: str) -> Iterator[Bone]:
        s = side
        clavicle_parent = vertebra_bone_name(self.clavicle_vertebra)
        yield Bone(side_name("clavicle", s), clavicle_parent, self.clavicle_root,
                   side_name("shoulder", s), BoneKind.CLAVICLE, s)
        yield Bone(side_name("upperarm", s), side_name("clavicle", s), side_name("shoulder", s),
                   side_name("elbow", s), BoneKind.UPPER_ARM, s)
        yield Bone(side_name("forearm", s), side_name("upperarm", s), side_name("elbow", s),
                   side_name("wrist", s), BoneKind.FOREARM, s)
        yield Bone(side_name("hand", s), side_name("forearm", s), side_name("wrist", s),
                   side_name("hand_end", s), BoneKind.HAND, s)
        if not self.fingers:
            return
        for finger in FINGERS:
            meta = finger_bone_name(finger, "metacarpal", s)
            yield Bone(meta, side_name("hand", s), side_name("wrist", s),
                       finger_joint_name(finger, "base", s), BoneKind.METACARPAL, s, finger)
            joints = ("base", "j1", "j2", "tip")
            parent = meta
            for segment, (head, tail) in zip(FINGER_SEGMENTS, itertools.pairwise(joints),
                                             strict=True):
                name = finger_bone_name(finger, segment, s)
                yield Bone(name, parent, finger_joint_name(finger, head, s),
                           finger_joint_name(finger, tail, s), BoneKind.PHALANX, s, finger)
                parent = name

    def _leg(self, side: str) -> Iterator[Bone]:
        s = side
        yield Bone(side_name("thigh", s), "pelvis", side_name("hip", s), side_name("knee", s),
                   BoneKind.THIGH, s)
        yield Bone(side_name("shin", s), side_name("thigh", s), side_name("knee", s),
                   side_name("ankle", s), BoneKind.SHIN, s)
        yield Bone(side_name("foot", s), side_name("shin", s), side_name("ankle", s),
                   side_name("toe", s), BoneKind.FOOT, s)

    # ------------------------------------------------------------------------------ queries

    @property
    def bones(self) -> tuple[Bone, ...]:
        """All bones, parents before children."""
        return self._bones

    @cached_property
    def bone_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self._bones)

    @cached_property
    def bone_index(self) -> dict[str, int]:
        """Bone name -> position in :attr:`bones`."""
        return {b.name: i for i, b in enumerate(self._bones)}

    @cached_property
    def parent_indices(self) -> tuple[int, ...]:
        """Index of each bone's parent, -1 for the root."""
        index = self.bone_index
        return tuple(-1 if b.parent is None else index[b.parent] for b in self._bones)

    def bone(self, name: str) -> Bone:
        """The bone called ``name``; ``KeyError`` naming the topology otherwise."""
        try:
            return self._bones[self.bone_index[name]]
        except KeyError:
            raise KeyError(f"'{name}' is not a bone of {self.describe()}") from None

    @property
    def clavicle_root(self) -> str:
        """The joint the clavicles start from: the top of the clavicle vertebra."""
        if self.clavicle_vertebra == self.vertebrae:
            return "skull_base"
        return vertebra_joint_name(self.clavicle_vertebra)

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """Every joint, in order of first appearance (heads before tails)."""
        seen: dict[str, None] = {}
        for b in self._bones:
            seen.setdefault(b.head, None)
            seen.setdefault(b.tail, None)
        return tuple(seen)

    @cached_property
    def joint_owner(self) -> dict[str, tuple[int, bool]]:
        """Joint name -> (bone index, is_tail): the bone whose frame places the joint.

        A joint at a bone's head is its frame origin; a joint that is only ever a tail (a tip)
        is placed ``length`` along that bone's +Z."""
        owner: dict[str, tuple[int, bool]] = {}
        for i, b in enumerate(self._bones):
            owner.setdefault(b.head, (i, False))
        for i, b in enumerate(self._bones):
            owner.setdefault(b.tail, (i, True))
        return owner

    @cached_property
    def shortcut_bones(self) -> tuple[ShortcutBone, ...]:
        """Pelvis -> each hip, pelvis -> clavicle root, clavicle root -> skull base."""
        shortcuts = [ShortcutBone(side_name("pelvis_hip", s), "pelvis", side_name("hip", s))
                     for s in SIDES]
        if self.clavicle_root != "skull_base":
            shortcuts.append(ShortcutBone("pelvis_clavicle_root", "pelvis", self.clavicle_root))
            shortcuts.append(ShortcutBone("clavicle_root_skull", self.clavicle_root, "skull_base"))
        else:
            shortcuts.append(ShortcutBone("pelvis_clavicle_root", "pelvis", "skull_base"))
        return tuple(shortcuts)

    def bones_of_kind(self, *kinds: BoneKind) -> tuple[Bone, ...]:
        return tuple(b for b in self._bones if b.kind in kinds)

    @cached_property
    def spine_bone_names(self) -> tuple[str, ...]:
        """Vertebra bones from the pelvis up."""
        return tuple(vertebra_bone_name(k) for k in range(1, self.vertebrae + 1))

    def describe(self) -> str:
        fingers = "with fingers" if self.fingers else "without fingers"
        return (f"the canonical humanoid ({self.vertebrae} vertebrae, clavicles on vertebra "
                f"{self.clavicle_vertebra}, {fingers})")


USER_TOPOLOGY = Topology()
"""The topology of every user (performer) model."""
