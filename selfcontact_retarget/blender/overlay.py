"""Viewport overlay: the calibrated capsules, skull sphere, crude-mesh triangles and flex axes
of every avatar that has a profile, drawn over the armature at its current pose.

The geometry is plain numpy (:func:`profile_lines`, :func:`posed_canonical_frames`) so it is
tested headless; only :func:`_draw` touches the GPU module, and the draw handler is never added
when Blender runs without a window (``bpy.app.background``), so headless runs cannot break.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import bpy
import numpy as np
from numpy.typing import NDArray

from ..core.formats.profiles import AvatarProfile, ProfileError, loads_profile
from ..core.geometry import transforms
from .properties import object_settings
from .registry import is_registered
from .scene_arrays import matrix_array

__all__ = ["OverlayLines", "is_enabled", "posed_canonical_frames", "profile_lines", "toggle"]

logger = logging.getLogger(__name__)
Array = NDArray[np.float64]

SURFACE_COLOUR = (0.2, 0.8, 1.0, 0.8)
MESH_COLOUR = (1.0, 0.8, 0.2, 0.9)
AXIS_COLOUR = (1.0, 0.2, 0.2, 1.0)
CIRCLE_SEGMENTS = 16

_state: dict[str, object] = {"enabled": False, "handle": None}
_cache: dict[str, tuple[str, AvatarProfile]] = {}


@dataclass(frozen=True)
class OverlayLines:
    """Line segments to draw, each (N, 2, 3) in world space: surface elements (capsules and
    the skull), crude-mesh triangle edges, and flex axes."""

    surfaces: Array
    meshes: Array
    axes: Array


def _circle(centre: Array, axis: Array, radius: float) -> Array:
    """Segments (CIRCLE_SEGMENTS, 2, 3) of a circle around ``axis``."""
    a = transforms.normalized(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = transforms.normalized(np.cross(a, helper))
    v = np.cross(a, u)
    t = np.linspace(0.0, 2 * np.pi, CIRCLE_SEGMENTS + 1)
    pts = centre + radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def profile_lines(profile: AvatarProfile, frames: Array, axis_length: float = 0.05) -> OverlayLines:
    """The overlay of ``profile`` with its canonical bones at world ``frames`` (B, 4, 4)."""
    body = profile.body
    topo = body.topology
    lengths = body.skeleton.lengths
    surfaces: list[Array] = []
    for capsule in body.capsules:
        b = topo.bone_index[capsule.bone]
        head = frames[b, :3, 3]
        z = frames[b, :3, 2]
        tail = head + lengths[b] * z
        surfaces.append(_circle(head, z, capsule.radius_head))
        surfaces.append(_circle(tail, z, capsule.radius_tail))
        x, y = frames[b, :3, 0], frames[b, :3, 1]
        for side in (x, -x, y, -y):
            surfaces.append(np.stack([head + capsule.radius_head * side,
                                      tail + capsule.radius_tail * side])[None])
    for sphere in body.spheres:
        b = topo.bone_index[sphere.bone]
        centre = transforms.transform_points(frames[b], sphere.center)
        for axis in frames[b, :3, :3].T:
            surfaces.append(_circle(centre, axis, sphere.radius))
    meshes: list[Array] = []
    for mesh in body.meshes:
        pts = np.array([transforms.transform_points(frames[topo.bone_index[p.bone]], p.position)
                        for p in mesh.points])
        for tri in np.asarray(mesh.triangles):
            a, b_, c = pts[tri]
            meshes.append(np.stack([np.stack([a, b_]), np.stack([b_, c]), np.stack([c, a])]))
    axes: list[Array] = []
    for i, bone in enumerate(topo.bones):
        if bone.flexes:
            head = frames[i, :3, 3]
            scale = min(axis_length, 0.5 * lengths[i]) if bone.finger else axis_length
            axes.append(np.stack([head, head + scale * frames[i, :3, 0]])[None])

    def joined(parts: list[Array]) -> Array:
        return np.concatenate(parts) if parts else np.zeros((0, 2, 3))

    return OverlayLines(joined(surfaces), joined(meshes), joined(axes))


def posed_canonical_frames(profile: AvatarProfile, armature_world: Array,
                           pose_matrices: dict[str, Array]) -> Array:
    """Canonical bone frames (B, 4, 4) following the armature's current pose.

    Each mapped canonical bone moves with its rig bone: ``W = A_now P_r R_r^-1 A_cal^-1 W0``
    (``P_r`` the pose matrix and ``R_r`` the rest matrix of rig bone r, both in armature space);
    an unmapped one (a metacarpal a rig lacks) moves with its nearest mapped ancestor. Frames
    are not re-orthonormalised: a scaled armature draws scaled."""
    body = profile.body
    topo = body.topology
    rest = body.skeleton.rest_frames
    rig = profile.rig
    to_calibration = np.linalg.inv(rig.armature_matrix)
    deltas: list[Array | None] = []
    for bone in topo.bones:
        r = rig.bone_map.get(bone.name)
        if r is not None and r in pose_matrices and r in rig.rig_rest:
            deltas.append(armature_world @ pose_matrices[r] @ np.linalg.inv(rig.rig_rest[r])
                          @ to_calibration)
        else:
            deltas.append(None)
    out = np.empty_like(rest)
    parents = topo.parent_indices
    for i in range(len(topo.bones)):
        k = i
        while deltas[k] is None and parents[k] >= 0:
            k = parents[k]
        delta = deltas[k] if deltas[k] is not None else armature_world @ to_calibration
        out[i] = delta @ rest[i]
    return out


def _profile_of(obj: bpy.types.Object) -> AvatarProfile | None:
    text = object_settings(obj).avatar_profile_json
    if not text.strip():
        return None
    cached = _cache.get(obj.name)
    if cached is not None and cached[0] == text:
        return cached[1]
    try:
        profile = loads_profile(text, f"the avatar profile of {obj.name!r}", AvatarProfile)
    except ProfileError as error:
        logger.warning("overlay: %s", error)
        return None
    assert isinstance(profile, AvatarProfile)
    _cache[obj.name] = (text, profile)
    return profile


def scene_lines(scene: bpy.types.Scene) -> list[OverlayLines]:
    """The overlay of every armature in ``scene`` that carries a profile, at its pose."""
    out = []
    for obj in scene.objects:
        if obj.type != "ARMATURE":
            continue
        profile = _profile_of(obj)
        if profile is None:
            continue
        pose = {pb.name: matrix_array(pb.matrix) for pb in obj.pose.bones
                if pb.name in profile.rig.rig_rest}
        frames = posed_canonical_frames(profile, matrix_array(obj.matrix_world), pose)
        out.append(profile_lines(profile, frames))
    return out


def _draw() -> None:
    if not is_registered():
        _remove_handler()
        return
    import gpu
    from gpu_extras.batch import batch_for_shader

    try:
        shader = gpu.shader.from_builtin("UNIFORM_COLOR")
        gpu.state.blend_set("ALPHA")
        for lines in scene_lines(bpy.context.scene):
            for segments, colour in ((lines.surfaces, SURFACE_COLOUR),
                                     (lines.meshes, MESH_COLOUR), (lines.axes, AXIS_COLOUR)):
                if not len(segments):
                    continue
                coords = segments.reshape(-1, 3).astype(np.float32)
                batch = batch_for_shader(shader, "LINES", {"pos": coords})
                shader.bind()
                shader.uniform_float("color", colour)
                batch.draw(shader)
        gpu.state.blend_set("NONE")
    except Exception:  # a drawing error must never take the viewport down with it
        logger.exception("overlay: drawing failed; turning the overlay off")
        _remove_handler()
        _state["enabled"] = False


def _remove_handler() -> None:
    handle = _state.get("handle")
    if handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")
        _state["handle"] = None


def is_enabled() -> bool:
    return bool(_state["enabled"])


def toggle() -> bool:
    """Switch the overlay on or off; returns whether it is on. Without a window (headless) the
    state is kept but nothing is drawn."""
    enabled = not _state["enabled"]
    _state["enabled"] = enabled
    if enabled and not bpy.app.background and _state["handle"] is None:
        _state["handle"] = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW",
                                                                  "POST_VIEW")
    elif not enabled:
        _remove_handler()
    return enabled
