"""Rig presets: the bone-name tables of common humanoid rigs (MPFB / Unreal ``game_engine``,
Mixamo ``mixamorig:``, Rigify ``DEF-`` bones, VRM humanoids, CMU / MotionBuilder), the VRM
extension's humanoid table read as slots, and the share of a rig's bones each preset finds."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from .humanoid import FINGER_SEGMENTS
from .rig_bones import RigBones, _all_slots, _required_slots

PRESET_NAMES: tuple[str, ...] = ("mpfb", "mixamo", "rigify", "vrm", "cmu")
"""Every preset :func:`detect_rig` tries, in the order ties are broken."""

NAMES_PRESET = "names"
"""The preset name of a mapping found by name matching alone."""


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


def _preset_expected(preset: RigPreset) -> Callable[[tuple[str, str | None, str | None]], str]:
    def expected(key: tuple[str, str | None, str | None]) -> str:
        names = preset.names(*key)
        return f"a bone named '{names[0]}'" if names else "a bone"
    return expected


def preset_score(bones: RigBones, preset: str) -> float:
    """Share of the required bones (and, weighted less, of the optional ones) that ``preset``'s
    names find in ``bones``; in [0, 1]."""
    slots = _preset_slots(bones, PRESETS[preset])
    required = _required_slots()
    optional = [k for k in _all_slots() if k not in required]
    found_required = sum(k in slots for k in required) / len(required)
    found_optional = sum(k in slots for k in optional) / len(optional)
    return 0.9 * found_required + 0.1 * found_optional
