"""Which canonical part a mocap joint is, by its name.

The common conventions: CMU / MotionBuilder (``Hips``, ``LeftUpLeg``, ``LeftForeArm``,
``LeftHandIndex1``), MPFB / Unreal ``game_engine`` (``pelvis``, ``thigh_l``, ``lowerarm_l``,
``index_01_l``), Character Creator (``CC_Base_L_Thigh``), Mixamo (``mixamorig:LeftArm``),
Bandai Namco (``UpperArm_L``, ``LowerLeg_R``, ``Toes_L``) and Acclaim ASF as CMU and HDM05 name
their bones (``lhumerus``, ``lradius``, ``lwrist``, ``lhand``, ``lfemur``, ``ltibia``). A
skeleton whose names none of these know can be mapped by structure instead: :func:`find_joints`
takes such a mapper and calls it only for the parts the names left unfound.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence

from ..model.humanoid import FINGERS, SIDES

Part = tuple[str | None, str]
"""(side ``"l"``/``"r"`` or None, part): parts are clavicle, upperarm, forearm, hand, thigh,
shin, foot, toe, hips, pelvis, head and ``<finger><1..3>``."""

StructureMapper = Callable[[Sequence[str], Sequence[int], Mapping[Part, int]], Mapping[Part, int]]
"""Maps a skeleton by its hierarchy: (joint names, parents, the parts found by name) -> more
parts (joint indices). The rig mapper by structure plugs in here."""

REQUIRED_PARTS: tuple[Part, ...] = (
    *((s, p) for s in SIDES for p in ("upperarm", "forearm", "hand", "thigh", "shin", "foot")),
    (None, "head"))
"""What a clip needs to drive a body: both arms and legs down to the hands and feet, and the
head."""

_DROP = {"cc", "base", "mixamorig", "bip", "bip01", "def", "org", "j", "bip001"}
_PARTS = {
    "clavicle": "clavicle", "shoulder": "clavicle", "collar": "clavicle",
    "arm": "upperarm", "upperarm": "upperarm", "uparm": "upperarm",
    "forearm": "forearm", "lowerarm": "forearm",
    "hand": "hand", "wrist": "hand",
    "upleg": "thigh", "upperleg": "thigh", "thigh": "thigh",
    "leg": "shin", "lowerleg": "shin", "calf": "shin", "shin": "shin",
    "foot": "foot", "ankle": "foot",
    "toebase": "toe", "toe": "toe", "toes": "toe", "ball": "toe",
    "hips": "hips", "hip": "hips", "pelvis": "pelvis", "head": "head",
}
# Acclaim (CMU, HDM05): a side letter glued to the bone's name. ``wrist`` is the forearm's
# twist segment there (the hand bone is ``hand``), ``fingers`` and ``thumb`` single bones.
_ACCLAIM = {
    "clavicle": "clavicle", "humerus": "upperarm", "radius": "forearm", "hand": "hand",
    "femur": "thigh", "tibia": "shin", "foot": "foot", "toes": "toe",
}
_ACCLAIM_CENTRE = {"root": "hips", "head": "head"}
_ACCLAIM_IGNORED = {"wrist", "fingers", "thumb", "hipjoint"}


def canonical_part(name: str) -> Part | None:
    """(side or None, part) for a joint name, or None when it is not one a body uses (twist
    and helper bones, toes, facial bones)."""
    base = name.split(":")[-1].split("|")[-1]
    acclaim = _acclaim_part(base)
    if acclaim is not None:
        return acclaim or None
    words = re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", base)
    words = [w.lower() for w in words]
    if any(w in ("twist", "share", "roll", "end", "nub", "ik", "pole") for w in words):
        return None
    side = None
    kept = []
    for w in words:
        if w in ("l", "left"):
            side = "l"
        elif w in ("r", "right"):
            side = "r"
        elif w not in _DROP:
            kept.append(w)
    if not kept:
        return None
    digits = "".join(w for w in kept if w.isdigit()).lstrip("0")
    letters = "".join(w for w in kept if not w.isdigit())
    letters = {"mid": "middle", "handmid": "middle"}.get(letters, letters)
    for finger in FINGERS:
        if letters in (finger, "hand" + finger) and digits in ("1", "2", "3"):
            return side, f"{finger}{digits}"
    if digits and letters in ("arm", "leg", "foot", "hand"):
        return None
    part = _PARTS.get(letters)
    if part is None:
        return None
    return side, part


def _acclaim_part(base: str) -> Part | tuple[()] | None:
    """An Acclaim bone's part, ``()`` for an Acclaim bone no body uses, None when the name is
    not Acclaim's."""
    if base in _ACCLAIM_CENTRE:
        return None, _ACCLAIM_CENTRE[base]
    if len(base) > 1 and base[0] in "lr" and base[1:].islower():
        rest = base[1:]
        if rest in _ACCLAIM:
            return base[0], _ACCLAIM[rest]
        if rest in _ACCLAIM_IGNORED:
            return ()
    return None


def find_joints(names: Sequence[str], parents: Sequence[int],
                by_structure: StructureMapper | None = None) -> dict[Part, int]:
    """Each part's joint index, the first joint of a name taking it; ``by_structure`` is asked
    for what the names leave out of :data:`REQUIRED_PARTS` (it may not override a name)."""
    found: dict[Part, int] = {}
    for k, name in enumerate(names):
        key = canonical_part(name)
        if key is not None and key not in found:
            found[key] = k
    if by_structure is not None and any(p not in found for p in REQUIRED_PARTS):
        for part, joint in by_structure(names, parents, dict(found)).items():
            found.setdefault(part, int(joint))
    return found


def missing_parts(found: Mapping[Part, int]) -> list[str]:
    """The required parts ``found`` lacks, named ``upperarm_l``, ``head``, ..."""
    return [f"{p}_{s}" if s else p for s, p in REQUIRED_PARTS if (s, p) not in found]
