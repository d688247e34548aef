"""Rig presets: bone-name tables of common humanoid rigs, and matching an armature onto the
canonical humanoid (bpy-free; ``blender/rig_mapping.py`` feeds it an armature's bones).

A mapping assigns a rig bone to each canonical bone it can (``bone_map``: canonical -> rig).
Presets know the names used by MPFB / Unreal ``game_engine`` rigs, Mixamo (``mixamorig:``),
Rigify deform bones (``DEF-``), VRM humanoids (VRoid names, or the VRM extension's own humanoid
table) and CMU / MotionBuilder skeletons. :func:`detect_rig` scores every preset on a rig's bone
names and keeps the best; bones a preset misses are then looked for name by name
(:func:`match_by_names`), which also maps rigs no preset knows.

The spine is read from the hierarchy rather than from names: the vertebrae are the bones between
the pelvis and the head, so a rig with any number of spine and neck bones maps (at least one is
needed). The clavicles' vertebra is the spine bone they hang from. Fingers are all or nothing:
a rig that lacks some finger bones maps without fingers (they are then not retargeted).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

from .humanoid import (
    FINGER_SEGMENTS,
    FINGERS,
    SIDES,
    Topology,
    finger_bone_name,
    finger_joint_name,
    side_name,
    vertebra_bone_name,
)

PRESET_NAMES: tuple[str, ...] = ("mpfb", "mixamo", "rigify", "vrm", "cmu")
"""Every preset :func:`detect_rig` tries, in the order ties are broken."""

NAMES_PRESET = "names"
"""The preset name of a mapping found by name matching alone."""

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


# -------------------------------------------------------------------------------- presets


@dataclass(frozen=True)
class RigPreset:
    """A naming scheme: ``slot_names(slot, side, finger)`` gives the rig names to look for.

    Slots are ``pelvis`` and ``head`` (no side), the per-side :data:`LIMB_SLOTS` and ``toe``,
    and per side and finger the :data:`FINGER_SLOTS`. ``prefix`` is a regular expression a
    rig's names may start with (``mixamorig:``); it is stripped before the tables are read."""

    name: str
    label: str
    names: Callable[[str, str | None, str | None], tuple[str, ...]]
    prefix: str = ""

    def strip(self, bone: str) -> str | None:
        """``bone`` without this preset's prefix; None when the preset needs one it lacks."""
        if not self.prefix:
            return bone
        m = re.match(self.prefix, bone)
        return bone[m.end():] if m else None


def _ue_names(slot: str, side: str | None, finger: str | None) -> tuple[str, ...]:
    s = side or ""
    table = {"pelvis": ("pelvis",), "head": ("head",), "clavicle": (f"clavicle_{s}",),
             "upperarm": (f"upperarm_{s}",), "forearm": (f"lowerarm_{s}",),
             "hand": (f"hand_{s}",), "thigh": (f"thigh_{s}",), "shin": (f"calf_{s}",),
             "foot": (f"foot_{s}",), "toe": (f"ball_{s}",)}
    if finger is not None:
        return (f"{finger}_{slot}_{s}",)
    return table[slot]


_MIXAMO_FINGERS = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring",
                   "pinky": "Pinky"}


def _mixamo_names(slot: str, side: str | None, finger: str | None) -> tuple[str, ...]:
    big = {"l": "Left", "r": "Right"}.get(side or "", "")
    if finger is not None:
        if slot == "metacarpal":
            return ()
        return (f"{big}Hand{_MIXAMO_FINGERS[finger]}{int(slot)}",)
    table = {"pelvis": ("Hips",), "head": ("Head",), "clavicle": (f"{big}Shoulder",),
             "upperarm": (f"{big}Arm",), "forearm": (f"{big}ForeArm",),
             "hand": (f"{big}Hand",), "thigh": (f"{big}UpLeg",), "shin": (f"{big}Leg",),
             "foot": (f"{big}Foot",), "toe": (f"{big}ToeBase",)}
    return table[slot]


def _rigify_names(slot: str, side: str | None, finger: str | None) -> tuple[str, ...]:
    x = (side or "").upper()
    if finger is not None:
        if finger == "thumb":
            return () if slot == "metacarpal" else (f"DEF-thumb.{slot}.{x}",)
        if slot == "metacarpal":
            palm = {"index": "01", "middle": "02", "ring": "03", "pinky": "04"}[finger]
            return (f"DEF-palm.{palm}.{x}",)
        return (f"DEF-f_{finger}.{slot}.{x}",)
    table = {"pelvis": ("DEF-spine",), "head": ("DEF-spine.006", "DEF-head"),
             "clavicle": (f"DEF-shoulder.{x}",), "upperarm": (f"DEF-upper_arm.{x}",),
             "forearm": (f"DEF-forearm.{x}",), "hand": (f"DEF-hand.{x}",),
             "thigh": (f"DEF-thigh.{x}",), "shin": (f"DEF-shin.{x}",),
             "foot": (f"DEF-foot.{x}",), "toe": (f"DEF-toe.{x}",)}
    return table[slot]


_VROID_FINGERS = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring",
                  "pinky": "Little"}


def _vroid_names(slot: str, side: str | None, finger: str | None) -> tuple[str, ...]:
    x = (side or "").upper()
    if finger is not None:
        if slot == "metacarpal":
            return ()
        return (f"J_Bip_{x}_{_VROID_FINGERS[finger]}{int(slot)}",)
    table = {"pelvis": ("J_Bip_C_Hips",), "head": ("J_Bip_C_Head",),
             "clavicle": (f"J_Bip_{x}_Shoulder",), "upperarm": (f"J_Bip_{x}_UpperArm",),
             "forearm": (f"J_Bip_{x}_LowerArm",), "hand": (f"J_Bip_{x}_Hand",),
             "thigh": (f"J_Bip_{x}_UpperLeg",), "shin": (f"J_Bip_{x}_LowerLeg",),
             "foot": (f"J_Bip_{x}_Foot",), "toe": (f"J_Bip_{x}_ToeBase",)}
    return table[slot]


def _cmu_names(slot: str, side: str | None, finger: str | None) -> tuple[str, ...]:
    # MotionBuilder names are Mixamo's without the prefix; CMU's BVH adds LowerBack / Neck1
    # to the spine (read from the hierarchy) and names a partial hand (LThumb, LeftHandIndex1).
    return _mixamo_names(slot, side, finger)


PRESETS: Mapping[str, RigPreset] = {
    "mpfb": RigPreset("mpfb", "MPFB / Unreal game_engine", _ue_names),
    "mixamo": RigPreset("mixamo", "Mixamo", _mixamo_names, prefix=r"mixamorig\d*[:_]"),
    "rigify": RigPreset("rigify", "Rigify (DEF- bones)", _rigify_names),
    "vrm": RigPreset("vrm", "VRM humanoid", _vroid_names),
    "cmu": RigPreset("cmu", "CMU / MotionBuilder", _cmu_names),
}

VRM_HUMANOID_SLOTS: Mapping[str, tuple[str, str | None, str | None]] = {
    "hips": ("pelvis", None, None), "head": ("head", None, None),
    **{f"{big}{part}": (slot, side, None)
       for side, big in (("l", "left"), ("r", "right"))
       for slot, part in (("clavicle", "Shoulder"), ("upperarm", "UpperArm"),
                          ("forearm", "LowerArm"), ("hand", "Hand"), ("thigh", "UpperLeg"),
                          ("shin", "LowerLeg"), ("foot", "Foot"), ("toe", "Toes"))},
}
"""VRM humanoid bone names (both VRM 0.x and 1.0) -> (slot, side, finger); fingers below."""

_VRM_FINGER_PARTS = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring",
                     "pinky": "Little"}


def vrm_humanoid_to_slots(humanoid: Mapping[str, str]) -> dict[tuple[str, str | None,
                                                                     str | None], str]:
    """Slots from a VRM humanoid table (humanoid bone name -> rig bone name), as the VRM
    add-on stores it. VRM 1.0 thumbs are Metacarpal/Proximal/Distal and VRM 0.x thumbs
    Proximal/Intermediate/Distal: either way the three become thumb segments 01..03."""
    out: dict[tuple[str, str | None, str | None], str] = {}
    for human, bone in humanoid.items():
        if not bone:
            continue
        if human in VRM_HUMANOID_SLOTS:
            out[VRM_HUMANOID_SLOTS[human]] = bone
    for side, big in (("l", "left"), ("r", "right")):
        for finger, part in _VRM_FINGER_PARTS.items():
            order = ("Metacarpal", "Proximal", "Intermediate", "Distal")
            present = [humanoid[f"{big}{part}{o}"] for o in order
                       if humanoid.get(f"{big}{part}{o}")]
            if finger != "thumb" and humanoid.get(f"{big}{part}Metacarpal"):
                out[("metacarpal", side, finger)] = present.pop(0)
            for segment, bone in zip(FINGER_SEGMENTS, present[-3:], strict=False):
                out[(segment, side, finger)] = bone
    return out


# ------------------------------------------------------------------------- name matching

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


# -------------------------------------------------------------------------------- mapping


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


def _preset_slots(bones: RigBones, preset: RigPreset) -> dict[tuple[str, str | None,
                                                                   str | None], str]:
    stripped: dict[str, str] = {}
    for name in bones.names:
        s = preset.strip(name)
        if s is not None:
            stripped.setdefault(s, name)
    found: dict[tuple[str, str | None, str | None], str] = {}
    for key in _all_slots():
        for candidate in preset.names(*key):
            if candidate in stripped:
                found[key] = stripped[candidate]
                break
    return found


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


def _common_ancestor(bones: RigBones, names: Sequence[str]) -> str | None:
    chains = [[n, *bones.ancestors(n)] for n in names]
    for candidate in chains[0]:
        if all(candidate in c for c in chains[1:]):
            return candidate
    return None


def build_mapping(bones: RigBones, preset: str, score: float,
                   slots: Mapping[tuple[str, str | None, str | None], str],
                   notes: list[str], expected: Callable[[tuple[str, str | None, str | None]],
                                                        str],
                   spine: Sequence[str] | None = None) -> RigMapping:
    """Canonical bone map and topology from filled slots. The spine is every bone between the
    pelvis and the head, or ``spine`` (an edited choice) when those bones lie on that chain,
    in order from the pelvis up."""
    bone_map: dict[str, str] = {}
    unmapped: list[str] = []
    for key in _required_slots():
        if key not in slots:
            unmapped.append(f"{canonical_of_slot(*key)} (expected {expected(key)})")
    pelvis, head = slots.get(("pelvis", None, None)), slots.get(("head", None, None))
    thighs = [slots[("thigh", s, None)] for s in SIDES if ("thigh", s, None) in slots]
    vertebrae: list[str] = []
    if head is not None:
        head_chain = bones.ancestors(head)
        if pelvis is not None and pelvis not in head_chain and thighs:
            # The named pelvis does not carry the spine (a hip root above a pelvis that only
            # carries the legs): the bone that carries both is the pelvis.
            lca = _common_ancestor(bones, [head, *thighs])
            if lca is not None:
                notes.append(f"pelvis: '{pelvis}' does not carry the spine; using '{lca}'")
                pelvis = lca
        if pelvis is not None and pelvis in head_chain:
            vertebrae = list(reversed(head_chain[:head_chain.index(pelvis)]))
            if spine:
                if [b for b in vertebrae if b in spine] == list(spine):
                    vertebrae = list(spine)
                else:
                    notes.append(f"spine: {list(spine)} are not, in order, bones between "
                                 f"'{pelvis}' and '{head}'; using {vertebrae}")
            if not vertebrae:
                unmapped.append(f"spine_01 (expected at least one spine bone between "
                                f"'{pelvis}' and '{head}')")
        elif pelvis is not None:
            unmapped.append(f"spine_01 (expected the head '{head}' to hang from the pelvis "
                            f"'{pelvis}' through the spine)")
    if pelvis is not None:
        bone_map["pelvis"] = pelvis
    if head is not None:
        bone_map["head"] = head
    for k, name in enumerate(vertebrae, start=1):
        bone_map[vertebra_bone_name(k)] = name
    for side in SIDES:
        for slot in LIMB_SLOTS:
            if (slot, side, None) in slots:
                bone_map[canonical_of_slot(slot, side, None)] = slots[(slot, side, None)]
    # Fingers: all five on both hands, or none.
    finger_keys = [(seg, side, finger) for side in SIDES for finger in FINGERS
                   for seg in FINGER_SEGMENTS]
    have_fingers = all(k in slots for k in finger_keys)
    if have_fingers:
        for side in SIDES:
            for finger in FINGERS:
                for seg in FINGER_SLOTS:
                    if (seg, side, finger) in slots:
                        bone_map[finger_bone_name(finger, seg, side)] = slots[(seg, side, finger)]
    elif any(k in slots for k in finger_keys):
        lacking = [canonical_of_slot(*k) for k in finger_keys if k not in slots]
        notes.append(f"fingers are not retargeted: {len(lacking)} finger bones are missing "
                     f"(first: {lacking[0]})")
    toes = {side: slots[(TOE_SLOT, side, None)] for side in SIDES
            if (TOE_SLOT, side, None) in slots}
    topology = None
    if vertebrae and not unmapped:
        clavicle_vertebra = len(vertebrae)
        for side in SIDES:
            arm = slots.get(("clavicle", side, None)) or slots.get(("upperarm", side, None))
            if arm is None:
                continue
            for ancestor in bones.ancestors(arm):
                if ancestor in vertebrae:
                    clavicle_vertebra = vertebrae.index(ancestor) + 1
                    break
            break
        topology = Topology(vertebrae=len(vertebrae), clavicle_vertebra=clavicle_vertebra,
                            fingers=have_fingers)
    # A last phalanx with one child, a leaf, has a tip bone: its head is the rig's fingertip.
    tips = {}
    for side in SIDES:
        for finger in FINGERS if have_fingers else ():
            last = slots[("03", side, finger)]
            below = bones.children(last)
            if len(below) == 1 and not bones.children(below[0]):
                tips[finger_joint_name(finger, "tip", side)] = below[0]
    rig_names = list(bone_map.values())
    dupes = sorted({n for n in rig_names if rig_names.count(n) > 1})
    if dupes:
        unmapped.append(f"rig bone '{dupes[0]}' is mapped to several canonical bones "
                        f"({', '.join(c for c, r in bone_map.items() if r == dupes[0])})")
        topology = None
    return RigMapping(preset, score, bone_map, topology, tuple(unmapped), toes, tuple(notes),
                      tips)


def _preset_expected(preset: RigPreset) -> Callable[[tuple[str, str | None, str | None]], str]:
    def expected(key: tuple[str, str | None, str | None]) -> str:
        names = preset.names(*key)
        return f"a bone named '{names[0]}'" if names else "a bone"
    return expected


def _names_expected(key: tuple[str, str | None, str | None]) -> str:
    slot, side, _ = key
    words = "/".join(_SYNONYMS.get(slot, (slot,))[:3])
    where = {"l": "left ", "r": "right "}.get(side or "", "")
    return f"a {where}bone named like {words}"


def preset_score(bones: RigBones, preset: str) -> float:
    """Share of the required bones (and, weighted less, of the optional ones) that ``preset``'s
    names find in ``bones``; in [0, 1]."""
    slots = _preset_slots(bones, PRESETS[preset])
    required = _required_slots()
    optional = [k for k in _all_slots() if k not in required]
    found_required = sum(k in slots for k in required) / len(required)
    found_optional = sum(k in slots for k in optional) / len(optional)
    return 0.9 * found_required + 0.1 * found_optional


def match_preset(bones: RigBones, preset: str, fill_by_names: bool = True) -> RigMapping:
    """Map ``bones`` with ``preset``'s names; slots it misses are looked for by name."""
    if preset not in PRESETS:
        raise ValueError(f"unknown rig preset '{preset}' (expected one of "
                         f"{', '.join(PRESET_NAMES)} or 'auto')")
    p = PRESETS[preset]
    slots = _preset_slots(bones, p)
    notes: list[str] = []
    if fill_by_names:
        by_name = _name_slots(bones)
        used = set(slots.values())
        for key, name in by_name.items():
            if key not in slots and name not in used:
                slots[key] = name
                used.add(name)
                notes.append(f"{canonical_of_slot(*key)}: '{name}' found by name")
    return build_mapping(bones, preset, preset_score(bones, preset), slots, notes,
                          _preset_expected(p))


def match_by_names(bones: RigBones) -> RigMapping:
    """Map ``bones`` by matching their names one by one (no preset)."""
    return build_mapping(bones, NAMES_PRESET, 0.0, _name_slots(bones), [], _names_expected)


def match_vrm_humanoid(bones: RigBones, humanoid: Mapping[str, str]) -> RigMapping:
    """Map from a VRM humanoid table (humanoid bone name -> rig bone name)."""
    slots = {k: v for k, v in vrm_humanoid_to_slots(humanoid).items() if v in bones.index}
    missing = sorted(v for v in vrm_humanoid_to_slots(humanoid).values() if v not in bones.index)
    notes = [f"VRM humanoid names bone '{missing[0]}', which the armature lacks"] if missing else []
    return build_mapping(bones, "vrm", 1.0, slots, notes,
                          lambda key: "the VRM humanoid bone for it")


def detect_rig(bones: RigBones, preset: str = "auto",
               vrm_humanoid: Mapping[str, str] | None = None) -> RigMapping:
    """Map an armature's bones; ``preset`` 'auto' scores every preset and keeps the best.

    With a VRM humanoid table (from the VRM extension's data) and ``preset`` auto or vrm, that
    table is used. When no preset's names find at least half the required bones, the rig is
    matched by names alone (preset 'names')."""
    if not bones.names:
        raise ValueError("the armature has no bones; expected a humanoid rig")
    if vrm_humanoid and preset in ("auto", "vrm"):
        mapping = match_vrm_humanoid(bones, vrm_humanoid)
        if mapping.complete or preset == "vrm":
            return mapping
    if preset != "auto":
        return match_preset(bones, preset)
    scores = {name: preset_score(bones, name) for name in PRESET_NAMES}
    best = max(PRESET_NAMES, key=lambda n: (scores[n], -PRESET_NAMES.index(n)))
    if scores[best] < 0.45:
        by_names = match_by_names(bones)
        return replace(by_names, score=scores[best],
                       notes=(f"no preset fits (best: {best}, score {scores[best]:.2f}); "
                              "bones matched by name", *by_names.notes))
    return match_preset(bones, best)


def mapping_from_bone_map(bones: RigBones, bone_map: Mapping[str, str], preset: str,
                          score: float = 1.0) -> RigMapping:
    """A mapping from an edited canonical -> rig table (the panel's per-bone edits).

    Spine entries are kept when they are bones between the mapped pelvis and head, in order
    (so a neck twist bone can be left out), else the spine is re-read from that chain; entries
    naming bones the armature lacks are reported as unmapped."""
    slots: dict[tuple[str, str | None, str | None], str] = {}
    notes: list[str] = []
    lacking: list[str] = []
    reverse = {canonical_of_slot(*k): k for k in _all_slots()}
    spine: dict[int, str] = {}
    for canonical, rig in bone_map.items():
        if not rig:
            continue
        if rig not in bones.index:
            lacking.append(f"{canonical} (mapped to '{rig}', which the armature lacks)")
            continue
        if canonical in reverse:
            slots[reverse[canonical]] = rig
        elif re.fullmatch(r"spine_\d\d", canonical):
            spine[int(canonical[-2:])] = rig
    # Spine rows in order; an emptied row drops that bone from the spine.
    chosen = [spine[k] for k in sorted(spine)]
    mapping = build_mapping(bones, preset, score, slots, notes, _names_expected, chosen)
    if lacking:
        unmapped = tuple(u for u in mapping.unmapped
                         if not any(u.startswith(c.split(" ")[0] + " ") for c in lacking))
        return replace(mapping, topology=None, unmapped=(*lacking, *unmapped))
    return mapping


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
