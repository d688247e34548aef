"""The Blender shell, headless in the bpy module: registration, the root property groups and
their accessors, the sidebar panel and the clear-profile operator."""

import pytest

bpy = pytest.importorskip("bpy")

import selfcontact_retarget  # noqa: E402
from selfcontact_retarget.blender import (  # noqa: E402
    avatar_ops,
    panels,
    properties,
    registration,
)

pytestmark = pytest.mark.blender

CLASS_NAMES = (
    "SelfContactObjectSettings",
    "SelfContactSceneSettings",
    "SELFCONTACT_OT_clear_avatar_profile",
    "SELFCONTACT_PT_main",
)
CLASSES = (
    properties.SelfContactObjectSettings,
    properties.SelfContactSceneSettings,
    avatar_ops.SELFCONTACT_OT_clear_avatar_profile,
    panels.SELFCONTACT_PT_main,
)


def registered_class_names() -> list[str]:
    """The names of the extension's classes that Blender has registered now."""
    names = [cls.__name__ for cls in CLASSES if cls.is_registered]
    # Operators and panels are also reachable by name through bpy.types once registered.
    for name in ("SELFCONTACT_OT_clear_avatar_profile", "SELFCONTACT_PT_main"):
        assert hasattr(bpy.types, name) == (name in names), name
    return names


def root_properties() -> list[str]:
    return [
        f"{id_type.__name__}.selfcontact"
        for id_type in (bpy.types.Object, bpy.types.Scene)
        if "selfcontact" in id_type.bl_rna.properties
    ]


@pytest.fixture(autouse=True)
def _unregister_after_each_test():
    yield
    selfcontact_retarget.unregister()


@pytest.fixture
def registered():
    selfcontact_retarget.register()
    yield
    selfcontact_retarget.unregister()


@pytest.fixture
def make_object():
    made = []

    def make(name: str, kind: str = "ARMATURE"):
        data = bpy.data.armatures.new(name) if kind == "ARMATURE" else bpy.data.meshes.new(name)
        obj = bpy.data.objects.new(name, data)
        bpy.context.scene.collection.objects.link(obj)
        made.append(obj)
        return obj

    yield make
    for obj in made:
        data = obj.data
        bpy.data.objects.remove(obj)
        if isinstance(data, bpy.types.Armature):
            bpy.data.armatures.remove(data)
        else:
            bpy.data.meshes.remove(data)


def test_nothing_is_registered_before_register():
    assert registered_class_names() == []
    assert root_properties() == []
    assert not registration.is_registered()


def test_register_and_unregister_twice_in_a_row():
    for _ in range(2):
        selfcontact_retarget.register()
        assert registered_class_names() == list(CLASS_NAMES)
        assert root_properties() == ["Object.selfcontact", "Scene.selfcontact"]
        assert registration.is_registered()

        selfcontact_retarget.unregister()
        assert registered_class_names() == []
        assert root_properties() == []
        assert not registration.is_registered()


def test_register_is_idempotent_and_unregister_without_register_is_a_no_op():
    selfcontact_retarget.register()
    selfcontact_retarget.register()
    assert registered_class_names() == list(CLASS_NAMES)
    selfcontact_retarget.unregister()
    assert registered_class_names() == []
    selfcontact_retarget.unregister()
    assert registered_class_names() == []


def test_a_failing_class_rolls_the_registration_back(monkeypatch):
    class SELFCONTACT_PT_broken(bpy.types.Panel):
        bl_label = "Broken"
        bl_space_type = "NOT_A_SPACE"
        bl_region_type = "UI"

        def draw(self, context):
            self.layout.label(text="never drawn")

    monkeypatch.setattr(registration, "CLASSES", (*registration.CLASSES, SELFCONTACT_PT_broken))
    with pytest.raises((TypeError, ValueError, RuntimeError)):
        registration.register()
    assert registered_class_names() == []
    assert root_properties() == []
    assert not registration.is_registered()


@pytest.mark.usefixtures("registered")
def test_root_property_groups_and_their_defaults(make_object):
    rig = make_object("SC_Rig_defaults")
    settings = properties.object_settings(rig)
    assert isinstance(settings, properties.SelfContactObjectSettings)
    assert settings.avatar_profile_json == ""
    assert not properties.has_avatar_profile(rig)

    scene = properties.scene_settings(bpy.context.scene)
    assert isinstance(scene, properties.SelfContactSceneSettings)
    assert scene.user_profile_path == ""
    user_path = properties.SelfContactSceneSettings.bl_rna.properties["user_profile_path"]
    assert user_path.subtype == "FILE_PATH"

    settings.avatar_profile_json = '{"schema": "avatar_profile"}'
    assert properties.has_avatar_profile(rig)
    assert rig.selfcontact.avatar_profile_json == '{"schema": "avatar_profile"}'


@pytest.mark.usefixtures("registered")
def test_accessors_refuse_the_wrong_id_type(make_object):
    with pytest.raises(TypeError, match=r"expected a bpy\.types\.Object, got Scene"):
        properties.object_settings(bpy.context.scene)
    with pytest.raises(TypeError, match=r"expected a bpy\.types\.Scene, got Object"):
        properties.scene_settings(make_object("SC_Rig_type"))


def test_accessors_say_when_the_extension_is_not_registered(make_object):
    rig = make_object("SC_Rig_unregistered")
    with pytest.raises(RuntimeError, match=r"Object\.selfcontact is missing.*registered"):
        properties.object_settings(rig)
    with pytest.raises(RuntimeError, match=r"Scene\.selfcontact is missing.*registered"):
        properties.scene_settings(bpy.context.scene)


@pytest.mark.usefixtures("registered")
def test_the_panel_sits_in_the_self_contact_sidebar_tab():
    panel = bpy.types.SELFCONTACT_PT_main
    assert panel.is_registered
    assert issubclass(panel, bpy.types.Panel)
    assert (panel.bl_space_type, panel.bl_region_type) == ("VIEW_3D", "UI")
    assert panel.bl_category == "Self-Contact"


@pytest.mark.usefixtures("registered")
def test_the_panel_status_line(make_object):
    rig = make_object("SC_Rig_status")
    mesh = make_object("SC_Mesh_status", kind="MESH")
    assert panels.avatar_profile_status(None) == "No active object: select an armature"
    assert panels.avatar_profile_status(mesh) == (
        "SC_Mesh_status is not an armature: select an armature"
    )
    assert panels.avatar_profile_status(rig) == "SC_Rig_status: no avatar profile"
    properties.object_settings(rig).avatar_profile_json = "{}"
    assert panels.avatar_profile_status(rig) == "SC_Rig_status: avatar profile attached"


@pytest.mark.usefixtures("registered")
def test_clear_avatar_profile_clears_only_the_named_armature(make_object):
    rig = make_object("SC_Rig_clear")
    other = make_object("SC_Rig_other")
    properties.object_settings(rig).avatar_profile_json = '{"a": 1}'
    properties.object_settings(other).avatar_profile_json = '{"b": 2}'

    result = bpy.ops.selfcontact.clear_avatar_profile(armature_name="SC_Rig_clear")

    assert result == {"FINISHED"}
    assert properties.object_settings(rig).avatar_profile_json == ""
    assert properties.object_settings(other).avatar_profile_json == '{"b": 2}'
    # Clearing again is fine: there is simply nothing left to clear.
    assert bpy.ops.selfcontact.clear_avatar_profile(armature_name="SC_Rig_clear") == {"FINISHED"}


@pytest.mark.usefixtures("registered")
@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("", "armature_name is empty"),
        ("SC_No_Such_Object", "no object named 'SC_No_Such_Object'"),
        ("SC_Mesh_target", "object 'SC_Mesh_target' is a mesh, expected an armature"),
    ],
)
def test_clear_avatar_profile_refuses_a_bad_target(make_object, name, message):
    mesh = make_object("SC_Mesh_target", kind="MESH")
    properties.object_settings(mesh).avatar_profile_json = '{"kept": true}'
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.selfcontact.clear_avatar_profile(armature_name=name)
    assert properties.object_settings(mesh).avatar_profile_json == '{"kept": true}'
