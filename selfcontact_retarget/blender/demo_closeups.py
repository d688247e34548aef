"""The demo's skin close-ups: each avatar at its worst scripted contact, measured on the skin
(the deepest penetration over the hold, else the widest gap), framed close on the toucher."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import bpy
import numpy as np

from ..core.formats.profiles import AvatarProfile
from ..core.retarget.skin_metrics import toucher_bone
from .scene_arrays import evaluated_vertices, skinned_meshes

__all__ = ["CLOSEUP_SCALE", "fit_label", "label_card", "render_closeups", "worst_contact"]

CLOSEUP_SCALE = 0.5
"""Metres across one close-up."""

LABEL_SIZE = 0.02
"""The close-up label's text size (metres), unless its longest line needs it smaller."""

LABEL_WIDTH = 0.9
"""The most of the close-up's width the label may span."""


def fit_label(label: bpy.types.Object, text: str, size: float, width: float) -> None:
    """Set the text object ``label`` to ``text`` at ``size`` (metres), shrunk so that it spans
    at most ``width`` metres (an avatar's name and its contact cut off at both edges before)."""
    label.data.body = text
    label.data.size = size
    bpy.context.view_layer.update()
    spans = label.dimensions.x
    if spans > width:
        label.data.size = size * width / spans
        bpy.context.view_layer.update()


def worst_contact(contacts: Sequence[dict]) -> dict | None:
    """Of an avatar's scripted contacts (the demo report's ``contacts``), the worst on the skin
    for the retargeting: the deepest penetration p95, ties broken by the median gap."""
    if not contacts:
        return None
    return max(contacts, key=lambda c: (c["ours"]["penetration_mm"]["p95"],
                                        c["ours"]["gap_mm"]["median"]))


def label_card(label: bpy.types.Object) -> bpy.types.Object:
    """A white card just behind the text object ``label``, a little larger than its text,
    parented to it: the label reads on it over the body (Workbench's screen-space cavity, taken
    from the depth behind the text, lightened the letters across the body's edges)."""
    corners = np.array([tuple(c) for c in label.bound_box], dtype=np.float64)  # local (8, 3)
    (x0, y0, _), (x1, y1, _) = corners.min(axis=0), corners.max(axis=0)
    pad = 0.25 * label.data.size
    x0, x1, y0, y1, z = x0 - pad, x1 + pad, y0 - pad, y1 + pad, -0.2 * label.data.size
    mesh = bpy.data.meshes.new("Close-up Label Card")
    mesh.from_pydata([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], [], [(0, 1, 2, 3)])
    card = bpy.data.objects.new(mesh.name, mesh)
    card.color = (1.0, 1.0, 1.0, 1.0)
    card.parent = label
    bpy.context.scene.collection.objects.link(card)
    bpy.context.view_layer.update()
    return card


def render_closeups(avatars: Sequence[tuple[str, bpy.types.Object, AvatarProfile, dict]],
                    script: Sequence[dict], frame_of: Callable[[float], float],
                    label: bpy.types.Object, frames_dir: Path,
                    read_png: Callable[[Path], np.ndarray]) -> list[np.ndarray]:
    """One tile per avatar (name, armature, profile, its report entry) at the middle of its
    worst contact's hold (``script``: the contact script; ``frame_of`` a take time's scene
    frame), the camera moved close on the toucher; the scene's camera is put back."""
    scene = bpy.context.scene
    camera = scene.camera
    saved = (camera.location.copy(), camera.data.ortho_scale, label.location.copy(),
             label.data.size)
    tiles = []
    try:
        for k, (name, armature, profile, entry) in enumerate(avatars):
            worst = worst_contact(entry.get("contacts", []))
            contact = next((c for c in script if worst and c["name"] == worst["name"]), None)
            if worst is None or contact is None or profile.skin is None:
                continue
            at = frame_of(0.5 * (contact["start_time"] + contact["end_time"]))
            whole = math.floor(at)
            scene.frame_set(whole, subframe=at - whole)
            bone = toucher_bone(profile.body.topology, contact["toucher"])
            rows = profile.skin.source_vertices[profile.skin.dominant == bone]
            centre = evaluated_vertices(skinned_meshes(armature))[rows].mean(axis=0)
            camera.location = (centre[0], centre[1] - 6.0, centre[2] + 6.0 * math.tan(
                math.radians(8.0)))
            camera.data.ortho_scale = CLOSEUP_SCALE
            label.location = (centre[0], centre[1] - 0.3, centre[2] + 0.11)  # before the body
            fit_label(label, f"{name}\n{contact['name'].replace('_', ' ')}: skin "
                             f"{worst['ours']['penetration_mm']['p95']:.0f} mm in "
                             f"(copy {worst['baseline']['penetration_mm']['p95']:.0f})",
                      LABEL_SIZE, LABEL_WIDTH * CLOSEUP_SCALE)
            card = label_card(label)
            try:
                path = frames_dir / f"closeup_{k:02d}_{name}.png"
                scene.render.filepath = str(path)
                bpy.ops.render.render(write_still=True)
                tiles.append(read_png(path))
            finally:
                mesh = card.data
                bpy.data.objects.remove(card)
                bpy.data.meshes.remove(mesh)
    finally:
        camera.location, camera.data.ortho_scale = saved[0], saved[1]
        label.location, label.data.size = saved[2], saved[3]
        label.data.body = ""
    return tiles
