"""Body regions of a skin: which canonical bones each region gathers, and which regions a hand
or an arm may be measured against.

A skin vertex belongs to the region of the canonical bone with the largest weight on it. The
regions are coarse on purpose (a contact is between a hand and the torso, not between a
fingertip and the third vertebra); the dominant bone itself stays with each vertex, so a
fingertip's own vertices can still be told apart.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .humanoid import SIDES, BoneKind, Topology, side_name

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_LIMBS = ("upperarm", "forearm", "hand", "fingers", "thigh", "shin", "foot")
REGIONS: tuple[str, ...] = ("torso", "head", *(side_name(limb, s) for s in SIDES
                                               for limb in _LIMBS))
"""Every region, in the order their indices follow."""

REGION_INDEX = {name: i for i, name in enumerate(REGIONS)}

ARM_PARTS = ("upperarm", "forearm", "hand", "fingers")
"""One side's arm, from the shoulder: what that side's hand and forearm never sink into."""

MEASURED_PARTS = ("forearm", "hand", "fingers")
"""The parts whose vertices the penetration measures take (the upper arm meets the torso at
the shoulder and in the armpit, where skin on skin is no penetration)."""

_KIND_PART = {BoneKind.CLAVICLE: None, BoneKind.UPPER_ARM: "upperarm",
              BoneKind.FOREARM: "forearm", BoneKind.HAND: "hand", BoneKind.METACARPAL: "hand",
              BoneKind.PHALANX: "fingers", BoneKind.THIGH: "thigh", BoneKind.SHIN: "shin",
              BoneKind.FOOT: "foot"}

_PRIORITY = {"fingers": 4, "hand": 3, "forearm": 2, "upperarm": 1}


def bone_regions(topology: Topology) -> IntArray:
    """The region index (B + 1,) of each canonical bone of ``topology``, and last of the
    "static" bone (rig bones that follow no canonical bone: the torso)."""
    out = []
    for bone in topology.bones:
        if bone.kind is BoneKind.HEAD or (bone.kind is BoneKind.SPINE
                                          and bone.name == topology.spine_bone_names[-1]
                                          and topology.vertebrae > 2):
            out.append(REGION_INDEX["head"])  # the head, and the neck's vertebra
            continue
        part = _KIND_PART.get(bone.kind)
        out.append(REGION_INDEX["torso"] if part is None
                   else REGION_INDEX[side_name(part, bone.side or "l")])
    out.append(REGION_INDEX["torso"])
    return np.array(out, dtype=np.int64)


def region_priority() -> NDArray[np.float64]:
    """Per region (R,): which of a triangle's vertices names its region (the most distal part
    of an arm first), for :func:`.geometry.skin.triangle_labels`."""
    return np.array([_PRIORITY.get(name.rsplit("_", 1)[0], 0) for name in REGIONS],
                    dtype=np.float64)


def region_limbs() -> IntArray:
    """Per region (R,): the region that stands for its whole limb, an arm's upper arm or a
    leg's thigh (the torso and the head their own): a touch on a knee may lie on the thigh's
    skin or the shin's."""
    first = {**{p: ARM_PARTS[0] for p in ARM_PARTS}, **{p: "thigh" for p in _LIMBS[4:]}}
    out = []
    for name in REGIONS:
        part, _, side = name.rpartition("_")
        out.append(REGION_INDEX[side_name(first[part], side)] if part in first
                   else REGION_INDEX[name])
    return np.array(out, dtype=np.int64)


def regions_mask(names: tuple[str, ...] | list[str]) -> BoolArray:
    """A mask (R,) choosing the named regions."""
    mask = np.zeros(len(REGIONS), dtype=bool)
    for n in names:
        mask[REGION_INDEX[n]] = True
    return mask


def arm_regions(side: str, parts: tuple[str, ...] = ARM_PARTS) -> tuple[str, ...]:
    return tuple(side_name(p, side) for p in parts)


def body_without_arm(side: str) -> BoolArray:
    """The regions (R,) a hand or forearm of ``side`` can sink into: all but its own arm."""
    return ~regions_mask(arm_regions(side))


__all__ = ["ARM_PARTS", "MEASURED_PARTS", "REGIONS", "REGION_INDEX", "arm_regions",
           "body_without_arm", "bone_regions", "region_priority", "regions_mask"]
