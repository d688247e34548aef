"""Bake retargeted takes into Blender Actions.

One new Action per avatar and take (never an existing one): a slot for the armature, one layer
with one keyframe strip whose channel bag holds f-curves for the mapped bones only, written with
``keyframe_points.add`` + ``foreach_set`` (DESIGN section 8: the same path works on Blender 4.5
and 5.x). Each bone is keyed in its own rotation mode; location is keyed on the root-most mapped
bones and, with ``follow_joints``, on the bones that must move off their parents to land on
the solved joints (see ``production/rig_pose.py``). The bases come straight from the solver's
local rotations, each mapped bone's chain of constant matrices worked over the whole take
(``BasisChains.take_bases``), and every curve's values from them in one array. The action goes
on a new NLA track at the top of the armature's stack, as a strip named after the take that
plays (``takes.py``: earlier takes muted, an active action pushed down onto a muted track).

``bake_frames`` does the Blender part for poses already solved; ``bake_take`` solves and bakes
a take onto several armatures; ``SELFCONTACT_OT_bake_take`` is the operator around it.
"""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from ..core.formats.profiles import AvatarProfile, ProfileError, UserProfile, load_user_profile
from ..core.formats.take import Take, TakeError, read_take
from ..core.retarget.solver import AvatarFrames
from ..production.keys import (
    CHANNEL_PROPERTY,
    EULER_ORDERS,
    ROTATION_MODES,
    reduce_bone_keys,
    rotation_channels,
)
from ..production.resample import resample_avatar_frames
from ..production.rig_pose import RigPoseMap
from ..production.solving import build_solver
from .control_rig import control_keys, control_rig_solver, key_properties
from .kernel_wait import WaitsForKernels
from .progress import window_progress
from .properties import scene_settings
from .takes import add_take_track, grow_frame_range, keeps_frame_range, push_down_active_action

__all__ = ["BAKE_OPERATOR_CLASSES", "BakeResult", "SELFCONTACT_OT_bake_take", "bake_frames",
           "bake_take", "rig_pose_map", "scene_fps"]

logger = logging.getLogger(__name__)

Progress = Callable[[float, str], None]

_LINEAR = 1  # Keyframe.interpolation enum value of 'LINEAR'
_INTERPOLATION_DTYPE = np.uint8
"""The type of the byte ``BezTriple.ipo`` that ``interpolation`` is stored in: an array of it
is copied straight in by ``foreach_set``, where any other integer type goes key by key through
the enum setter (ten times slower, on Blender 4.5 and 5.x alike)."""

LOCATION_EPSILON = 1e-5
"""Metres: a bone whose basis translation stays below this over the take gets no location
keys (it stays at its rest offset)."""


@dataclass(frozen=True)
class BakeResult:
    """What one bake made: the action, its slot, the NLA track and strip, the frame range,
    how many f-curves and keys were written, and the seconds the bake took (solving not
    included)."""

    armature: str
    action: str
    slot: str
    track: str
    strip: str
    frame_start: float
    frame_end: float
    fcurves: int
    keys: int
    seconds: float
    pushed_down: str | None = None
    """The action the armature was playing, now on a muted NLA track (None: it played none)."""


def rig_pose_map(armature: bpy.types.Object, profile: AvatarProfile,
                 follow_joints: bool = True) -> RigPoseMap:
    """The canonical-to-rig map of ``armature`` (its bones as they are now); see
    ``production/rig_pose.py`` for ``follow_joints``."""
    bones = armature.data.bones
    n = len(bones)
    flat = np.empty(n * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", flat)
    rest = flat.reshape(n, 4, 4).transpose(0, 2, 1).astype(np.float64)
    return RigPoseMap.build(profile, [b.name for b in bones],
                            [b.parent.name if b.parent else None for b in bones], rest,
                            follow_joints)


def scene_fps(scene: bpy.types.Scene) -> float:
    return float(scene.render.fps) / float(scene.render.fps_base)


def _root_most(pm: RigPoseMap) -> np.ndarray:
    """(M,) whether each mapped bone has no mapped ancestor."""
    mapped = set(pm.mapped.tolist())
    out = np.zeros(len(pm.mapped), dtype=bool)
    for k, r in enumerate(pm.mapped):
        p = pm.parents[r]
        while p >= 0 and p not in mapped:
            p = pm.parents[p]
        out[k] = p < 0
    return out


def _new_fcurve(bag: "bpy.types.ActionChannelbag", path: str, index: int,
                group: "bpy.types.ActionGroup", co: np.ndarray,
                interpolation: np.ndarray) -> "bpy.types.FCurve":
    """One f-curve from its interleaved (frame, value) float32 ``co`` (2K,) and the K keys'
    ``interpolation`` (uint8, shared by every curve of the bone)."""
    # group_name= exists only from Blender 5.0; setting .group works on 4.5 too.
    fc = bag.fcurves.new(path, index=index)
    fc.group = group
    points = fc.keyframe_points
    points.add(len(interpolation))
    points.foreach_set("co", co)
    points.foreach_set("interpolation", interpolation)
    fc.update()
    return fc


def _interleaved(frames: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Keys ``frames`` (K,) and channel ``values`` (K, C) -> (C, 2K) float32 rows of
    interleaved (frame, value) pairs, one row per f-curve, ready for ``foreach_set("co")``."""
    co = np.empty((values.shape[1], len(frames), 2), dtype=np.float32)
    co[:, :, 0] = frames
    co[:, :, 1] = values.T
    return co.reshape(values.shape[1], -1)


@dataclass(frozen=True)
class _CurveLayout:
    """Where each mapped bone's f-curves sit among a bake's: bone k's are the curves
    ``first[k]`` to ``first[k + 1]``, its ``rotations[k]`` rotation channels (in its mode),
    then its location's x, y, z if it is keyed."""

    first: np.ndarray
    rotations: np.ndarray

    @classmethod
    def of(cls, modes: Sequence[str], with_location: np.ndarray) -> "_CurveLayout":
        """From the mapped bones' rotation modes (M,) and whether each has location keys."""
        rotations = np.array([3 if m in EULER_ORDERS else 4 for m in modes], dtype=np.int64)
        sizes = rotations + np.where(with_location, 3, 0)
        return cls(np.concatenate([[0], np.cumsum(sizes)]), rotations)

    @property
    def count(self) -> int:
        return int(self.first[-1])

    def curves(self, bone: int) -> slice:
        return slice(int(self.first[bone]), int(self.first[bone + 1]))

    def rotation(self, bone: int) -> slice:
        return slice(int(self.first[bone]), int(self.first[bone] + self.rotations[bone]))

    def location(self, bone: int) -> slice | None:
        start = int(self.first[bone] + self.rotations[bone])
        return slice(start, start + 3) if start < self.first[bone + 1] else None

    def located(self) -> list[int]:
        """The bones with location curves."""
        return [k for k in range(len(self.rotations)) if self.location(k) is not None]

    def reduced(self, frames: np.ndarray, values: np.ndarray, modes: Sequence[str],
                with_location: np.ndarray, degrees: float, metres: float) -> np.ndarray:
        """(M, F) which keys each mapped bone keeps (``production/keys.reduce_bone_keys``)
        from every curve's ``values`` (F, count), the bones of one rotation mode together."""
        keep = np.ones((len(modes), len(frames)), dtype=bool)
        if degrees <= 0:
            return keep
        for mode in sorted(set(modes)):
            bones = [k for k, m in enumerate(modes) if m == mode]
            rotation = np.stack([values[:, self.rotation(k)] for k in bones], axis=1)
            location = np.stack([values[:, self.location(k)] if with_location[k]
                                 else np.zeros((len(frames), 3)) for k in bones], axis=1)
            keep[bones] = reduce_bone_keys(frames, rotation, mode, degrees, location,
                                           with_location[bones], metres).T
        return keep

    def values(self, basis: np.ndarray, modes: Sequence[str]) -> np.ndarray:
        """(F, count) every curve's values from the mapped bones' bases (F, M, 4, 4) and
        their rotation modes (M,): the channels of all bones of one mode worked out together."""
        out = np.empty((len(basis), self.count))
        for mode in sorted(set(modes)):
            bones = [k for k, m in enumerate(modes) if m == mode]
            # all bones in one mode (the usual rig): their rotations as a view, not a copy
            rotations = (basis[..., :3, :3] if len(bones) == len(modes)
                         else basis[:, bones, :3, :3])
            channels = rotation_channels(rotations, mode)  # (F, M_mode, C)
            columns = np.concatenate([np.arange(self.first[k], self.first[k] + self.rotations[k])
                                      for k in bones])
            out[:, columns] = channels.reshape(len(basis), -1)
        moved = self.located()
        if moved:
            columns = (self.first[moved] + self.rotations[moved])[:, None] + np.arange(3)
            out[:, columns.ravel()] = basis[:, moved, :3, 3:].reshape(len(basis), -1)
        return out


def bake_frames(armature: bpy.types.Object, profile: AvatarProfile, frames: AvatarFrames,
                take_name: str, *, frame_start: float | None = None, fps: float | None = None,
                reduce_degrees: float = 0.0, reduce_metres: float = 1e-3,
                follow_joints: bool = True, resample: bool = True,
                keep_frame_range: bool | None = None,
                progress: Progress | None = None) -> BakeResult:
    """Bake solved poses ``frames`` of ``armature`` (calibrated as ``profile``) into a new
    action on a new NLA track named ``take_name`` at the top of its stack (see ``takes.py``:
    the earlier takes muted, an active action pushed down). Times map to frames at ``fps`` (the
    scene's by default) from ``frame_start`` (the scene's start by default); with ``resample``
    the keys land on whole frames, the poses slerped between the solved samples
    (``production/resample.py``), else on the samples' own (sub-)frames. The scene's frame
    range grows to hold the take unless ``keep_frame_range`` (None: the scene's setting). With
    ``reduce_degrees`` > 0, keys are dropped where linear interpolation stays within that
    rotation error (and ``reduce_metres`` of location). ``follow_joints`` (see
    ``production/rig_pose.py``) keys location wherever a bone must move off its parent to land
    on the solved joint; off, only the root-most mapped bones get location keys."""
    if armature.type != "ARMATURE":
        raise ValueError(f"object {armature.name!r} is a {armature.type.lower()}, expected an "
                         "armature")
    if len(frames.times) == 0:
        raise ValueError(f"take {take_name!r} has no frames to bake")
    control = control_rig_solver(armature, profile)  # a control rig: keys on its controls
    report = progress or (lambda fraction, text: None)
    start = time.perf_counter()
    scene = bpy.context.scene
    rate = scene_fps(scene) if fps is None else float(fps)
    first = float(scene.frame_start if frame_start is None else frame_start)
    if resample:
        frames = resample_avatar_frames(frames, rate)
        key_frames = first + np.arange(len(frames.times), dtype=np.float64)
    else:
        key_frames = first + (frames.times - frames.times[0]) * rate
    if control is None:
        pm = rig_pose_map(armature, profile, follow_joints)
        basis = pm.basis_chains().take_bases(frames.local_quats, frames.root)  # (F, M, 4, 4)
        keyed = [pm.rig_bones[r] for r in pm.mapped]
        # location curves only where the bone does move (the rest stay at the rest offset)
        moves = np.abs(basis[..., :3, 3]).max(axis=(0, 2)) > LOCATION_EPSILON
        with_location = pm.translated & (moves | _root_most(pm))
        properties: tuple[tuple[str, str, float], ...] = ()
    else:
        basis = control.bases(frames.local_quats, frames.root)  # (F, C, 4, 4)
        keyed, with_location = control_keys(armature, control, basis, LOCATION_EPSILON)
        properties = control.control_map.properties
    pose_bones = armature.pose.bones
    modes = [pose_bones[name].rotation_mode for name in keyed]
    switched = [name for name, m in zip(keyed, modes, strict=True) if m not in ROTATION_MODES]
    modes = [m if m in ROTATION_MODES else "QUATERNION" for m in modes]
    layout = _CurveLayout.of(modes, with_location)
    values = layout.values(basis, modes)

    action = bpy.data.actions.new(f"{take_name}.{armature.name}")
    slot = action.slots.new(id_type="OBJECT", name=armature.name)
    layer = action.layers.new("Self-Contact")
    bag = layer.strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
    keeps = layout.reduced(key_frames, values, modes, with_location, reduce_degrees,
                           reduce_metres)
    # every curve's (frame, value) pairs in one conversion where every key stays
    every_co = _interleaved(key_frames, values) if all(k.all() for k in keeps) else None
    total = len(keyed)
    keys = 0
    for k, name in enumerate(keyed):
        keep = keeps[k]
        curves = layout.curves(k)
        co = (every_co[curves] if every_co is not None
              else _interleaved(key_frames[keep], values[keep][:, curves]))
        group = bag.groups.new(name)
        bone_path = f'pose.bones["{bpy.utils.escape_identifier(name)}"]'
        interpolation = np.full(int(keep.sum()), _LINEAR, dtype=_INTERPOLATION_DTYPE)
        rotations = int(layout.rotations[k])
        for c, curve in enumerate(co):
            path, index = ((f"{bone_path}.{CHANNEL_PROPERTY[modes[k]]}", c) if c < rotations
                           else (f"{bone_path}.location", c - rotations))
            _new_fcurve(bag, path, index, group, curve, interpolation)
        keys += len(interpolation) * len(co)
        if k % 8 == 7 or k == total - 1:
            report(0.9 * (k + 1) / total, f"{armature.name}: {k + 1}/{total} bones keyed")
    fcurves = layout.count + key_properties(bag, properties, key_frames[0], key_frames[-1])
    if switched:
        logger.warning("%s: bones %s had an unknown rotation mode; keyed as quaternions",
                       armature.name, switched)

    pushed_down = push_down_active_action(armature)
    track, strip = add_take_track(armature, action, slot, take_name,
                                  int(np.floor(key_frames[0])))
    if not (keeps_frame_range(scene) if keep_frame_range is None else keep_frame_range):
        grow_frame_range(scene, key_frames[0], key_frames[-1])
    seconds = time.perf_counter() - start
    report(1.0, f"{armature.name}: baked {keys} keys into {action.name!r}")
    logger.debug("%s: baked %d frames of %r into action %r (%d f-curves, %d keys) in %.2f s",
                armature.name, len(frames.times), take_name, action.name, fcurves, keys,
                seconds)
    return BakeResult(armature.name, action.name, slot.name_display, track.name, strip.name,
                      float(key_frames[0]), float(key_frames[-1]), fcurves, keys, seconds,
                      pushed_down)


def bake_take(take: Take, take_name: str, user: UserProfile,
              avatars: Sequence[tuple[bpy.types.Object, AvatarProfile]], *,
              frame_start: float | None = None, reduce_degrees: float = 0.0,
              follow_joints: bool = True, resample: bool = True,
              progress: Progress | None = None, skin: bool = False) -> list[BakeResult]:
    """Retarget ``take`` onto every (armature, profile) of ``avatars`` and bake each (see
    :func:`bake_frames` for ``resample``); ``skin`` keeps the hands and forearms out of each
    avatar's skin too (``RetargetSolver``'s keep-out)."""
    report = progress or (lambda fraction, text: None)
    results = []
    n = len(avatars)
    for i, (armature, profile) in enumerate(avatars):
        def part(fraction: float, text: str, i: int = i) -> None:
            report((i + fraction) / n, text)

        solver = build_solver(user, profile, skin=skin)
        solved = solver.solve(take, lambda done, total, a=armature.name: part(
            0.5 * done / max(total, 1), f"{a}: solved {done}/{total} frames"))
        results.append(bake_frames(armature, profile, solved, take_name,
                                   frame_start=frame_start, reduce_degrees=reduce_degrees,
                                   follow_joints=follow_joints, resample=resample,
                                   progress=lambda f, t: part(0.5 + 0.5 * f, t)))
    return results


def _armatures_to_bake(context: bpy.types.Context, names: str) -> list[bpy.types.Object]:
    from .avatar_ops import find_armature
    from .properties import has_avatar_profile

    if names.strip():
        return [find_armature(n.strip()) for n in names.split(",") if n.strip()]
    selected = [o for o in getattr(context, "selected_objects", None) or ()
                if o.type == "ARMATURE" and has_avatar_profile(o)]
    if selected:
        return selected
    active = getattr(context, "active_object", None)
    if active is not None and active.type == "ARMATURE":
        return [active]
    raise ValueError("no armature to bake onto: select calibrated armatures or give "
                     "armature_names")


class SELFCONTACT_OT_bake_take(WaitsForKernels, bpy.types.Operator):
    """Retarget a take onto the selected calibrated avatars, each into a new Action pushed as
    an NLA strip named after the take"""

    bl_idname = "selfcontact.bake_take"
    bl_label = "Bake Take"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    take_path: StringProperty(name="Take", subtype="FILE_PATH", default="",
                              description="The take file (.take) to retarget")
    armature_names: StringProperty(
        name="Armatures", default="",
        description="Comma-separated armatures to bake onto; empty: the selected calibrated "
        "armatures (or the active one)")
    user_profile_path: StringProperty(
        name="User Profile", subtype="FILE_PATH", default="",
        description="The performer's profile; empty: the scene's User Profile")
    reduce_degrees: FloatProperty(
        name="Key Reduction", default=0.0, min=0.0, max=10.0, unit="NONE",
        description="Drop keys where interpolation stays within this rotation error (degrees); "
        "0 keeps a key on every frame")
    follow_joints: BoolProperty(
        name="Follow Joints", default=True,
        description="Move bones whose canonical joint sits off the rig's bone head (clavicles, "
        "finger bases) so contacts land where they were solved; off keeps every bone on its "
        "parent")
    source_rate: BoolProperty(
        name="Keep Source Rate", default=False,
        description="Key the take's own samples, on sub-frames where its rate is not the "
        "scene's; off: keys on the scene's whole frames, poses interpolated between samples")
    frame_start: IntProperty(name="Start Frame", default=-1,
                             description="Frame of the take's first sample; -1: the scene's "
                             "start frame")
    skin_keep_out: BoolProperty(
        name="Keep Out of Skin", default=False,
        description="Also keep the hands and forearms out of the avatar's skin (not on a "
        "Rigify rig); off: the scene's Keep Out of Skin")

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.take_path:
            context.window_manager.fileselect_add(self)
            return {"RUNNING_MODAL"}
        return self.execute(context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        return self.run_when_ready(context, self._bake)

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        return self.wait_modal(context, event) or {"PASS_THROUGH"}

    def _bake(self, context: bpy.types.Context) -> set[str]:
        from .avatar_ops import stored_avatar_profile

        try:
            user_path = self.user_profile_path or scene_settings(context.scene).user_profile_path
            if not user_path:
                raise ValueError("no user profile: set the scene's User Profile or "
                                 "user_profile_path")
            user = load_user_profile(bpy.path.abspath(user_path))
            if not self.take_path:
                raise ValueError("take_path is empty; expected a .take file")
            path = Path(bpy.path.abspath(self.take_path))
            take = read_take(path)
            for problem in take.problems:
                self.report({"WARNING"}, f"{path.name}: {problem}")
            avatars = []
            for armature in _armatures_to_bake(context, self.armature_names):
                profile = stored_avatar_profile(armature)
                if profile is None:
                    raise ValueError(f"{armature.name!r} has no avatar profile; calibrate it "
                                     "first")
                avatars.append((armature, profile))
            with window_progress(context, logger, "baking", steps=1000,
                                 level=logging.DEBUG) as progress:
                results = bake_take(take, path.stem, user, avatars,
                                    frame_start=None if self.frame_start < 0
                                    else self.frame_start,
                                    reduce_degrees=self.reduce_degrees,
                                    follow_joints=self.follow_joints,
                                    resample=not self.source_rate, progress=progress,
                                    skin=self.skin_keep_out
                                    or scene_settings(context.scene).skin_keep_out)
        except (ValueError, ProfileError, TakeError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        names = ", ".join(f"{r.armature} -> {r.action}" for r in results)
        self.report({"INFO"}, f"Baked {path.name} ({len(take)} frames): {names}")
        return {"FINISHED"}


BAKE_OPERATOR_CLASSES: tuple[type[bpy.types.Operator], ...] = (SELFCONTACT_OT_bake_take,)
