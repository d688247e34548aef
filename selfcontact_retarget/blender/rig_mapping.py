"""Map an armature onto the canonical humanoid: read its bones, apply ``core.model.rig_matching``
(or, where names fail, ``core.model.skeleton_mapping``), and keep the mapping on the armature
(``Object.selfcontact.rig_bone_map``) where the panel edits it per bone."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import bpy

from ..core.formats.bone_map_file import load_bone_map, mapping_from_file
from ..core.model.humanoid import FINGERS, SIDES, Topology
from ..core.model.rig_bones import RigMapping, slot_names
from ..core.model.rig_matching import detect_rig, mapping_from_bone_map
from ..core.model.rig_presets import NAMES_PRESET, PRESETS
from ..core.model.skeleton_mapping import STRUCTURE_PRESET, SkeletonRest, map_by_structure
from .properties import object_settings
from .scene_arrays import armature_bones, armature_rest

__all__ = ["RIG_PRESET_ITEMS", "apply_bone_map_file", "armature_mapping", "armature_skeleton",
           "detect_armature_mapping", "store_mapping", "stored_mapping", "vrm_humanoid_table"]

logger = logging.getLogger(__name__)

RIG_PRESET_ITEMS = [
    ("auto", "Auto-detect", "Score every preset on the bone names and keep the best"),
    *((name, preset.label, f"Map with the {preset.label} bone names")
      for name, preset in PRESETS.items()),
    (STRUCTURE_PRESET, "By structure", "Map from the hierarchy and the rest pose, whatever "
     "the bones are called"),
]


def _camel(snake: str) -> str:
    head, *rest = snake.split("_")
    return head + "".join(w.capitalize() for w in rest)


def vrm_humanoid_table(armature: bpy.types.Object) -> dict[str, str] | None:
    """The VRM humanoid assignment (humanoid bone name -> rig bone name) stored by the VRM
    add-on on ``armature``, or None when the add-on's data is not there."""
    ext = getattr(armature.data, "vrm_addon_extension", None)
    if ext is None:
        return None
    table: dict[str, str] = {}
    try:
        if getattr(ext, "spec_version", "") == "0.0":
            for item in ext.vrm0.humanoid.human_bones:
                if item.node.bone_name:
                    table[str(item.bone)] = item.node.bone_name
        else:
            human_bones = ext.vrm1.humanoid.human_bones
            for name, prop in human_bones.human_bone_name_to_human_bone().items():
                bone = prop.node.bone_name
                if bone:
                    key = getattr(name, "value", str(name))
                    table[_camel(key) if "_" in key else key] = bone
    except (AttributeError, TypeError) as error:
        # A VRM add-on version whose data is shaped differently: map by names instead.
        logger.warning("could not read the VRM humanoid of %r (%s); matching bone names",
                       armature.name, error)
        return None
    return table or None


def armature_skeleton(armature: bpy.types.Object) -> SkeletonRest:
    """The armature's bones as the structure mapper reads them (world space, Z up)."""
    rest = armature_rest(armature)
    bones = armature_bones(armature)
    world = rest.armature_matrix
    return SkeletonRest.of(rest.names, bones.parents,
                           rest.heads @ world[:3, :3].T + world[:3, 3],
                           rest.tails @ world[:3, :3].T + world[:3, 3])


def detect_armature_mapping(armature: bpy.types.Object, preset: str = "auto") -> RigMapping:
    """Map ``armature`` with ``preset`` ('auto' scores every preset; a VRM humanoid stored by
    the VRM add-on is used when present). When names leave required bones unmapped, 'auto'
    maps by structure (the hierarchy and rest geometry) instead, and 'structure' always does."""
    if preset == STRUCTURE_PRESET:
        return _by_structure(armature)
    mapping = detect_rig(armature_bones(armature), preset, vrm_humanoid_table(armature))
    if mapping.complete or preset != "auto":
        return mapping
    structure = _by_structure(armature)
    if not structure.complete:
        return mapping
    return dataclasses.replace(structure, notes=(
        f"bone names leave {len(mapping.unmapped)} required bones unmapped (rig "
        f"'{mapping.preset}'); mapped by structure", *structure.notes))


def _by_structure(armature: bpy.types.Object) -> RigMapping:
    result = map_by_structure(armature_skeleton(armature))
    weak = [m for m in result.matches if m.confidence < 0.6]
    notes = [f"{m.canonical} <- '{m.bone}' is a weak guess ({m.confidence:.2f}: {m.reason})"
             for m in weak[:6]]
    for line in result.report():
        logger.debug("%s: %s", armature.name, line)
    return dataclasses.replace(result.mapping, notes=(*result.mapping.notes, *notes))


def _rows(mapping: RigMapping) -> list[str]:
    """The canonical bones to list for a mapping: every slot of its topology, or, when it is
    incomplete, the slots it filled and the required ones it missed."""
    if mapping.topology is not None:
        return list(slot_names(mapping.topology))
    vertebrae = sum(1 for k in mapping.bone_map if k.startswith("spine_"))
    fingers = any(k.split("_")[0] in FINGERS for k in mapping.bone_map)
    rows = list(slot_names(Topology(vertebrae=max(1, vertebrae), clavicle_vertebra=1,
                                    fingers=fingers)))
    return rows + [k for k in mapping.bone_map if k not in rows]


def store_mapping(armature: bpy.types.Object, mapping: RigMapping) -> None:
    """Write ``mapping`` onto the armature: one row per canonical bone (empty when unmapped)."""
    settings = object_settings(armature)
    settings.rig_preset = mapping.preset
    rows = settings.rig_bone_map
    rows.clear()
    for canonical in _rows(mapping):
        row = rows.add()
        row.canonical = canonical
        row.bone = mapping.bone_map.get(canonical, "")
    settings.rig_bone_map_index = 0


def stored_mapping(armature: bpy.types.Object) -> RigMapping | None:
    """The mapping kept on the armature (with the panel's edits), or None before one is made."""
    settings = object_settings(armature)
    if not len(settings.rig_bone_map):
        return None
    table = {row.canonical: row.bone for row in settings.rig_bone_map if row.bone}
    mapping = mapping_from_bone_map(armature_bones(armature), table,
                                    settings.rig_preset or NAMES_PRESET)
    return _with_toes(armature, mapping)


def _with_toes(armature: bpy.types.Object, mapping: RigMapping) -> RigMapping:
    """``mapping`` with each foot's toe bone (the foot's child) when the rig has one."""
    if mapping.toe_bones:
        return mapping
    toes = {}
    bones = armature.data.bones
    for side in SIDES:
        foot = mapping.bone_map.get(f"foot_{side}")
        if foot and foot in bones and bones[foot].children:
            toes[side] = sorted(bones[foot].children, key=lambda b: b.name)[0].name
    return dataclasses.replace(mapping, toe_bones=toes)


def armature_mapping(armature: bpy.types.Object, preset: str = "auto") -> RigMapping:
    """The mapping to calibrate with: the stored one (edits win) when ``preset`` is 'auto' and
    the armature has one, else a fresh detection, which is then stored."""
    if preset == "auto":
        stored = stored_mapping(armature)
        if stored is not None:
            return stored
    mapping = detect_armature_mapping(armature, preset)
    store_mapping(armature, mapping)
    return mapping


def apply_bone_map_file(armature: bpy.types.Object, path: str | Path,
                        require_complete: bool = False) -> RigMapping:
    """Map ``armature`` with the bone map file at ``path`` and store that mapping on it (also
    when incomplete, so the panel shows which bones the armature lacks). ``require_complete``:
    a ValueError naming the bones the map leaves unmapped (or names and the armature lacks)."""
    mapping = mapping_from_file(armature_bones(armature), load_bone_map(path))
    store_mapping(armature, mapping)
    if require_complete and not mapping.complete:
        raise ValueError(f"the bone map {path} does not fit {armature.name!r}: "
                         f"{mapping.unmapped_message()}")
    return mapping
