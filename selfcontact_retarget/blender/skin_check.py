"""What the viewer sees after a bake: the evaluated mesh measured at the contact frames.

The report's skin figures come from skinning the profile's skin at the solved poses. A bake
that does not move the mesh (keys on bones nothing deforms with, a constraint that overrides
them, a driver) or moves it elsewhere would still report those. Here the scene is set to each
measured frame and the mesh Blender evaluates (constraints, drivers, shape keys and every
modifier included) is read at the skin's vertices and measured the same way, and set beside
the solved skin: ``shown_vs_solved_mm`` is how far apart the two are (the mesh read back
into the world the avatar was calibrated in, wherever the armature stands now).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import bpy
import numpy as np

from ..core.formats.profiles import AvatarProfile
from ..core.retarget.metrics import Stats
from ..core.retarget.skin_metrics import SkinMeter
from .scene_arrays import evaluated_vertices, matrix_array, skinned_meshes

__all__ = ["SHOWN_FRAMES", "measure_shown"]

SHOWN_FRAMES = 24
"""Contact frames measured on the evaluated mesh at most (spread over the take)."""


def measure_shown(armature: bpy.types.Object, profile: AvatarProfile, times: np.ndarray,
                  frames: np.ndarray, contact: np.ndarray, element_bones: np.ndarray,
                  target_bones: np.ndarray, frame_start: float, fps: float,
                  count: int = SHOWN_FRAMES) -> dict:
    """Measure the evaluated mesh of ``armature`` at up to ``count`` frames that have a source
    contact: ``times`` (F,) of the solved canonical world ``frames`` (F, B, 4, 4), ``contact``
    (F, P) each target's source contact element (-1 none), ``element_bones`` (E,) and
    ``target_bones`` (P,) as :func:`..core.retarget.skin_metrics.measure_skin` takes them;
    the take's first time plays at scene frame ``frame_start``, ``fps`` frames a second."""
    if profile.skin is None:
        return {"frames": 0, "note": "the avatar profile has no skin: recalibrate it"}
    scene = bpy.context.scene
    meter = SkinMeter(profile.skin, profile.body.topology, profile.body.skeleton.rest_frames)
    meshes = skinned_meshes(armature)
    with_contact = np.flatnonzero((contact >= 0).any(axis=1))
    picked = _spread(with_contact, count)
    touched = np.where(element_bones >= 0, meter.regions[np.maximum(element_bones, 0)], -1)
    gaps, depths, shares, apart = [], [], [], []
    # the armature may have moved since it was calibrated (the demo stands avatars in a row):
    # the mesh is read back into the world the profile was calibrated in
    back = profile.rig.armature_matrix @ np.linalg.inv(matrix_array(armature.matrix_world))
    before = scene.frame_current, scene.frame_subframe
    solved_skin = list(meter.each_vertices(frames, np.asarray(picked, dtype=np.int64)))
    try:
        for k, f in enumerate(picked):
            at = frame_start + (float(times[f]) - float(times[0])) * fps
            whole = math.floor(at)
            scene.frame_set(whole, subframe=at - whole)
            shown = evaluated_vertices(meshes)[profile.skin.source_vertices] @ back[:3, :3].T \
                + back[:3, 3]
            apart.append(float(np.linalg.norm(shown - solved_skin[k], axis=1).max()))
            pairs = [(int(j), int(target_bones[j]), int(touched[contact[f, j]]))
                     for j in np.flatnonzero(contact[f] >= 0) if touched[contact[f, j]] >= 0]
            g, depth, share = meter.measure_frame(shown, pairs)
            gaps.extend(g.tolist())
            depths.append(depth)
            shares.append(share)
    finally:
        scene.frame_set(before[0], subframe=before[1])
    gap, pen, dev = Stats.of(np.array(gaps)), Stats.of(np.array(depths)), Stats.of(
        np.array(apart))
    return {"frames": len(picked),
            "contact_gap_mm": {"median": gap.median, "p95": gap.p95, "max": gap.max,
                               "samples": gap.count},
            "penetration_mm": {"median": pen.median, "p95": pen.p95, "max": pen.max},
            "penetration_ratio": float(np.mean(shares)) if shares else 0.0,
            "shown_vs_solved_mm": {"median": dev.median, "max": dev.max}}


def _spread(rows: np.ndarray, count: int) -> Sequence[int]:
    """At most ``count`` of ``rows``, evenly spread."""
    if len(rows) <= count:
        return [int(r) for r in rows]
    return [int(rows[k]) for k in np.linspace(0, len(rows) - 1, count).round().astype(int)]
