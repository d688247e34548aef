"""Operators on avatars (armatures). Each takes its target armature by name, so it runs
headless (``bpy.ops.selfcontact.<verb>(armature_name=...)``) as well as from a panel button.

- ``detect_rig``: map the rig onto the canonical humanoid (stored on the armature, editable);
- ``calibrate_avatar``: measure the skinned rest mesh with rays and store the AvatarProfile;
- ``edit_avatar_points`` / ``apply_avatar_points``: one empty per crude-mesh point to drag, and
  reading them back;
- ``export_avatar_profile`` / ``import_avatar_profile``: the profile as a JSON file;
- ``toggle_avatar_overlay``: draw the calibrated elements over the viewport;
- ``clear_avatar_profile``: detach the profile.

The work itself lives in plain functions (:func:`calibrate_armature`, :func:`create_point_empties`,
:func:`apply_point_empties`) that the command line calls too.
"""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty

from ..calibration.avatar import AvatarCalibration, calibrate_avatar
from ..calibration.avatar_skin import SKIN_VERTEX_BUDGET
from ..core.formats.profiles import AvatarProfile, dumps_profile, loads_profile, save_profile
from ..core.geometry import transforms
from ..core.model.body_model import CrudeMesh, MeshPoint
from ..core.model.rig_bones import RigMapping
from .progress import window_progress
from .properties import object_settings
from .rig_mapping import (
    RIG_PRESET_ITEMS,
    apply_bone_map_file,
    armature_mapping,
    detect_armature_mapping,
    store_mapping,
)
from .scene_arrays import (
    armature_rest,
    armature_skin,
    bvh_ray_cast,
    evaluated_meshes,
    matrix_array,
    rest_pose,
    skinned_meshes,
    skinned_rest_mesh,
)

__all__ = [
    "AVATAR_FILE_SUFFIXES",
    "OPERATOR_CLASSES",
    "POINT_ARMATURE_PROPERTY",
    "POINT_PROPERTY",
    "FileCalibration",
    "SELFCONTACT_OT_apply_avatar_points",
    "SELFCONTACT_OT_calibrate_avatar",
    "SELFCONTACT_OT_clear_avatar_profile",
    "SELFCONTACT_OT_detect_rig",
    "SELFCONTACT_OT_edit_avatar_points",
    "SELFCONTACT_OT_export_avatar_profile",
    "SELFCONTACT_OT_import_avatar_profile",
    "SELFCONTACT_OT_toggle_avatar_overlay",
    "apply_point_empties",
    "calibrate_armature",
    "calibrate_file",
    "create_point_empties",
    "find_armature",
    "open_avatar_file",
    "pick_armature",
    "point_empties",
    "stored_avatar_profile",
]

logger = logging.getLogger(__name__)

POINT_PROPERTY = "selfcontact_point"
"""Custom property on a point empty: '<mesh>.<point>' (``torso.sternum``)."""
POINT_ARMATURE_PROPERTY = "selfcontact_armature"
"""Custom property on a point empty: the name of the armature whose profile it edits."""


def find_armature(name: str) -> bpy.types.Object:
    """The armature object called ``name``; ValueError naming what was found otherwise."""
    if not name:
        raise ValueError("armature_name is empty; expected the name of an armature object")
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise ValueError(f"no object named {name!r}; expected the name of an armature object")
    if obj.type != "ARMATURE":
        raise ValueError(f"object {name!r} is a {obj.type.lower()}, expected an armature")
    return obj


def stored_avatar_profile(armature: bpy.types.Object) -> AvatarProfile | None:
    """The avatar profile stored on ``armature``, or None; ProfileError if it is damaged."""
    text = object_settings(armature).avatar_profile_json
    if not text.strip():
        return None
    profile = loads_profile(text, f"the avatar profile stored on {armature.name!r}",
                            AvatarProfile)
    assert isinstance(profile, AvatarProfile)
    return profile


def store_avatar_profile(armature: bpy.types.Object, profile: AvatarProfile) -> None:
    object_settings(armature).avatar_profile_json = dumps_profile(profile)


# --------------------------------------------------------------------------- calibration


def calibrate_armature(armature: bpy.types.Object, preset: str = "auto",
                       progress: Callable[[float, str], None] | None = None,
                       skin_budget: int = SKIN_VERTEX_BUDGET,
                       ) -> tuple[AvatarCalibration, RigMapping]:
    """Calibrate ``armature`` from its skinned meshes in the rest pose and store the profile on
    it. ``preset`` 'auto' uses the stored mapping when there is one (the panel's edits win),
    else detects the rig. Raises ValueError naming unmapped bones or a missing mesh."""
    if armature.mode == "EDIT":
        # Edit-mode changes reach the bones only when edit mode is left.
        raise ValueError(f"{armature.name!r} is in Edit Mode; leave it (Tab) and calibrate "
                         "again")
    mapping = armature_mapping(armature, preset)
    if not mapping.complete:
        raise ValueError(f"cannot calibrate {armature.name!r} (rig '{mapping.preset}'): "
                         f"{mapping.unmapped_message()}")
    meshes = skinned_meshes(armature)
    if not meshes:
        raise ValueError(f"no mesh is deformed by the armature {armature.name!r}; expected a "
                         "mesh object with an Armature modifier using it")
    with rest_pose(armature):
        arrays = evaluated_meshes(meshes)
        rest_mesh = skinned_rest_mesh(meshes)
    if len(arrays.triangles) == 0:
        names = ", ".join(m.name for m in meshes)
        raise ValueError(f"the meshes deformed by {armature.name!r} ({names}) have no faces "
                         "to measure")
    tree = arrays.bvh()
    calibration = calibrate_avatar(
        armature_rest(armature), mapping, bvh_ray_cast(tree), name=armature.name,
        armature=armature.name, source_file=bpy.path.abspath(bpy.data.filepath),
        progress=progress)
    calibration = dataclasses.replace(calibration, profile=dataclasses.replace(
        calibration.profile, skin=armature_skin(armature, rest_mesh, calibration.profile,
                                                skin_budget)))
    store_avatar_profile(armature, calibration.profile)
    return calibration, mapping


AVATAR_FILE_SUFFIXES = (".blend", ".glb", ".gltf", ".fbx", ".vrm")


@dataclasses.dataclass(frozen=True)
class FileCalibration:
    """What calibrating an avatar file did: the armature, its mapping, the calibration and the
    seconds it took (loading the file included)."""

    armature: str
    mapping: RigMapping
    calibration: AvatarCalibration
    seconds: float


FILE_SIGNATURES: dict[str, tuple[bytes, ...]] = {
    ".blend": (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd"),  # plain, gzip, zstd
    ".glb": (b"glTF",), ".vrm": (b"glTF",), ".gltf": (b"{",),
}
"""How avatar files start, checked before Blender is asked to load one (an FBX, binary or
text, is left to its importer)."""


def open_avatar_file(path: Path) -> None:
    """Load ``path`` into Blender: open a .blend, or import a .glb/.gltf, .fbx or .vrm into an
    empty scene. ValueError for another suffix, a .vrm without the VRM add-on, or a file
    Blender cannot read (its operators raise RuntimeError; the first line of it is kept)."""
    suffix = path.suffix.lower()
    if path.is_file() and suffix in FILE_SIGNATURES:
        with open(path, "rb") as f:
            start = f.read(32)
        if not start.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(FILE_SIGNATURES[suffix]):
            raise ValueError(f"{path}: not a {suffix} file (it starts with {start[:12]!r})")
    try:
        _load_avatar_file(path)
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path}: Blender cannot read it as a {path.suffix.lower()} file "
                         f"({reason.removeprefix('Error: ')})") from None


def _load_avatar_file(path: Path) -> None:
    suffix = path.suffix.lower()
    if suffix not in AVATAR_FILE_SUFFIXES:
        raise ValueError(f"{path}: expected a {', '.join(AVATAR_FILE_SUFFIXES)} file, got "
                         f"'{path.suffix or 'no suffix'}'")
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if suffix == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(path))
        return
    if suffix == ".vrm" and not hasattr(bpy.types, "IMPORT_SCENE_OT_vrm"):
        raise ValueError(f"{path}: importing .vrm needs the VRM add-on (VRM Add-on for Blender, "
                         "an optional extension): install and enable it, or export the avatar "
                         "as .glb")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    importers = {".glb": bpy.ops.import_scene.gltf, ".gltf": bpy.ops.import_scene.gltf,
                 ".fbx": bpy.ops.import_scene.fbx}
    importer = importers.get(suffix) or bpy.ops.import_scene.vrm
    result = importer(filepath=str(path))
    if "FINISHED" not in result:
        raise ValueError(f"{path}: the {suffix} importer did not finish ({sorted(result)})")


def pick_armature(name: str | None) -> bpy.types.Object:
    """The armature called ``name``; without a name, the only armature that deforms a mesh."""
    if name:
        return find_armature(name)
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    skinning = [a for a in armatures if skinned_meshes(a)]
    candidates = skinning or armatures
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise ValueError("the file has no armature; expected a rigged humanoid")
    names = ", ".join(sorted(a.name for a in candidates))
    raise ValueError(f"the file has several armatures ({names}); pick one with --armature")


def calibrate_file(path: Path, armature: str | None = None, preset: str = "auto",
                   progress: Callable[[float, str], None] | None = None,
                   bone_map: Path | None = None) -> FileCalibration:
    """Load an avatar file and calibrate its armature (the profile is stored on it too); with
    ``bone_map``, a bone map file, mapped as that file says."""
    start = time.perf_counter()
    open_avatar_file(path)
    obj = pick_armature(armature)
    if bone_map is not None:
        apply_bone_map_file(obj, bone_map, require_complete=True)
        preset = "auto"  # the stored mapping, the file's, is used
    # A file carries its own stored mapping (edited in the panel); 'auto' honours it.
    calibration, mapping = calibrate_armature(obj, preset, progress)
    return FileCalibration(obj.name, mapping, calibration, time.perf_counter() - start)


# ------------------------------------------------------------------------- point empties


def point_empties(armature: bpy.types.Object) -> list[bpy.types.Object]:
    """The point empties made for ``armature``'s profile, in name order."""
    return sorted((o for o in bpy.data.objects
                   if o.get(POINT_ARMATURE_PROPERTY) == armature.name and POINT_PROPERTY in o),
                  key=lambda o: o.name)


def _points_collection_name(armature: bpy.types.Object) -> str:
    return f"Self-Contact Points ({armature.name})"


def _calibration_to_now(armature: bpy.types.Object, profile: AvatarProfile) -> np.ndarray:
    """(4, 4) taking world positions at calibration to world positions now (the armature may
    have moved since)."""
    return matrix_array(armature.matrix_world) @ np.linalg.inv(profile.rig.armature_matrix)


def remove_point_empties(armature: bpy.types.Object) -> int:
    """Delete ``armature``'s point empties and their collection; how many were removed."""
    empties = point_empties(armature)
    for obj in empties:
        bpy.data.objects.remove(obj)
    collection = bpy.data.collections.get(_points_collection_name(armature))
    if collection is not None and not collection.objects:
        bpy.data.collections.remove(collection)
    return len(empties)


def create_point_empties(armature: bpy.types.Object) -> list[bpy.types.Object]:
    """One empty per crude-mesh point of the stored profile, parented to the rig bone that
    carries it and named after the point (``torso.sternum``), at the point's place on the
    avatar. Existing ones are replaced."""
    profile = stored_avatar_profile(armature)
    if profile is None:
        raise ValueError(f"{armature.name!r} has no avatar profile; calibrate it first")
    remove_point_empties(armature)
    collection = bpy.data.collections.new(_points_collection_name(armature))
    bpy.context.scene.collection.children.link(collection)
    skeleton = profile.body.skeleton
    to_now = _calibration_to_now(armature, profile)
    made = []
    with rest_pose(armature):
        for mesh in profile.body.meshes:
            for point in mesh.points:
                rig_bone = profile.rig.bone_map.get(point.bone)
                world = transforms.transform_points(skeleton.frame(point.bone), point.position)
                world = transforms.transform_points(to_now, world)
                empty = bpy.data.objects.new(f"{mesh.name}.{point.name}", None)
                empty.empty_display_type = "SPHERE"
                empty.empty_display_size = 0.01
                empty[POINT_PROPERTY] = f"{mesh.name}.{point.name}"
                empty[POINT_ARMATURE_PROPERTY] = armature.name
                collection.objects.link(empty)
                empty.parent = armature
                if rig_bone and rig_bone in armature.data.bones:
                    empty.parent_type = "BONE"
                    empty.parent_bone = rig_bone
                made.append((empty, world))
        bpy.context.view_layer.update()
        for empty, world in made:
            m = empty.matrix_world.copy()
            m.translation = world.tolist()
            empty.matrix_world = m
        bpy.context.view_layer.update()
    return [e for e, _ in made]


def apply_point_empties(armature: bpy.types.Object) -> tuple[int, list[str]]:
    """Read the point empties back into the stored profile (each point stays on its bone) and
    remove them. Returns how many points moved by more than 0.1 mm and the points whose empty
    was missing (those keep their place)."""
    profile = stored_avatar_profile(armature)
    if profile is None:
        raise ValueError(f"{armature.name!r} has no avatar profile; calibrate it first")
    empties = {o[POINT_PROPERTY]: o for o in point_empties(armature)}
    if not empties:
        raise ValueError(f"{armature.name!r} has no point empties to apply; use Edit Avatar "
                         "Points first")
    skeleton = profile.body.skeleton
    to_calibration = np.linalg.inv(_calibration_to_now(armature, profile))
    moved, lost = 0, []
    meshes = []
    with rest_pose(armature):
        for mesh in profile.body.meshes:
            points = []
            for point in mesh.points:
                key = f"{mesh.name}.{point.name}"
                empty = empties.get(key)
                if empty is None:
                    lost.append(key)
                    points.append(point)
                    continue
                world = transforms.transform_points(
                    to_calibration, np.array(empty.matrix_world.translation))
                local = transforms.transform_points(
                    transforms.rigid_inverse(skeleton.frame(point.bone)), world)
                if np.linalg.norm(local - point.position) > 1e-4:
                    moved += 1
                points.append(MeshPoint(point.name, point.bone, local))
            meshes.append(CrudeMesh(mesh.name, tuple(points), mesh.triangles))
    body = dataclasses.replace(profile.body, meshes=tuple(meshes))
    store_avatar_profile(armature, dataclasses.replace(profile, body=body))
    remove_point_empties(armature)
    return moved, lost


# ---------------------------------------------------------------------------- operators


class _ArmatureOperator:
    """Shared: ``execute`` looks up the armature named by the ``armature_name`` property and
    runs ``execute_on`` with it; a ValueError (ProfileError among them) or OSError from either is
    reported as the error and cancels the operator."""

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            armature = find_armature(self.armature_name)  # type: ignore[attr-defined]
            return self.execute_on(context, armature)
        except (ValueError, OSError) as error:
            self.report({"ERROR"}, str(error))  # type: ignore[attr-defined]
            return {"CANCELLED"}

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        """The operator's work on ``armature``; raise ValueError to report and cancel."""
        raise NotImplementedError


class SELFCONTACT_OT_clear_avatar_profile(_ArmatureOperator, bpy.types.Operator):
    """Detach the avatar profile stored on an armature"""

    bl_idname = "selfcontact.clear_avatar_profile"
    bl_label = "Clear Avatar Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(
        name="Armature",
        description="Name of the armature object whose avatar profile is cleared",
        default="",
    )

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        settings = object_settings(armature)
        had_profile = bool(settings.avatar_profile_json)
        settings.avatar_profile_json = ""
        if had_profile:
            logger.info("cleared the avatar profile of %r", armature.name)
            self.report({"INFO"}, f"Cleared the avatar profile of {armature.name!r}")
        else:
            logger.info("%r had no avatar profile to clear", armature.name)
            self.report({"INFO"}, f"{armature.name!r} had no avatar profile")
        return {"FINISHED"}


class SELFCONTACT_OT_detect_rig(_ArmatureOperator, bpy.types.Operator):
    """Map the armature's bones onto the canonical humanoid (replaces the stored mapping)"""

    bl_idname = "selfcontact.detect_rig"
    bl_label = "Detect Rig"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(name="Armature", description="Armature object to map",
                                  default="")
    rig: EnumProperty(name="Rig", items=RIG_PRESET_ITEMS, default="auto",
                      description="Bone-name preset of the rig")

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        mapping = detect_armature_mapping(armature, self.rig)
        store_mapping(armature, mapping)
        for note in mapping.notes:
            logger.info("%s: %s", armature.name, note)
        if not mapping.complete:
            self.report({"WARNING"}, f"{armature.name}: rig '{mapping.preset}', "
                        f"{mapping.unmapped_message()}")
            return {"FINISHED"}
        topo = mapping.topology
        assert topo is not None
        self.report({"INFO"}, f"{armature.name}: rig '{mapping.preset}' (score "
                    f"{mapping.score:.2f}), {topo.vertebrae} vertebrae, "
                    f"{'with' if topo.fingers else 'without'} fingers")
        return {"FINISHED"}


class SELFCONTACT_OT_calibrate_avatar(_ArmatureOperator, bpy.types.Operator):
    """Measure the avatar on its skinned rest mesh (capsules, crude meshes, skull, flex axes)
    and store the avatar profile on the armature"""

    bl_idname = "selfcontact.calibrate_avatar"
    bl_label = "Calibrate Avatar"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(name="Armature", description="Armature object to calibrate",
                                  default="")
    rig: EnumProperty(name="Rig", items=RIG_PRESET_ITEMS, default="auto",
                      description="Bone-name preset; Auto uses the stored mapping if any")

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        start = time.perf_counter()
        with window_progress(context, logger, "calibrating") as progress:
            calibration, mapping = calibrate_armature(armature, self.rig, progress)
        elapsed = time.perf_counter() - start
        warnings = f", {len(calibration.warnings)} warnings (see the log)" \
            if calibration.warnings else ""
        self.report({"INFO"}, f"Calibrated {armature.name!r} (rig '{mapping.preset}', "
                    f"{calibration.rays} rays, {elapsed:.2f} s){warnings}")
        return {"FINISHED"}


class SELFCONTACT_OT_edit_avatar_points(_ArmatureOperator, bpy.types.Operator):
    """Make one empty per crude-mesh point, parented to its bone, to drag by hand"""

    bl_idname = "selfcontact.edit_avatar_points"
    bl_label = "Edit Avatar Points"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(name="Armature", description="Armature whose points to edit",
                                  default="")

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        empties = create_point_empties(armature)
        self.report({"INFO"}, f"{len(empties)} point empties for {armature.name!r}: move them, "
                    "then Apply Avatar Points")
        return {"FINISHED"}


class SELFCONTACT_OT_apply_avatar_points(_ArmatureOperator, bpy.types.Operator):
    """Read the point empties back into the avatar profile and remove them"""

    bl_idname = "selfcontact.apply_avatar_points"
    bl_label = "Apply Avatar Points"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(name="Armature", description="Armature whose points to apply",
                                  default="")

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        moved, lost = apply_point_empties(armature)
        if lost:
            self.report({"WARNING"}, f"{len(lost)} point empties were missing and keep their "
                        f"place: {', '.join(lost)}")
        self.report({"INFO"}, f"Applied the points of {armature.name!r}: {moved} moved")
        return {"FINISHED"}


class SELFCONTACT_OT_export_avatar_profile(_ArmatureOperator, bpy.types.Operator):
    """Write the armature's avatar profile to a JSON file"""

    bl_idname = "selfcontact.export_avatar_profile"
    bl_label = "Export Avatar Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    armature_name: StringProperty(name="Armature", default="")
    filepath: StringProperty(name="File", subtype="FILE_PATH", default="")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.filepath:
            self.filepath = f"{self.armature_name or 'avatar'}.avatar.json"
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        if not self.filepath:
            raise ValueError("filepath is empty; expected the JSON file to write")
        profile = stored_avatar_profile(armature)
        if profile is None:
            raise ValueError(f"{armature.name!r} has no avatar profile; calibrate it first")
        path = Path(bpy.path.abspath(self.filepath))
        save_profile(profile, path)
        self.report({"INFO"}, f"Wrote the avatar profile of {armature.name!r} to {path}")
        return {"FINISHED"}


class SELFCONTACT_OT_import_avatar_profile(_ArmatureOperator, bpy.types.Operator):
    """Read an avatar profile from a JSON file and attach it to the armature"""

    bl_idname = "selfcontact.import_avatar_profile"
    bl_label = "Import Avatar Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(name="Armature", default="")
    filepath: StringProperty(name="File", subtype="FILE_PATH", default="")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute_on(self, context: bpy.types.Context, armature: bpy.types.Object) -> set[str]:
        path = Path(bpy.path.abspath(self.filepath))
        profile = loads_profile(path.read_text(encoding="utf-8"), str(path), AvatarProfile)
        assert isinstance(profile, AvatarProfile)
        lacking = sorted(f"{canonical} -> '{rig}'" for canonical, rig
                         in profile.rig.bone_map.items() if rig not in armature.data.bones)
        if lacking:
            raise ValueError(f"{path.name} maps {len(lacking)} bones that {armature.name!r} "
                             f"lacks: {', '.join(lacking[:5])}"
                             f"{' ...' if len(lacking) > 5 else ''}; expected a profile "
                             "calibrated on this rig")
        rig = dataclasses.replace(profile.rig, armature=armature.name)
        store_avatar_profile(armature, dataclasses.replace(profile, rig=rig))
        self.report({"INFO"}, f"Attached {path.name} to {armature.name!r}")
        return {"FINISHED"}


class SELFCONTACT_OT_toggle_avatar_overlay(bpy.types.Operator):
    """Show or hide the calibrated capsules, spheres, crude meshes and flex axes in the
    viewport"""

    bl_idname = "selfcontact.toggle_avatar_overlay"
    bl_label = "Toggle Avatar Overlay"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        from . import overlay

        shown = overlay.toggle()
        if bpy.app.background:
            self.report({"INFO"}, "The overlay draws only in a viewport (none when headless)")
        else:
            self.report({"INFO"}, f"Avatar overlay {'on' if shown else 'off'}")
        for area in getattr(context.screen, "areas", ()):
            if area.type == "VIEW_3D":
                area.tag_redraw()
        return {"FINISHED"}


OPERATOR_CLASSES: tuple[type[bpy.types.Operator], ...] = (
    SELFCONTACT_OT_clear_avatar_profile,
    SELFCONTACT_OT_detect_rig,
    SELFCONTACT_OT_calibrate_avatar,
    SELFCONTACT_OT_edit_avatar_points,
    SELFCONTACT_OT_apply_avatar_points,
    SELFCONTACT_OT_export_avatar_profile,
    SELFCONTACT_OT_import_avatar_profile,
    SELFCONTACT_OT_toggle_avatar_overlay,
)
