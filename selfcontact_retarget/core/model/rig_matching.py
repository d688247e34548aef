"""Matching an armature onto the canonical humanoid (bpy-free; ``blender/rig_mapping.py`` feeds
it an armature's bones).

A mapping assigns a rig bone to each canonical bone it can (``bone_map``: canonical -> rig).
:func:`detect_rig` scores every preset (``rig_presets``) on a rig's bone names and keeps the
best; bones a preset misses are then looked for name by name (``rig_names``,
:func:`match_by_names`), which also maps rigs no preset knows.

The spine is read from the hierarchy rather than from names: the vertebrae are the bones between
the pelvis and the head, so a rig with any number of spine and neck bones maps (at least one is
needed). The clavicles' vertebra is the spine bone they hang from. Fingers are all or nothing:
a rig that lacks some finger bones maps without fingers (they are then not retargeted).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

from .humanoid import (
    FINGER_SEGMENTS,
    FINGERS,
    SIDES,
    Topology,
    finger_bone_name,
    finger_joint_name,
    vertebra_bone_name,
)
from .rig_bones import (
    FINGER_SLOTS,
    LIMB_SLOTS,
    TOE_SLOT,
    RigBones,
    RigMapping,
    _all_slots,
    _required_slots,
    canonical_of_slot,
)
from .rig_names import _name_slots, _names_expected
from .rig_presets import (
    NAMES_PRESET,
    PRESET_NAMES,
    PRESETS,
    _preset_expected,
    _preset_slots,
    preset_score,
    vrm_humanoid_to_slots,
)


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
