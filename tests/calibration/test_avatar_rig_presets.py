"""Rig presets and matching (core/model/rig_*.py): every preset detected from its own names
without help, the spine read from the hierarchy, fingers all-or-nothing, name-by-name matching
of an unknown rig, VRM humanoid tables, and messages that name what is missing."""

from __future__ import annotations

import pytest

from selfcontact_retarget.core.model.rig_bones import RigBones, slot_names
from selfcontact_retarget.core.model.rig_matching import (
    detect_rig,
    mapping_from_bone_map,
    match_preset,
)
from selfcontact_retarget.core.model.rig_names import split_bone_name
from selfcontact_retarget.core.model.rig_presets import NAMES_PRESET, PRESET_NAMES, preset_score

# ------------------------------------------------------------------------------ rig builders

FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def ue_rig(spine=("spine_01", "spine_02", "spine_03"), neck=("neck_01",), fingers=True,
           metacarpals=False, root="Root") -> RigBones:
    """An MPFB / Unreal game_engine rig: names and hierarchy as MPFB writes them."""
    pairs: list[tuple[str, str | None]] = [(root, None), ("pelvis", root)]
    parent = "pelvis"
    for name in (*spine, *neck):
        pairs.append((name, parent))
        parent = name
    pairs.append(("head", parent))
    chest = spine[-1]
    for s in ("l", "r"):
        pairs += [(f"clavicle_{s}", chest), (f"upperarm_{s}", f"clavicle_{s}"),
                  (f"lowerarm_{s}", f"upperarm_{s}"), (f"hand_{s}", f"lowerarm_{s}"),
                  (f"upperarm_twist_01_{s}", f"upperarm_{s}")]
        if fingers:
            for f in FINGERS:
                parent = f"hand_{s}"
                if metacarpals and f != "thumb":
                    pairs.append((f"{f}_metacarpal_{s}", parent))
                    parent = f"{f}_metacarpal_{s}"
                for k in ("01", "02", "03"):
                    pairs.append((f"{f}_{k}_{s}", parent))
                    parent = f"{f}_{k}_{s}"
        pairs += [(f"thigh_{s}", "pelvis"), (f"calf_{s}", f"thigh_{s}"),
                  (f"foot_{s}", f"calf_{s}"), (f"ball_{s}", f"foot_{s}")]
    return RigBones.from_parent_names(pairs)


def mixamo_rig(prefix="mixamorig:") -> RigBones:
    p = prefix
    pairs: list[tuple[str, str | None]] = [(f"{p}Hips", None), (f"{p}Spine", f"{p}Hips"),
                                           (f"{p}Spine1", f"{p}Spine"),
                                           (f"{p}Spine2", f"{p}Spine1"),
                                           (f"{p}Neck", f"{p}Spine2"), (f"{p}Head", f"{p}Neck"),
                                           (f"{p}HeadTop_End", f"{p}Head")]
    for side in ("Left", "Right"):
        pairs += [(f"{p}{side}Shoulder", f"{p}Spine2"),
                  (f"{p}{side}Arm", f"{p}{side}Shoulder"),
                  (f"{p}{side}ForeArm", f"{p}{side}Arm"),
                  (f"{p}{side}Hand", f"{p}{side}ForeArm")]
        for f in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            parent = f"{p}{side}Hand"
            for k in (1, 2, 3, 4):
                pairs.append((f"{p}{side}Hand{f}{k}", parent))
                parent = f"{p}{side}Hand{f}{k}"
        pairs += [(f"{p}{side}UpLeg", f"{p}Hips"), (f"{p}{side}Leg", f"{p}{side}UpLeg"),
                  (f"{p}{side}Foot", f"{p}{side}Leg"),
                  (f"{p}{side}ToeBase", f"{p}{side}Foot"),
                  (f"{p}{side}Toe_End", f"{p}{side}ToeBase")]
    return RigBones.from_parent_names(pairs)


def rigify_rig() -> RigBones:
    pairs: list[tuple[str, str | None]] = [("root", None), ("DEF-spine", "root")]
    parent = "DEF-spine"
    for k in range(1, 7):
        pairs.append((f"DEF-spine.{k:03d}", parent))
        parent = f"DEF-spine.{k:03d}"
    for x in ("L", "R"):
        pairs += [(f"DEF-shoulder.{x}", "DEF-spine.003"),
                  (f"DEF-upper_arm.{x}", f"DEF-shoulder.{x}"),
                  (f"DEF-upper_arm.{x}.001", f"DEF-upper_arm.{x}"),
                  (f"DEF-forearm.{x}", f"DEF-upper_arm.{x}.001"),
                  (f"DEF-forearm.{x}.001", f"DEF-forearm.{x}"),
                  (f"DEF-hand.{x}", f"DEF-forearm.{x}.001")]
        for f, palm in (("index", "01"), ("middle", "02"), ("ring", "03"), ("pinky", "04")):
            pairs.append((f"DEF-palm.{palm}.{x}", f"DEF-hand.{x}"))
            parent = f"DEF-palm.{palm}.{x}"
            for k in ("01", "02", "03"):
                pairs.append((f"DEF-f_{f}.{k}.{x}", parent))
                parent = f"DEF-f_{f}.{k}.{x}"
        parent = f"DEF-hand.{x}"
        for k in ("01", "02", "03"):
            pairs.append((f"DEF-thumb.{k}.{x}", parent))
            parent = f"DEF-thumb.{k}.{x}"
        pairs += [(f"DEF-thigh.{x}", "DEF-spine"), (f"DEF-thigh.{x}.001", f"DEF-thigh.{x}"),
                  (f"DEF-shin.{x}", f"DEF-thigh.{x}.001"),
                  (f"DEF-shin.{x}.001", f"DEF-shin.{x}"),
                  (f"DEF-foot.{x}", f"DEF-shin.{x}.001"), (f"DEF-toe.{x}", f"DEF-foot.{x}")]
    return RigBones.from_parent_names(pairs)


def vroid_rig() -> RigBones:
    pairs: list[tuple[str, str | None]] = [("Root", None), ("J_Bip_C_Hips", "Root"),
                                           ("J_Bip_C_Spine", "J_Bip_C_Hips"),
                                           ("J_Bip_C_Chest", "J_Bip_C_Spine"),
                                           ("J_Bip_C_UpperChest", "J_Bip_C_Chest"),
                                           ("J_Bip_C_Neck", "J_Bip_C_UpperChest"),
                                           ("J_Bip_C_Head", "J_Bip_C_Neck")]
    for x in ("L", "R"):
        pairs += [(f"J_Bip_{x}_Shoulder", "J_Bip_C_UpperChest"),
                  (f"J_Bip_{x}_UpperArm", f"J_Bip_{x}_Shoulder"),
                  (f"J_Bip_{x}_LowerArm", f"J_Bip_{x}_UpperArm"),
                  (f"J_Bip_{x}_Hand", f"J_Bip_{x}_LowerArm")]
        for f in ("Thumb", "Index", "Middle", "Ring", "Little"):
            parent = f"J_Bip_{x}_Hand"
            for k in (1, 2, 3):
                pairs.append((f"J_Bip_{x}_{f}{k}", parent))
                parent = f"J_Bip_{x}_{f}{k}"
        pairs += [(f"J_Bip_{x}_UpperLeg", "J_Bip_C_Hips"),
                  (f"J_Bip_{x}_LowerLeg", f"J_Bip_{x}_UpperLeg"),
                  (f"J_Bip_{x}_Foot", f"J_Bip_{x}_LowerLeg"),
                  (f"J_Bip_{x}_ToeBase", f"J_Bip_{x}_Foot")]
    return RigBones.from_parent_names(pairs)


def cmu_rig() -> RigBones:
    """The CMU BVH skeleton: LowerBack / Spine / Spine1 / Neck / Neck1, hip joints between the
    hips and the legs, and a partial hand (no full fingers)."""
    pairs: list[tuple[str, str | None]] = [("Hips", None), ("LowerBack", "Hips"),
                                           ("Spine", "LowerBack"), ("Spine1", "Spine"),
                                           ("Neck", "Spine1"), ("Neck1", "Neck"),
                                           ("Head", "Neck1")]
    for side, short in (("Left", "L"), ("Right", "R")):
        pairs += [(f"{side}Shoulder", "Spine1"), (f"{side}Arm", f"{side}Shoulder"),
                  (f"{side}ForeArm", f"{side}Arm"), (f"{side}Hand", f"{side}ForeArm"),
                  (f"{side}FingerBase", f"{side}Hand"),
                  (f"{side}HandIndex1", f"{side}FingerBase"), (f"{short}Thumb", f"{side}Hand"),
                  (f"{short}HipJoint", "Hips"), (f"{side}UpLeg", f"{short}HipJoint"),
                  (f"{side}Leg", f"{side}UpLeg"), (f"{side}Foot", f"{side}Leg"),
                  (f"{side}ToeBase", f"{side}Foot")]
    return RigBones.from_parent_names(pairs)


def character_creator_rig() -> RigBones:
    """A rig no preset knows (Character Creator names, as in the CMU clip re-targeted to CC):
    a hip root above a pelvis that carries only the legs, twist and share bones, fingers."""
    b = "CC_Base_"
    pairs: list[tuple[str, str | None]] = [(f"{b}Hip", None), (f"{b}Pelvis", f"{b}Hip"),
                                           (f"{b}Waist", f"{b}Hip"),
                                           (f"{b}Spine01", f"{b}Waist"),
                                           (f"{b}Spine02", f"{b}Spine01"),
                                           (f"{b}NeckTwist01", f"{b}Spine02"),
                                           (f"{b}NeckTwist02", f"{b}NeckTwist01"),
                                           (f"{b}Head", f"{b}NeckTwist02"),
                                           (f"{b}JawRoot", f"{b}Head")]
    for x in ("L", "R"):
        pairs += [(f"{b}{x}_Clavicle", f"{b}Spine02"),
                  (f"{b}{x}_Upperarm", f"{b}{x}_Clavicle"),
                  (f"{b}{x}_UpperarmTwist01", f"{b}{x}_Upperarm"),
                  (f"{b}{x}_Forearm", f"{b}{x}_Upperarm"),
                  (f"{b}{x}_ForearmTwist01", f"{b}{x}_Forearm"),
                  (f"{b}{x}_ElbowShareBone", f"{b}{x}_Forearm"),
                  (f"{b}{x}_Hand", f"{b}{x}_Forearm")]
        for f in ("Thumb", "Index", "Mid", "Ring", "Pinky"):
            parent = f"{b}{x}_Hand"
            for k in (1, 2, 3):
                pairs.append((f"{b}{x}_{f}{k}", parent))
                parent = f"{b}{x}_{f}{k}"
        pairs += [(f"{b}{x}_Thigh", f"{b}Pelvis"), (f"{b}{x}_ThighTwist01", f"{b}{x}_Thigh"),
                  (f"{b}{x}_Calf", f"{b}{x}_Thigh"), (f"{b}{x}_Foot", f"{b}{x}_Calf"),
                  (f"{b}{x}_ToeBase", f"{b}{x}_Foot"), (f"{b}{x}_BigToe1", f"{b}{x}_ToeBase"),
                  (f"{b}{x}_PinkyToe1", f"{b}{x}_ToeBase")]
    return RigBones.from_parent_names(pairs)


# ------------------------------------------------------------------------------------ tests


@pytest.mark.parametrize(("rig", "preset", "vertebrae", "clavicle", "fingers"), [
    (ue_rig(), "mpfb", 4, 3, True),
    (mixamo_rig(), "mixamo", 4, 3, True),
    (rigify_rig(), "rigify", 5, 3, True),
    (vroid_rig(), "vrm", 4, 3, True),
    (cmu_rig(), "cmu", 5, 3, False),
])
def test_each_preset_is_detected_without_help(rig, preset, vertebrae, clavicle, fingers):
    mapping = detect_rig(rig)
    assert mapping.preset == preset
    assert mapping.complete, mapping.unmapped
    assert mapping.topology.vertebrae == vertebrae
    assert mapping.topology.clavicle_vertebra == clavicle
    assert mapping.topology.fingers == fingers
    # The winning preset scores above every other preset on this rig.
    scores = {name: preset_score(rig, name) for name in PRESET_NAMES}
    assert max(scores, key=scores.get) == preset
    # Every mapped rig bone exists and is used once.
    assert set(mapping.bone_map.values()) <= set(rig.names)
    assert len(set(mapping.bone_map.values())) == len(mapping.bone_map)


def test_mpfb_mapping_bone_by_bone():
    mapping = detect_rig(ue_rig())
    m = mapping.bone_map
    assert m["pelvis"] == "pelvis"
    assert [m[f"spine_{k:02d}"] for k in range(1, 5)] == ["spine_01", "spine_02", "spine_03",
                                                          "neck_01"]
    assert m["head"] == "head"
    assert (m["upperarm_l"], m["forearm_l"], m["hand_l"]) == ("upperarm_l", "lowerarm_l",
                                                             "hand_l")
    assert (m["thigh_r"], m["shin_r"], m["foot_r"]) == ("thigh_r", "calf_r", "foot_r")
    assert m["index_03_r"] == "index_03_r"
    assert "index_metacarpal_l" not in m.values()
    assert mapping.toe_bones == {"l": "ball_l", "r": "ball_r"}
    # Twist bones are never mapped.
    assert not any("twist" in v for v in m.values())


def test_metacarpals_are_mapped_when_the_rig_has_them():
    mapping = detect_rig(ue_rig(metacarpals=True))
    assert mapping.bone_map["index_metacarpal_l"] == "index_metacarpal_l"
    assert "thumb_metacarpal_l" not in mapping.bone_map
    assert mapping.bone_map["index_01_l"] == "index_01_l"


def test_rigify_maps_the_first_segment_of_split_limbs_and_the_palms():
    m = detect_rig(rigify_rig()).bone_map
    assert m["upperarm_l"] == "DEF-upper_arm.L"
    assert m["forearm_l"] == "DEF-forearm.L"
    assert m["shin_r"] == "DEF-shin.R"
    assert m["pelvis"] == "DEF-spine"
    assert m["head"] == "DEF-spine.006"
    assert m["middle_metacarpal_r"] == "DEF-palm.02.R"
    assert m["thumb_01_l"] == "DEF-thumb.01.L"


def test_mixamo_prefix_variants_and_motionbuilder_names():
    numbered = detect_rig(mixamo_rig(prefix="mixamorig1:"))
    assert numbered.preset == "mixamo" and numbered.complete
    plain = detect_rig(mixamo_rig(prefix=""))
    # Without the prefix the names are MotionBuilder's: the cmu/MotionBuilder preset.
    assert plain.preset == "cmu" and plain.complete
    assert plain.topology.fingers
    assert plain.bone_map["thumb_03_l"] == "LeftHandThumb3"


@pytest.mark.parametrize("vertebrae", [1, 2, 6])
def test_any_number_of_spine_bones(vertebrae):
    spine = tuple(f"spine_{k:02d}" for k in range(1, vertebrae + 1))
    mapping = detect_rig(ue_rig(spine=spine, neck=()))
    assert mapping.complete
    assert mapping.topology.vertebrae == vertebrae
    assert mapping.topology.clavicle_vertebra == vertebrae
    assert [mapping.bone_map[f"spine_{k:02d}"] for k in range(1, vertebrae + 1)] == list(spine)


def test_a_rig_without_fingers_maps_without_them():
    mapping = detect_rig(ue_rig(fingers=False))
    assert mapping.complete
    assert not mapping.topology.fingers
    assert not any(k.startswith(("index", "thumb")) for k in mapping.bone_map)


def test_partial_fingers_are_dropped_with_a_note():
    rig = ue_rig()
    pairs = [(n, rig.parent(n)) for n in rig.names if n != "pinky_03_r"]
    mapping = detect_rig(RigBones.from_parent_names(pairs))
    assert mapping.complete
    assert not mapping.topology.fingers
    assert any("pinky_03_r" in note for note in mapping.notes)


def test_unknown_rig_is_matched_name_by_name():
    rig = character_creator_rig()
    mapping = detect_rig(rig)
    assert mapping.preset == NAMES_PRESET
    assert mapping.complete, mapping.unmapped
    m = mapping.bone_map
    # The hip root carries both the spine and (through the pelvis) the legs.
    assert m["pelvis"] == "CC_Base_Hip"
    assert mapping.topology.vertebrae == 5
    assert m["spine_01"] == "CC_Base_Waist" and m["spine_05"] == "CC_Base_NeckTwist02"
    assert m["upperarm_l"] == "CC_Base_L_Upperarm"
    assert m["forearm_r"] == "CC_Base_R_Forearm"
    assert m["shin_l"] == "CC_Base_L_Calf"
    assert m["middle_02_l"] == "CC_Base_L_Mid2"
    assert mapping.toe_bones["r"] == "CC_Base_R_ToeBase"
    assert mapping.topology.clavicle_vertebra == 3


def test_a_missing_required_bone_is_named_with_what_was_expected():
    rig = ue_rig()
    pairs = [(n if n != "calf_l" else "bone_017", rig.parent(n)) for n in rig.names]
    pairs = [(n, "bone_017" if p == "calf_l" else p) for n, p in pairs]
    mapping = detect_rig(RigBones.from_parent_names(pairs))
    assert not mapping.complete
    assert mapping.topology is None
    message = mapping.unmapped_message()
    assert "shin_l" in message and "calf_l" in message
    assert "shin_r" not in message


def test_a_rig_with_no_spine_between_pelvis_and_head_is_refused():
    pairs = [("pelvis", None), ("head", "pelvis")]
    for s in ("l", "r"):
        pairs += [(f"upperarm_{s}", "head"), (f"lowerarm_{s}", f"upperarm_{s}"),
                  (f"hand_{s}", f"lowerarm_{s}"), (f"thigh_{s}", "pelvis"),
                  (f"calf_{s}", f"thigh_{s}"), (f"foot_{s}", f"calf_{s}")]
    mapping = detect_rig(RigBones.from_parent_names(pairs))
    assert not mapping.complete
    assert "spine_01" in mapping.unmapped_message()


def vrm_table(thumb_parts: tuple[str, str, str]) -> dict[str, str]:
    """A VRM humanoid table for :func:`vroid_rig` (humanoid bone name -> rig bone name)."""
    table = {"hips": "J_Bip_C_Hips", "spine": "J_Bip_C_Spine", "chest": "J_Bip_C_Chest",
             "neck": "J_Bip_C_Neck", "head": "J_Bip_C_Head"}
    for x, side in (("L", "left"), ("R", "right")):
        table.update({f"{side}Shoulder": f"J_Bip_{x}_Shoulder",
                      f"{side}UpperArm": f"J_Bip_{x}_UpperArm",
                      f"{side}LowerArm": f"J_Bip_{x}_LowerArm", f"{side}Hand": f"J_Bip_{x}_Hand",
                      f"{side}UpperLeg": f"J_Bip_{x}_UpperLeg",
                      f"{side}LowerLeg": f"J_Bip_{x}_LowerLeg",
                      f"{side}Foot": f"J_Bip_{x}_Foot", f"{side}Toes": f"J_Bip_{x}_ToeBase"})
        for f in ("Thumb", "Index", "Middle", "Ring", "Little"):
            parts = thumb_parts if f == "Thumb" else ("Proximal", "Intermediate", "Distal")
            for k, part in enumerate(parts, start=1):
                table[f"{side}{f}{part}"] = f"J_Bip_{x}_{f}{k}"
    return table


@pytest.mark.parametrize("thumb_parts", [("Metacarpal", "Proximal", "Distal"),
                                         ("Proximal", "Intermediate", "Distal")],
                         ids=["vrm1", "vrm0"])
def test_vrm_humanoid_tables_are_used(thumb_parts):
    rig = vroid_rig()
    table = vrm_table(thumb_parts)
    # Point the table's left hand at an unusual bone: the table is obeyed over the names.
    table["leftHand"] = "J_Bip_L_LowerArm"
    table["leftLowerArm"] = "J_Bip_L_UpperArm"
    table["leftUpperArm"] = "J_Bip_L_Shoulder"
    del table["leftShoulder"]
    mapping = detect_rig(rig, vrm_humanoid=table)
    assert mapping.preset == "vrm" and mapping.complete, mapping.unmapped
    m = mapping.bone_map
    assert m["hand_l"] == "J_Bip_L_LowerArm"
    # The upper chest is not in the table, but the spine is read from the hierarchy.
    assert mapping.topology.vertebrae == 4
    assert [m[f"thumb_0{k}_r"] for k in (1, 2, 3)] == [f"J_Bip_R_Thumb{k}" for k in (1, 2, 3)]
    assert m["pinky_02_l"] == "J_Bip_L_Little2"


def test_a_vrm_table_naming_absent_bones_falls_back_to_names():
    table = {k: v + "_gone" for k, v in vrm_table(("Metacarpal", "Proximal", "Distal")).items()}
    mapping = detect_rig(vroid_rig(), vrm_humanoid=table)
    # Nothing in the table exists: auto detection goes on with the names instead.
    assert mapping.preset == "vrm" and mapping.complete
    assert mapping.bone_map["hand_r"] == "J_Bip_R_Hand"


def test_forcing_a_preset_and_an_unknown_preset():
    forced = match_preset(ue_rig(), "mixamo")
    # Mixamo names find nothing here; the name fallback still maps the rig.
    assert forced.preset == "mixamo"
    assert forced.complete
    assert any("found by name" in n for n in forced.notes)
    with pytest.raises(ValueError, match=r"unknown rig preset 'maya'.*mpfb"):
        detect_rig(ue_rig(), "maya")
    with pytest.raises(ValueError, match="no bones"):
        detect_rig(RigBones((), ()))


def test_edited_mappings_are_validated():
    rig = ue_rig()
    mapping = detect_rig(rig)
    edited = dict(mapping.bone_map)
    edited["hand_l"] = "no_such_bone"
    result = mapping_from_bone_map(rig, edited, "mpfb")
    assert not result.complete
    assert "hand_l" in result.unmapped_message() and "no_such_bone" in result.unmapped_message()
    # Remapping a limb bone to another real bone is honoured.
    edited["hand_l"] = "upperarm_twist_01_l"
    assert mapping_from_bone_map(rig, edited, "mpfb").bone_map["hand_l"] == "upperarm_twist_01_l"
    # The same rig bone for two canonical bones is refused.
    edited["hand_l"] = "lowerarm_l"
    twice = mapping_from_bone_map(rig, edited, "mpfb")
    assert not twice.complete and "lowerarm_l" in twice.unmapped_message()


def test_slot_names_cover_the_topology_in_order():
    mapping = detect_rig(ue_rig())
    slots = slot_names(mapping.topology)
    assert slots[:6] == ("pelvis", "spine_01", "spine_02", "spine_03", "spine_04", "head")
    assert set(mapping.bone_map) <= set(slots)
    assert len(slots) == len(set(slots))


@pytest.mark.parametrize(("name", "side", "base"), [
    ("mixamorig:LeftHandIndex1", "l", "handindex1"),
    ("DEF-upper_arm.R.001", "r", "upperarm001"),
    ("CC_Base_L_Thigh", "l", "thigh"),
    ("J_Bip_C_Hips", None, "hips"),
    ("Bip001 R Calf", "r", "calf"),
    ("thigh_l", "l", "thigh"),
    ("LThumb", "l", "thumb"),
    ("Root", None, "root"),
])
def test_bone_names_split_into_side_and_base(name, side, base):
    parts = split_bone_name(name)
    assert (parts.side, parts.base) == (side, base)


def test_rig_bones_refuse_bad_input():
    with pytest.raises(ValueError, match="unique"):
        RigBones(("a", "a"), (-1, 0))
    with pytest.raises(ValueError, match="parent bone 'x'"):
        RigBones.from_parent_names([("a", "x")])
    with pytest.raises(ValueError, match="2 bone names but 1 parents"):
        RigBones(("a", "b"), (-1,))


def test_edited_spine_rows_choose_the_vertebrae():
    rig = character_creator_rig()
    mapping = detect_rig(rig)
    edited = dict(mapping.bone_map)
    # Leave the second neck twist bone out of the spine: four vertebrae remain.
    del edited["spine_05"]
    fewer = mapping_from_bone_map(rig, edited, "names")
    assert fewer.complete and fewer.topology.vertebrae == 4
    assert [fewer.bone_map[f"spine_0{k}"] for k in range(1, 5)] == [
        "CC_Base_Waist", "CC_Base_Spine01", "CC_Base_Spine02", "CC_Base_NeckTwist01"]
    assert "CC_Base_NeckTwist02" not in fewer.bone_map.values()
    # Rows out of order (or off the pelvis-head chain) are not a spine: the chain is used.
    edited["spine_01"], edited["spine_02"] = edited["spine_02"], edited["spine_01"]
    swapped = mapping_from_bone_map(rig, edited, "names")
    assert swapped.topology.vertebrae == 5
    assert any(note.startswith("spine:") for note in swapped.notes)
