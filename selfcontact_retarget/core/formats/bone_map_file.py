"""Bone maps as files: a rig's canonical -> rig bone table saved, loaded and shared (bpy-free).

A map file is JSON::

    {"format": "selfcontact_retarget.bone_map", "version": 1, "preset": "mpfb",
     "bones": {"pelvis": "pelvis", "spine_01": "spine_01", ...},
     "toes": {"l": "ball_l"}, "finger_tips": {"index_tip_l": "index_04_l"}}

``bones`` is required, the rest optional. Applied to a rig (:func:`mapping_from_file`), every
entry must name a bone the rig has; those it lacks are listed by name in the mapping's
``unmapped`` (so a map made for one rig and applied to another says which bones are missing).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..model.humanoid import FINGERS, SIDES, Topology, finger_joint_name
from ..model.rig_bones import RigBones, RigMapping, slot_names
from ..model.rig_matching import mapping_from_bone_map

BONE_MAP_FORMAT = "selfcontact_retarget.bone_map"
BONE_MAP_VERSION = 1

__all__ = ["BONE_MAP_FORMAT", "BONE_MAP_VERSION", "BoneMapError", "BoneMapFile",
           "load_bone_map", "mapping_from_file", "save_bone_map"]


class BoneMapError(ValueError):
    """A bone map file that cannot be read; the message names the file and the field."""


_TIPS = frozenset(finger_joint_name(f, "tip", s) for s in SIDES for f in FINGERS)
_CANONICAL = frozenset(slot_names(Topology(vertebrae=1, clavicle_vertebra=1, fingers=True)))
_SPINE = re.compile(r"spine_\d\d")


def _known(canonical: str) -> bool:
    return canonical in _CANONICAL or bool(_SPINE.fullmatch(canonical))


@dataclass(frozen=True)
class BoneMapFile:
    """A bone map as a file holds it: canonical bone -> rig bone, each foot's toe bone, each
    fingertip's tip bone, and the preset the map came from."""

    bones: Mapping[str, str]
    preset: str = "file"
    toes: Mapping[str, str] = field(default_factory=dict)
    finger_tips: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def of(cls, mapping: RigMapping) -> BoneMapFile:
        return cls(dict(mapping.bone_map), mapping.preset, dict(mapping.toe_bones),
                   dict(mapping.finger_tips))

    def to_json(self) -> dict:
        return {"format": BONE_MAP_FORMAT, "version": BONE_MAP_VERSION, "preset": self.preset,
                "bones": dict(self.bones), "toes": dict(self.toes),
                "finger_tips": dict(self.finger_tips)}

    @classmethod
    def from_json(cls, doc: object, where: str = "bone map") -> BoneMapFile:
        if not isinstance(doc, dict):
            raise BoneMapError(f"{where}: expected a JSON object, got {type(doc).__name__}")
        if doc.get("format") != BONE_MAP_FORMAT:
            raise BoneMapError(f"{where}: 'format' is {doc.get('format')!r}; expected "
                               f"{BONE_MAP_FORMAT!r}")
        version = doc.get("version")
        if not isinstance(version, int) or not 1 <= version <= BONE_MAP_VERSION:
            raise BoneMapError(f"{where}: 'version' is {version!r}; this version reads "
                               f"1 to {BONE_MAP_VERSION}")
        preset = doc.get("preset", "file")
        if not isinstance(preset, str):
            raise BoneMapError(f"{where}: 'preset' must be a string, got {preset!r}")
        tables = {}
        for key, required in (("bones", True), ("toes", False), ("finger_tips", False)):
            table = doc.get(key, {} if not required else None)
            if table is None:
                raise BoneMapError(f"{where}: 'bones' is missing; expected an object of "
                                   "canonical bone -> rig bone")
            if not isinstance(table, dict) or not all(
                    isinstance(k, str) and isinstance(v, str) for k, v in table.items()):
                raise BoneMapError(f"{where}: '{key}' must be an object of strings to strings")
            tables[key] = {k: v for k, v in table.items() if v}
        unknown = [k for k in tables["bones"] if not _known(k)]
        if unknown:
            raise BoneMapError(f"{where}: 'bones' names {unknown[0]!r}, which is not a "
                               "canonical bone (expected pelvis, spine_01.., head, upperarm_l, "
                               "index_02_r, ...)")
        bad_toes = [k for k in tables["toes"] if k not in SIDES]
        if bad_toes:
            raise BoneMapError(f"{where}: 'toes' has side {bad_toes[0]!r}; expected 'l' or 'r'")
        bad_tips = [k for k in tables["finger_tips"] if k not in _TIPS]
        if bad_tips:
            raise BoneMapError(f"{where}: 'finger_tips' names {bad_tips[0]!r}; expected a "
                               "fingertip such as 'index_tip_l'")
        return cls(tables["bones"], preset, tables["toes"], tables["finger_tips"])


def save_bone_map(path: str | os.PathLike[str], bone_map: BoneMapFile | RigMapping,
                  overwrite: bool = False) -> Path:
    """Write ``bone_map`` to ``path`` (never over an existing file unless ``overwrite``)."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise FileExistsError(f"{p} exists; choose another name or allow overwriting it")
    doc = (bone_map if isinstance(bone_map, BoneMapFile) else BoneMapFile.of(bone_map)).to_json()
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, p)
    return p


def load_bone_map(path: str | os.PathLike[str]) -> BoneMapFile:
    """Read a bone map file; :class:`BoneMapError` naming the file and what is wrong."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise BoneMapError(f"cannot read the bone map {p}: {exc.strerror or exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BoneMapError(f"{p}: not JSON (line {exc.lineno}: {exc.msg})") from None
    return BoneMapFile.from_json(doc, str(p))


def mapping_from_file(bones: RigBones, bone_map: BoneMapFile) -> RigMapping:
    """The mapping ``bone_map`` gives the rig ``bones``: entries naming bones the rig lacks are
    listed, by name, among the mapping's unmapped bones (the mapping is then incomplete)."""
    mapping = mapping_from_bone_map(bones, bone_map.bones, bone_map.preset)
    lacking = [f"{what} (mapped to '{rig}', which the armature lacks)"
               for table, kind in ((bone_map.toes, "toe"), (bone_map.finger_tips, ""))
               for what, rig in ((f"{kind}_{k}" if kind else k, v) for k, v in table.items())
               if rig not in bones.index]
    toes = {k: v for k, v in bone_map.toes.items() if v in bones.index} or mapping.toe_bones
    tips = ({k: v for k, v in bone_map.finger_tips.items() if v in bones.index}
            or mapping.finger_tips)
    return replace(mapping, toe_bones=toes, finger_tips=tips,
                   unmapped=(*mapping.unmapped, *lacking),
                   topology=None if lacking else mapping.topology)
