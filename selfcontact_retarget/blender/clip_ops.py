"""*Retarget Action*: a source armature's action (or a clip file) onto calibrated avatars.

The source armature's action is sampled frame by frame as it plays (its bones' world frames,
``armature_clip``) and retargeted like a clip file (``production.clips``): each target gets a
new action on a new NLA track that plays, with the window's progress counter, in one undo
step.
"""

from __future__ import annotations

import logging
from typing import ClassVar

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, StringProperty

from ..core.formats.clip import ClipError, SkeletonClip
from ..core.formats.profiles import ProfileError
from .bake import _armatures_to_bake, bake_frames, scene_fps
from .progress import window_progress
from .properties import scene_settings

__all__ = ["CLIP_OPERATOR_CLASSES", "SELFCONTACT_OT_retarget_action", "armature_clip"]

logger = logging.getLogger(__name__)


def armature_clip(armature: bpy.types.Object, action_name: str = "") -> SkeletonClip:
    """The armature's bones as they play ``action_name`` (its active action when empty) over
    the action's frame range, one sample per scene frame: world frames, Z up, metres. The
    armature's own action, slot and the scene's frame are put back afterwards."""
    scene = bpy.context.scene
    data = armature.animation_data or armature.animation_data_create()
    before = (data.action, getattr(data, "action_slot", None), scene.frame_current)
    action = bpy.data.actions.get(action_name) if action_name else data.action
    if action is None:
        raise ClipError(f"{armature.name}: no action "
                        f"{repr(action_name) if action_name else '(none is active)'} to "
                        "retarget; expected an action of the armature")
    try:
        data.action = action
        slots = getattr(action, "slots", None)
        if slots and hasattr(data, "action_slot") and data.action_slot is None:
            data.action_slot = slots[0]
        first, last = (round(v) for v in action.frame_range)
        bones = armature.pose.bones
        n = len(bones)
        names = tuple(b.name for b in bones)
        index = {name: k for k, name in enumerate(names)}
        parents = tuple(index[b.parent.name] if b.parent else -1 for b in bones)
        lengths = np.array([b.length for b in armature.data.bones])
        frames = []
        flat = np.empty(n * 16, dtype=np.float32)
        for frame in range(first, last + 1):
            scene.frame_set(frame)
            bones.foreach_get("matrix", flat)
            world = np.array(armature.matrix_world) @ flat.reshape(n, 4, 4).transpose(0, 2, 1)
            frames.append(world)
    finally:
        data.action = before[0]
        if before[1] is not None and hasattr(data, "action_slot"):
            data.action_slot = before[1]
        scene.frame_set(before[2])
    world = np.array(frames, dtype=np.float64)
    axes = world[..., :3, :3]
    scale = np.linalg.norm(axes, axis=-2, keepdims=True)
    rotations = axes / np.maximum(scale, 1e-12)
    positions = world[..., :3, 3]
    ends = np.full_like(positions, np.nan)
    leaves = [k for k in range(n) if k not in parents]
    # a leaf bone ends one length along its (scaled) +Y
    tips = positions + axes[..., :, 1] * lengths[None, :, None]
    ends[:, leaves] = tips[:, leaves]
    rate = scene_fps(scene)
    return SkeletonClip(names, parents, rotations, positions, ends, 1.0 / rate,
                        f"{armature.name}/{action.name}", "m")


class SELFCONTACT_OT_retarget_action(bpy.types.Operator):
    """Retarget a source armature's action (or a mocap clip file) onto the selected calibrated
    avatars, each into a new Action on a new NLA track, self-contacts kept"""

    bl_idname = "selfcontact.retarget_action"
    bl_label = "Retarget Action"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    source_armature: StringProperty(name="Source Armature", default="", description=(
        "The armature whose action is retargeted (empty: use Clip File)"))
    action_name: StringProperty(name="Action", default="", description=(
        "The source's action; empty: its active action"))
    filepath: StringProperty(name="Clip File", subtype="FILE_PATH", default="", description=(
        "A mocap clip (.bvh, .amc) instead of an armature"))
    armature_names: StringProperty(name="Targets", default="", description=(
        "Comma-separated calibrated armatures; empty: the selected calibrated armatures"))
    source_profile_path: StringProperty(name="Source Profile", subtype="FILE_PATH", description=(
        "The source's body as a user profile; empty: the parametric body fitted to its "
        "skeleton"), default="")
    skin_keep_out: BoolProperty(
        name="Keep Out of Skin", default=False,
        description="Also keep the hands and forearms out of each target's skin (not on a "
        "Rigify rig); off: the scene's Keep Out of Skin")
    reduce_degrees: FloatProperty(name="Key Reduction", default=0.0, min=0.0, max=10.0,
                                  description="Drop keys where interpolation stays within this "
                                  "rotation error (degrees)")

    def execute(self, context: bpy.types.Context) -> set[str]:
        from ..production.clips import clip_source, load_clip_source, solve_clip
        from .avatar_ops import find_armature, stored_avatar_profile

        profile_path = bpy.path.abspath(self.source_profile_path) or None
        rate = scene_fps(context.scene)
        skin = self.skin_keep_out or scene_settings(context.scene).skin_keep_out
        try:
            if self.source_armature:
                source_object = find_armature(self.source_armature)
                clip = armature_clip(source_object, self.action_name)
                source = clip_source(clip, clip.source.split("/")[-1], clip.source,
                                     profile_path)
            elif self.filepath:
                source_object = None
                _refuse_scene_file(bpy.path.abspath(self.filepath))
                source = load_clip_source(bpy.path.abspath(self.filepath), profile_path, rate)
            else:
                raise ValueError("no source: give source_armature (and action_name) or a "
                                 "clip filepath")
            targets = []
            for armature in _armatures_to_bake(context, self.armature_names):
                if armature is source_object:
                    continue
                profile = stored_avatar_profile(armature)
                if profile is None:
                    raise ValueError(f"{armature.name!r} has no avatar profile; calibrate it "
                                     "first")
                targets.append((armature, profile))
            if not targets:
                raise ValueError("no target armature besides the source")
            done = []
            with window_progress(context, logger, "retargeting", steps=1000) as progress:
                for k, (armature, profile) in enumerate(targets):
                    def step(solved: int, total: int, k: int = k,
                             name: str = armature.name) -> None:
                        progress((k + 0.9 * solved / total) / len(targets),
                                 f"{name}: {solved}/{total} frames")

                    _, frames, _, _ = solve_clip(source, profile, step, detail=False,
                                                 skin=skin)
                    done.append(bake_frames(armature, profile, frames, source.name,
                                            reduce_degrees=self.reduce_degrees))
                    progress((k + 1) / len(targets), f"{armature.name}: baked")
        except (ValueError, ProfileError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        names = ", ".join(f"{r.armature} -> {r.action}" for r in done)
        self.report({"INFO"}, f"Retargeted {source.name} ({len(source)} frames, source body: "
                              f"{source.body['body']}): {names}")
        return {"FINISHED"}


def _refuse_scene_file(path: str) -> None:
    """A file of Blender's own kinds is not imported behind the user's back into the open
    scene: ValueError saying how to retarget it."""
    from ..production.clips import is_scene_clip, parse_source_spec

    file = parse_source_spec(path)[0]
    if is_scene_clip(file):
        raise ValueError(f"{file.name}: import it (File > Import, or append from the .blend) "
                         "and give its armature as Source Armature; Clip File reads .bvh and "
                         ".amc")


CLIP_OPERATOR_CLASSES: tuple[type[bpy.types.Operator], ...] = (SELFCONTACT_OT_retarget_action,)
