"""The Blender side of rig mapping: the VRM add-on's humanoid data read when present (VRM 0.x
and 1.0 layouts), the mapping rows kept on the armature (also when incomplete), an avatar
without fingers, and the Avatar panel drawing every state without error."""

import enum
from types import SimpleNamespace

import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender import avatar_panels  # noqa: E402
from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    open_avatar_file,
    stored_avatar_profile,
)
from selfcontact_retarget.blender.properties import object_settings  # noqa: E402
from selfcontact_retarget.blender.rig_mapping import (  # noqa: E402
    detect_armature_mapping,
    store_mapping,
    stored_mapping,
    vrm_humanoid_table,
)
from selfcontact_retarget.core.model.rig_bones import RigBones  # noqa: E402
from selfcontact_retarget.core.model.rig_matching import detect_rig  # noqa: E402

from .bake_support import RIG, WOMAN  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


@pytest.fixture
def woman():
    open_avatar_file(WOMAN)
    return bpy.data.objects[RIG]


def bone(name):
    return SimpleNamespace(node=SimpleNamespace(bone_name=name))


class HumanBoneName(enum.Enum):
    """Like the VRM add-on's enum of VRM 1.0 humanoid bone names."""

    HIPS = "hips"
    LEFT_UPPER_ARM = "leftUpperArm"
    RIGHT_THUMB_METACARPAL = "rightThumbMetacarpal"
    LEFT_TOES = "leftToes"


def test_vrm1_humanoid_data_is_read():
    human_bones = SimpleNamespace(human_bone_name_to_human_bone=lambda: {
        HumanBoneName.HIPS: bone("Hips"), HumanBoneName.LEFT_UPPER_ARM: bone("UpperArm.L"),
        HumanBoneName.RIGHT_THUMB_METACARPAL: bone("Thumb1.R"),
        HumanBoneName.LEFT_TOES: bone(""),  # unassigned: left out
    })
    ext = SimpleNamespace(spec_version="1.0",
                          vrm1=SimpleNamespace(humanoid=SimpleNamespace(human_bones=human_bones)))
    armature = SimpleNamespace(name="Vrm", data=SimpleNamespace(vrm_addon_extension=ext))
    assert vrm_humanoid_table(armature) == {"hips": "Hips", "leftUpperArm": "UpperArm.L",
                                            "rightThumbMetacarpal": "Thumb1.R"}


def test_vrm0_humanoid_data_is_read_and_odd_layouts_fall_back():
    items = [SimpleNamespace(bone="hips", node=SimpleNamespace(bone_name="Hips")),
             SimpleNamespace(bone="leftLowerArm", node=SimpleNamespace(bone_name="Elbow.L"))]
    ext = SimpleNamespace(spec_version="0.0",
                          vrm0=SimpleNamespace(humanoid=SimpleNamespace(human_bones=items)))
    armature = SimpleNamespace(name="Vrm0", data=SimpleNamespace(vrm_addon_extension=ext))
    assert vrm_humanoid_table(armature) == {"hips": "Hips", "leftLowerArm": "Elbow.L"}
    odd = SimpleNamespace(name="Odd", data=SimpleNamespace(
        vrm_addon_extension=SimpleNamespace(spec_version="1.0")))
    assert vrm_humanoid_table(odd) is None
    plain = SimpleNamespace(name="Plain", data=SimpleNamespace())
    assert vrm_humanoid_table(plain) is None


def test_an_incomplete_mapping_keeps_rows_for_what_is_missing(woman):
    woman.data.bones["hand_r"].name = "bone_99"
    # by its names (auto would map it by structure instead: see test_structure_mapping.py)
    mapping = detect_armature_mapping(woman, "mpfb")
    assert not mapping.complete
    store_mapping(woman, mapping)
    rows = {r.canonical: r.bone for r in object_settings(woman).rig_bone_map}
    assert rows["hand_r"] == ""
    assert rows["hand_l"] == "hand_l"
    # Filling the row by hand completes the mapping.
    for row in object_settings(woman).rig_bone_map:
        if row.canonical == "hand_r":
            row.bone = "bone_99"
    again = stored_mapping(woman)
    assert again.complete and again.bone_map["hand_r"] == "bone_99"
    assert again.toe_bones == {"l": "ball_l", "r": "ball_r"}
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG) == {"FINISHED"}
    assert stored_avatar_profile(woman).rig.bone_map["hand_r"] == "bone_99"


def test_an_avatar_without_fingers_is_calibrated_without_them(woman):
    # One finger bone the names cannot place: fingers are all or nothing.
    woman.data.bones["ring_02_l"].name = "bone_77"
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG) == {"FINISHED"}
    profile = stored_avatar_profile(woman)
    body = profile.body
    assert not body.topology.fingers
    assert not any(c.name.startswith("index") for c in body.capsules)
    assert len(body.capsules) == 8
    assert {m.name for m in body.missing} == {"palm_l", "palm_r"}
    assert {m.name for m in body.meshes} == {"torso", "jaw", "sole_l", "sole_r"}
    assert not any(k.startswith(("index", "thumb")) for k in profile.rig.bone_map)


def test_an_armature_in_edit_mode_is_refused(woman):
    bpy.context.view_layer.objects.active = woman
    with bpy.context.temp_override(active_object=woman, object=woman):
        bpy.ops.object.mode_set(mode="EDIT")
    try:
        with pytest.raises(RuntimeError, match="in Edit Mode; leave it"):
            bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG)
    finally:
        with bpy.context.temp_override(active_object=woman, object=woman):
            bpy.ops.object.mode_set(mode="OBJECT")


class FakeLayout:
    """Stands in for a UILayout: records labels and operators the panel draws."""

    def __init__(self, log):
        self.log = log
        self.enabled = True

    def box(self):
        return FakeLayout(self.log)

    def row(self, align=False):
        return FakeLayout(self.log)

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text))

    def operator(self, idname, text="", icon="NONE", depress=False):
        props = SimpleNamespace()
        self.log.append(("operator", idname, props))
        return props

    def template_list(self, *args, **kwargs):
        self.log.append(("list", args[3]))

    def prop(self, *args, **kwargs):
        self.log.append(("prop",))

    def prop_search(self, *args, **kwargs):
        self.log.append(("prop_search",))

    def operator_menu_enum(self, idname, prop, text="", icon="NONE"):
        self.log.append(("menu", idname, prop))


def draw_panel(obj):
    log = []
    panel = SimpleNamespace(layout=FakeLayout(log))
    context = SimpleNamespace(active_object=obj)
    avatar_panels.SELFCONTACT_PT_avatar.draw(panel, context)
    return log


def test_the_avatar_panel_draws_before_and_after_calibration(woman):
    ctx = SimpleNamespace(active_object=woman)
    assert avatar_panels.SELFCONTACT_PT_avatar.poll(ctx)
    assert not avatar_panels.SELFCONTACT_PT_avatar.poll(
        SimpleNamespace(active_object=bpy.data.objects["Human"]))
    before = draw_panel(woman)
    assert ("label", "Rig not mapped yet: Detect Rig") in before
    ops = [e[1] for e in before if e[0] == "operator"]
    assert "selfcontact.detect_rig" in ops and "selfcontact.calibrate_avatar" in ops
    assert "selfcontact.bone_map_save" in ops
    assert ("menu", "selfcontact.bone_map_load", "preset") in before
    assert all(e[2].armature_name == RIG for e in before
               if e[0] == "operator" and e[1] != "selfcontact.toggle_avatar_overlay")
    bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG)
    after = draw_panel(woman)
    assert ("label", "Rig: mpfb") in after
    assert ("list", "rig_bone_map") in after
    # The list rows draw with a bone picker from the armature.
    row_log = []
    item = object_settings(woman).rig_bone_map[0]
    avatar_panels.SELFCONTACT_UL_rig_bone_map.draw_item(
        None, SimpleNamespace(active_object=woman), FakeLayout(row_log), None, item, 0, None,
        "")
    assert ("label", "pelvis") in row_log and ("prop_search",) in row_log


def test_detection_is_the_pure_detection_on_the_armatures_bones(woman):
    names = [(b.name, b.parent.name if b.parent else None) for b in woman.data.bones]
    pure = detect_rig(RigBones.from_parent_names(names))
    assert detect_armature_mapping(woman).bone_map == pure.bone_map
