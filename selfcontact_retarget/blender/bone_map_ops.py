"""Bone map presets: an armature's mapping saved to a JSON file and applied from one (the panel's
Save Preset / Load Preset, and ``--map FILE`` on the command line). Presets live in a user
folder (the extension's user directory when installed as an extension, else Blender's user
scripts folder), so they outlast a file and can be shared."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import ClassVar

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty

from ..core.formats.bone_map_file import BoneMapFile, save_bone_map
from .avatar_ops import _ArmatureOperator
from .rig_mapping import apply_bone_map_file, armature_mapping

__all__ = ["BONE_MAP_OPERATOR_CLASSES", "SELFCONTACT_OT_bone_map_load",
           "SELFCONTACT_OT_bone_map_save", "bone_map_presets_dir", "save_armature_bone_map"]

logger = logging.getLogger(__name__)

PRESET_SUFFIX = ".json"


def bone_map_presets_dir(create: bool = False) -> Path:
    """The user folder that keeps bone map presets."""
    package = __package__.rsplit(".", 1)[0]
    if package.startswith("bl_ext."):
        return Path(bpy.utils.extension_path_user(package, path="bone_maps", create=create))
    return Path(bpy.utils.user_resource("SCRIPTS", path="presets/selfcontact_retarget/bone_maps",
                                        create=create))


def _preset_path(name: str, directory: str = "") -> Path:
    clean = name.strip()
    if not clean or any(c in clean for c in '/\\:*?"<>|') or clean.startswith("."):
        raise ValueError(f"preset name {name!r}: expected a plain file name (no path or "
                         "special characters)")
    folder = Path(directory) if directory else bone_map_presets_dir(create=True)
    return folder / (clean if clean.endswith(PRESET_SUFFIX) else clean + PRESET_SUFFIX)


def save_armature_bone_map(armature: bpy.types.Object, path: str | Path,
                           overwrite: bool = False) -> Path:
    """Write the armature's mapping (the stored one with the panel's edits, else a fresh
    detection) to ``path``."""
    mapping = armature_mapping(armature)
    return save_bone_map(path, BoneMapFile.of(mapping), overwrite)


def _preset_items(self: bpy.types.Operator, context: bpy.types.Context) -> list[tuple]:
    folder = bone_map_presets_dir()
    names = sorted(p.stem for p in folder.glob(f"*{PRESET_SUFFIX}")) if folder.is_dir() else []
    items = [(n, n, f"Apply the bone map preset {n!r}") for n in names]
    # Blender keeps the strings of dynamic enum items alive only while referenced
    _preset_items.items = items or [("", "(no presets)", "Save a preset first")]
    return _preset_items.items


class SELFCONTACT_OT_bone_map_save(_ArmatureOperator, bpy.types.Operator):
    """Save the armature's bone map as a preset (JSON) to share or apply to other rigs"""

    bl_idname = "selfcontact.bone_map_save"
    bl_label = "Save Preset"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    armature_name: StringProperty(name="Armature", default="",
                                  description="Armature whose mapping to save")
    name: StringProperty(name="Name", default="", description="The preset's name")
    directory: StringProperty(name="Folder", default="", subtype="DIR_PATH",
                              description="Where to save (default: the user presets folder)")
    overwrite: BoolProperty(name="Overwrite", default=False,
                            description="Replace a preset of that name")

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.name and context.object is not None:
            self.name = context.object.name
        return context.window_manager.invoke_props_dialog(self)

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        path = save_armature_bone_map(armature, _preset_path(self.name, self.directory),
                                      self.overwrite)
        self.report({"INFO"}, f"Saved the bone map of {armature.name!r} to {path}")
        return {"FINISHED"}


class SELFCONTACT_OT_bone_map_load(_ArmatureOperator, bpy.types.Operator):
    """Map the armature with a saved bone map preset (replaces the stored mapping)"""

    bl_idname = "selfcontact.bone_map_load"
    bl_label = "Load Preset"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(name="Armature", default="",
                                  description="Armature to map")
    preset: EnumProperty(name="Preset", items=_preset_items,
                         description="A preset in the user presets folder")
    filepath: StringProperty(name="File", default="", subtype="FILE_PATH",
                             description="A bone map file (instead of a preset)")

    def execute(self, context: bpy.types.Context) -> set[str]:
        # From the panel's menu the armature is the active object.
        if not self.armature_name and context.active_object is not None:
            self.armature_name = context.active_object.name
        return super().execute(context)

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        if self.filepath:
            path = Path(self.filepath)
        elif self.preset:
            path = _preset_path(self.preset)
        else:
            raise ValueError("no bone map preset to load; save one first or give a file")
        mapping = apply_bone_map_file(armature, path)  # a BoneMapError is a ValueError
        if not mapping.complete:
            self.report({"WARNING"}, f"{armature.name}: {path.name}: "
                        f"{mapping.unmapped_message()}")
            return {"FINISHED"}
        self.report({"INFO"}, f"{armature.name}: mapped with {path.name}")
        return {"FINISHED"}


BONE_MAP_OPERATOR_CLASSES: tuple[type, ...] = (SELFCONTACT_OT_bone_map_save,
                                               SELFCONTACT_OT_bone_map_load)
