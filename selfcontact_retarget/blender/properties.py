"""Root property groups: one per ID type, read through the typed accessors below.

``Object.selfcontact`` (:class:`SelfContactObjectSettings`) holds what the add-on stores on an
armature (the avatar profile); ``Scene.selfcontact`` (:class:`SelfContactSceneSettings`) holds the
session-wide settings (the performer's user profile). Code reads them through
:func:`object_settings` and :func:`scene_settings`, never through ``obj.selfcontact`` directly, so
a missing registration gives one clear error instead of an ``AttributeError`` from deep inside.
"""

# No `from __future__ import annotations` here: bpy reads the property annotations at
# registration and needs them evaluated.

from typing import TypeVar

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

__all__ = [
    "SelfContactBoneMapItem",
    "SelfContactObjectSettings",
    "SelfContactSceneSettings",
    "has_avatar_profile",
    "object_settings",
    "register_root_properties",
    "scene_settings",
    "unregister_root_properties",
]

from ..core.formats.frame import TRACKER_ROLES

_ROOT_PROPERTY = "selfcontact"


class SelfContactBoneMapItem(bpy.types.PropertyGroup):
    """One row of an armature's rig mapping: a canonical bone and the rig bone that drives it."""

    canonical: StringProperty(
        name="Canonical Bone",
        description="The bone of the canonical humanoid (pelvis, spine_01, forearm_l, ...)",
        default="",
    )
    bone: StringProperty(
        name="Rig Bone",
        description="The armature's bone mapped onto the canonical bone; empty when unmapped",
        default="",
    )


class SelfContactObjectSettings(bpy.types.PropertyGroup):
    """Per-object settings; meaningful on armatures (avatars)."""

    rig_preset: StringProperty(
        name="Rig Preset",
        description="The rig preset the mapping below came from (mpfb, mixamo, rigify, vrm, "
        "cmu, names); empty before the rig is mapped",
        default="",
    )
    rig_bone_map: CollectionProperty(
        type=SelfContactBoneMapItem,
        name="Rig Mapping",
        description="Which rig bone drives each canonical bone (editable per bone)",
    )
    rig_bone_map_index: IntProperty(name="Active Mapping Row", default=0, min=0)
    take_index: IntProperty(name="Active Take", default=0, min=0,
                            description="The row of the take list the panel highlights")

    avatar_profile_json: StringProperty(
        name="Avatar Profile",
        description=(
            "The avatar profile of this armature, stored as JSON; empty when no profile is attached"
        ),
        default="",
    )


class SelfContactCalibrationSettings(bpy.types.PropertyGroup):
    """The guided calibration of a performer: where its captures go and how they start."""

    session_dir: StringProperty(
        name="Session Folder",
        description="Folder of the calibration captures (calibration/<step>.take); an existing "
        "folder resumes where it stopped; empty: calibration_<performer> beside the .blend",
        default="",
        subtype="DIR_PATH",
    )
    performer: StringProperty(name="Performer", description="The performer's name",
                              default="performer")
    countdown: FloatProperty(
        name="Countdown",
        description="Seconds between the trigger and the first recorded frame (time to get "
        "into position after pressing a button)",
        default=0.0, min=0.0, max=10.0,
    )
    show_todo_only: BoolProperty(name="Only Steps Left",
                                 description="List only the steps still to do or to redo",
                                 default=False)


ROLE_ITEMS = [("NONE", "No Role", "This device plays no role"),
              *((r, r, f"The {r} tracker") for r in TRACKER_ROLES)]


class SelfContactTrackerItem(bpy.types.PropertyGroup):
    """A device an open source sees (the Trackers panel's list)."""

    source: StringProperty(name="Source", default="")
    kind: StringProperty(name="Kind", default="", description="tracker, hmd or controller")
    serial: StringProperty(name="Serial", default="")
    role: EnumProperty(name="Role", items=ROLE_ITEMS, default="NONE")
    position: FloatVectorProperty(name="Position", size=3, subtype="TRANSLATION",
                                  unit="LENGTH")


class SelfContactSceneSettings(bpy.types.PropertyGroup):
    """Per-scene settings shared by live retargeting, baking and calibration."""

    user_profile_path: StringProperty(
        name="User Profile",
        description="Path of the performer's user profile (JSON)",
        default="",
        subtype="FILE_PATH",
    )
    live_source: StringProperty(
        name="Live Source",
        description="Tracking source of live sessions: sim://default (the virtual performer), "
        "replay://PATH.take, vmc://127.0.0.1:39539, openvr://, serial://PORT, ...",
        default="sim://default",
    )
    live_record_take: StringProperty(
        name="Record Take",
        description="Record the raw stream of a live session to this new take file (empty: "
        "no recording)",
        default="",
        subtype="FILE_PATH",
    )
    live_record_action: BoolProperty(
        name="Record Action",
        description="Bake the poses of a live session into a new action when it stops",
        default=False,
    )
    skin_keep_out: BoolProperty(
        name="Keep Out of Skin",
        description="Bakes, Retarget Action and live sessions also keep the hands and forearms "
        "out of the avatar's calibrated skin (not on a Rigify rig): the hands on the hips sink "
        "2 to 6 mm rather than 6 to 10 cm; the live step costs about 1.3 times as much",
        default=False,
    )
    keep_frame_range: BoolProperty(
        name="Keep Frame Range",
        description="Leave the scene's frame range as it is when a take is baked or played "
        "(off: it grows to hold each new take)",
        default=False,
    )
    trackers_source: StringProperty(
        name="Trackers Source", default="openvr://",
        description="The source whose devices the Trackers panel lists: openvr://, "
        "vmc://127.0.0.1:39539, ...")
    trackers: CollectionProperty(type=SelfContactTrackerItem, name="Devices")
    trackers_index: IntProperty(name="Active Device", default=0, min=0)
    role_map_path: StringProperty(name="Role Map", subtype="FILE_PATH", default="",
                                  description="The role map file (serial number -> role)")
    alignment_path: StringProperty(name="Alignment", subtype="FILE_PATH", default="",
                                   description="The alignment file of several tracking "
                                   "systems")
    alignment_rms_mm: FloatProperty(name="Alignment RMS", default=0.0, min=0.0,
                                    description="The last captured alignment's RMS residual "
                                    "(mm)")
    alignment_max_mm: FloatProperty(name="Alignment Largest", default=0.0, min=0.0,
                                    description="Its largest residual (mm)")
    alignment_samples: IntProperty(name="Alignment Points", default=0, min=0)
    calibration: PointerProperty(type=SelfContactCalibrationSettings,
                                 name="Performer Calibration")


PROPERTY_GROUP_CLASSES: tuple[type[bpy.types.PropertyGroup], ...] = (
    SelfContactBoneMapItem,
    SelfContactObjectSettings,
    SelfContactCalibrationSettings,
    SelfContactTrackerItem,
    SelfContactSceneSettings,
)


def register_root_properties() -> None:
    """Attach the root pointer properties; the group classes must be registered first."""
    bpy.types.Object.selfcontact = PointerProperty(
        type=SelfContactObjectSettings, name="Self-Contact"
    )
    bpy.types.Scene.selfcontact = PointerProperty(
        type=SelfContactSceneSettings, name="Self-Contact"
    )


def unregister_root_properties() -> None:
    """Remove the root pointer properties (before the group classes are unregistered)."""
    for id_type in (bpy.types.Scene, bpy.types.Object):
        if hasattr(id_type, _ROOT_PROPERTY):
            delattr(id_type, _ROOT_PROPERTY)


_Group = TypeVar("_Group", bound=bpy.types.PropertyGroup)


def _root_settings(owner: object, id_type: type, group: type[_Group]) -> _Group:
    """The ``group`` settings under ``owner``'s root property; TypeError when ``owner`` is not an
    ``id_type``, RuntimeError when the extension is not registered."""
    name = id_type.__name__
    if not isinstance(owner, id_type):
        raise TypeError(f"expected a bpy.types.{name}, got {type(owner).__name__}")
    settings = getattr(owner, _ROOT_PROPERTY, None)
    if not isinstance(settings, group):
        raise RuntimeError(
            f"{name}.{_ROOT_PROPERTY} is missing: expected the selfcontact_retarget "
            "extension to be registered (enable it, or call selfcontact_retarget.register())"
        )
    return settings


def object_settings(obj: bpy.types.Object) -> SelfContactObjectSettings:
    """The add-on's settings stored on ``obj``.

    Raises TypeError when ``obj`` is not a Blender object and RuntimeError when the extension is
    not registered.
    """
    return _root_settings(obj, bpy.types.Object, SelfContactObjectSettings)


def scene_settings(scene: bpy.types.Scene) -> SelfContactSceneSettings:
    """The add-on's settings stored on ``scene``.

    Raises TypeError when ``scene`` is not a Blender scene and RuntimeError when the extension is
    not registered.
    """
    return _root_settings(scene, bpy.types.Scene, SelfContactSceneSettings)


def has_avatar_profile(obj: bpy.types.Object) -> bool:
    """Whether an avatar profile is attached to ``obj`` (a non-empty stored profile)."""
    return bool(object_settings(obj).avatar_profile_json.strip())
