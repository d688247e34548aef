"""Bone names matched one by one, for the slots a preset misses and rigs no preset knows: a
name reduced to its side and base words, the slot those words name, fingers by their depth."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from .humanoid import FINGER_SEGMENTS
from .rig_bones import RigBones

_STRIP_PREFIXES = re.compile(
    r"^(?:.*[:|])?(?:mixamorig\d*[:_])?(?:DEF-|ORG-|J_Bip_(?:C_)?|CC_Base_|Bip0*1[ _]?|"
    r"Armature[ _.]?)?", re.IGNORECASE)
_IGNORED = re.compile(r"twist|share|roll|helper|_ik|ik_|ctrl|mch|pole|target|nub|_end$|end$|"
                      r"bend|corrective|jiggle|breast|eye|jaw|teeth|tongue|facial|weapon|prop",
                      re.IGNORECASE)
_SIDE_PATTERNS = (
    (re.compile(r"^(left|right)", re.IGNORECASE), lambda m: m.group(1)[0].lower()),
    (re.compile(r"(left|right)$", re.IGNORECASE), lambda m: m.group(1)[0].lower()),
    (re.compile(r"^([LR])(?=[_. \-]|[A-Z])"), lambda m: m.group(1).lower()),
    (re.compile(r"[_. \-]([LlRr])$"), lambda m: m.group(1).lower()),
    (re.compile(r"[_. \-]([LlRr])(?=[_. \-])"), lambda m: m.group(1).lower()),
    (re.compile(r"(Left|Right)"), lambda m: m.group(1)[0].lower()),
)

_SYNONYMS: Mapping[str, tuple[str, ...]] = {
    "pelvis": ("pelvis", "hips", "hip", "sacrum"),
    "head": ("head",),
    "clavicle": ("clavicle", "shoulder", "collar", "collarbone"),
    "upperarm": ("upperarm", "arm", "uparm", "humerus", "bicep"),
    "forearm": ("forearm", "lowerarm", "loarm", "elbow", "radius"),
    "hand": ("hand", "wrist"),
    "thigh": ("thigh", "upleg", "upperleg", "femur"),
    "shin": ("calf", "shin", "leg", "lowerleg", "loleg", "knee", "tibia"),
    "foot": ("foot", "ankle"),
    "toe": ("toebase", "toe", "toes", "ball"),
}
_FINGER_WORDS: Mapping[str, tuple[str, ...]] = {
    "thumb": ("thumb",), "index": ("index", "pointer"), "middle": ("middle", "mid"),
    "ring": ("ring",), "pinky": ("pinky", "pinkie", "little", "small"),
}
_SEGMENT_WORDS = {"metacarpal": "0", "meta": "0", "palm": "0", "proximal": "1",
                  "intermediate": "2", "distal": "3"}


@dataclass(frozen=True)
class NameParts:
    """A bone name reduced for matching: its side ('l', 'r' or None) and its base words."""

    side: str | None
    base: str


def split_bone_name(name: str) -> NameParts:
    """Side and base of a rig bone name: ``mixamorig:LeftHandIndex1`` -> ('l', 'handindex1'),
    ``DEF-upper_arm.L`` -> ('l', 'upperarm'), ``CC_Base_L_Thigh`` -> ('l', 'thigh')."""
    stripped = _STRIP_PREFIXES.sub("", name)
    side = None
    for pattern, pick in _SIDE_PATTERNS:
        m = pattern.search(stripped)
        if m:
            side = pick(m)
            stripped = stripped[:m.start()] + " " + stripped[m.end():]
            break
    base = re.sub(r"[^a-z0-9]", "", stripped.lower())
    return NameParts(side, base)


def _slot_of(parts: NameParts) -> tuple[str, str | None, str | None] | None:
    """The slot a reduced name most likely fills (slot, side, finger), or None; fingers come
    back as ("finger", side, finger) and are ordered by the caller."""
    base = parts.base
    for finger, words in _FINGER_WORDS.items():
        for word in words:
            if word not in base:
                continue
            rest = base.replace(word, "", 1)
            for filler in ("hand", "finger"):
                rest = rest.replace(filler, "")
            for key, digit in _SEGMENT_WORDS.items():
                rest = rest.replace(key, digit)
            rest = re.sub(r"^f(?=\d|$)", "", rest)
            if re.fullmatch(r"\d*", rest):
                return ("finger", parts.side, finger)
    core = re.sub(r"\d+$", "", base)
    for slot, words in _SYNONYMS.items():
        if core in words:
            if slot in ("pelvis", "head"):
                return (slot, None, None)
            if parts.side is not None:
                return (slot, parts.side, None)
    return None


def _name_slots(bones: RigBones) -> dict[tuple[str, str | None, str | None], str]:
    """Slots found name by name, fingers ordered by their depth in the hierarchy."""
    found: dict[tuple[str, str | None, str | None], str] = {}
    fingers: dict[tuple[str | None, str], list[str]] = {}
    for name in bones.names:
        if _IGNORED.search(name):
            continue
        parts = split_bone_name(name)
        slot = _slot_of(parts)
        if slot is None:
            continue
        kind, side, finger = slot
        if kind == "finger":
            if side is not None and finger is not None:
                fingers.setdefault((side, finger), []).append(name)
            continue
        key = (kind, side, None)
        # Of several candidates keep the one nearest the root (upper_arm before its .001).
        if key not in found or bones.depth(name) < bones.depth(found[key]):
            found[key] = name
    for (side, finger), names in fingers.items():
        chain = sorted(names, key=bones.depth)
        has_meta = len(chain) >= 5 or _names_a_metacarpal(chain)
        if len(chain) == 4 and not has_meta:
            # three phalanges and a tip bone past the last (HandIndex1..4, index_04): the tip
            # is found as the last phalanx's child
            chain.pop()
        if has_meta:
            found[("metacarpal", side, finger)] = chain[0]
            chain = chain[1:]
        for segment, name in zip(FINGER_SEGMENTS, chain, strict=False):
            found[(segment, side, finger)] = name
    return found


def _names_a_metacarpal(chain: Sequence[str]) -> bool:
    """Whether the first of a finger's bones (ordered from the hand) is named as a
    metacarpal: ``meta``/``palm`` in it, or numbered 0 where the next is numbered 1."""
    if re.search(r"meta|palm", chain[0], re.IGNORECASE):
        return True
    digits = [re.findall(r"\d+", split_bone_name(n).base) for n in chain[:2]]
    return len(chain) >= 2 and all(digits) and (int(digits[0][-1]), int(digits[1][-1])) == (0, 1)


def _names_expected(key: tuple[str, str | None, str | None]) -> str:
    slot, side, _ = key
    words = "/".join(_SYNONYMS.get(slot, (slot,))[:3])
    where = {"l": "left ", "r": "right "}.get(side or "", "")
    return f"a {where}bone named like {words}"
