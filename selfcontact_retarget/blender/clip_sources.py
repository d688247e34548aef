"""Clips in files that only Blender reads: the armature animation of a .blend, an FBX or a
glTF/GLB, loaded with Blender's own importers (into an empty file; a .blend is opened) and
sampled as it plays, one pose per scene frame (``clip_ops.armature_clip``).

Which armature and which action: ``FILE:ACTION`` names the action; the armature is the one
that plays it (its active action, or a strip of its NLA), else the only armature in the file.
Without an action, the one armature that has an active action. Anything else is one clear
error naming what the file holds.

A character whose armature deforms a mesh is calibrated exactly as an avatar is (its skin
included), and that calibration is the source's body; where it cannot be calibrated (bones
that do not map, no faces), the clip keeps the body fitted to its skeleton and the reason is
kept for the report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import bpy

from ..core.formats.clip import ClipError, SkeletonClip
from ..core.formats.profiles import AvatarProfile
from ..production.clips import SCENE_CLIP_SUFFIXES, is_scene_clip, parse_source_spec
from .avatar_ops import calibrate_armature, open_avatar_file
from .clip_ops import armature_clip
from .scene_arrays import skinned_meshes

__all__ = ["SceneClip", "read_scene_clip", "read_source_clip"]


@dataclass(frozen=True, eq=False)
class SceneClip:
    """A clip read through Blender: the ``clip``, and the ``character`` that played it
    calibrated as an avatar when its armature deforms a mesh (None when it does not, or when
    it could not be calibrated: ``not_calibrated`` says why)."""

    clip: SkeletonClip
    character: AvatarProfile | None = None
    not_calibrated: str = ""

logger = logging.getLogger(__name__)

def read_source_clip(spec: str) -> tuple[Path, SceneClip | None]:
    """A ``--source CLIP[:ACTION]``'s file, and its clip if Blender reads it (None for a .bvh
    or an .amc, which ``production.clips.load_clip_source`` reads)."""
    path, action = parse_source_spec(spec)
    return path, (read_scene_clip(path, action) if is_scene_clip(path) else None)


def read_scene_clip(path: Path, action: str | None = None) -> SceneClip:
    """The clip that ``path`` holds: ``action`` (None: the active one) played by its
    armature, sampled at the file's scene rate (an FBX sets it from its own; a glTF is keyed
    at the scene's), and its character's calibration. Replaces the open file (the extension
    registered, to calibrate). ClipError when the file cannot be read or holds no such
    armature animation."""
    if not is_scene_clip(path):
        raise ClipError(f"{path}: expected a {', '.join(SCENE_CLIP_SUFFIXES)} file here")
    try:
        open_avatar_file(path)
    except ValueError as exc:
        raise ClipError(str(exc)) from None
    armature, name = _source_armature(path, action)
    clip = armature_clip(armature, name)
    if len(clip) < 1:
        raise ClipError(f"{path}: the action {name!r} has no frames")
    logger.info("%s: %d frames of %s on %s", path, len(clip), name, armature.name)
    if not skinned_meshes(armature):
        return SceneClip(clip)
    try:
        character = calibrate_armature(armature)[0].profile
    except ValueError as exc:
        logger.warning("%s: %s deforms a mesh but cannot be calibrated (%s); its body is "
                       "fitted to its skeleton", path, armature.name, exc)
        return SceneClip(clip, None, str(exc))
    return SceneClip(clip, character)


def _source_armature(path: Path, action: str | None) -> tuple[bpy.types.Object, str]:
    """The armature that plays ``action`` (None: the one with an active action) and the
    action's name."""
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if not armatures:
        raise ClipError(f"{path}: the file has no armature; expected an animated skeleton")
    if action is None:
        playing = [a for a in armatures if _active_action(a) is not None]
        if len(playing) == 1:
            return playing[0], _active_action(playing[0]).name
        if not playing:
            raise ClipError(f"{path}: no armature has an active action; name one of its "
                            f"actions as {path.name}:ACTION ({_action_list()})")
        names = ", ".join(sorted(a.name for a in playing))
        raise ClipError(f"{path}: several armatures play an action ({names}); name the action "
                        f"as {path.name}:ACTION")
    if action not in bpy.data.actions:
        raise ClipError(f"{path}: no action {action!r}; the file has {_action_list()}")
    wanted = bpy.data.actions[action]
    players = [a for a in armatures if _active_action(a) is wanted or wanted in _strip_actions(a)]
    candidates = players or armatures
    if len(candidates) == 1:
        return candidates[0], action
    names = ", ".join(sorted(a.name for a in candidates))
    raise ClipError(f"{path}: the action {action!r} could be played by any of {names}; "
                    "expected one armature to play it (assign it as that armature's action)")


def _active_action(armature: bpy.types.Object) -> bpy.types.Action | None:
    data = armature.animation_data
    return None if data is None else data.action


def _strip_actions(armature: bpy.types.Object) -> set[bpy.types.Action]:
    data = armature.animation_data
    if data is None:
        return set()
    return {s.action for t in data.nla_tracks for s in t.strips if s.action is not None}


def _action_list() -> str:
    names = sorted(a.name for a in bpy.data.actions)
    return f"actions {', '.join(names)}" if names else "no actions"
