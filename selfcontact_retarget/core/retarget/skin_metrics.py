"""The quality report's skin figures: contacts and penetration measured on the avatar's skin,
the mesh a viewer sees, not on the solver's elements.

Definitions (distances in millimetres in the report):

- **skin contact gap**: for each source contact (a target within 1 cm of a performer element,
  as :mod:`.metrics` finds them), the smallest distance on the avatar's skin between the
  toucher's vertices (those whose heaviest bone is the target's bone: a fingertip's distal
  phalanx, a hand) and the surface of the touched element's region (the torso, a thigh, the
  other hand...); zero where a toucher vertex is inside the body (the skin crossed: how deep
  shows below).
- **skin penetration**: per measured frame, the deepest that any forearm, hand or finger
  vertex lies inside the rest of the body (every region but its own arm): inside by the
  generalised winding number of those regions' triangles, the depth its distance to them.
- **penetration ratio**: the share of those vertices inside, over the measured frames (as
  MeshRet, NeurIPS 2024, reports it).

Frames measured: every ``CONTACT_STRIDE``-th frame with a source contact, and every
``stride``-th of the others (a frame's measure takes some 10 to 20 ms: a 3,000-frame take would
take a minute on every frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..formats.avatar_skin import AvatarSkin
from ..geometry.skin import SurfaceClusters, penetration_depths, region_gap, triangle_labels
from ..model.humanoid import SIDES, Topology
from ..model.skin_regions import (
    MEASURED_PARTS,
    REGIONS,
    arm_regions,
    body_without_arm,
    bone_regions,
    region_priority,
    regions_mask,
)
from .stats import Stats

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

STRIDE = 12
"""Frames without a source contact are measured one in this many."""

CONTACT_STRIDE = 3
"""Frames with a source contact are measured one in this many."""

BATCH = 32
"""Poses skinned at once."""


@dataclass(frozen=True, eq=False)
class SkinMeter:
    """What measuring one avatar's skin needs, made once: the skin, its clusters, the
    toucher vertices of every bone and the measured vertices of each side."""

    skin: AvatarSkin
    topology: Topology
    rest_frames: Array

    @cached_property
    def clusters(self) -> SurfaceClusters:
        s = self.skin.skin
        return SurfaceClusters.of(s.rest, s.triangles, triangle_labels(s, region_priority()))

    @cached_property
    def regions(self) -> IntArray:
        """The region (B + 1,) of each skinning bone."""
        return bone_regions(self.topology)

    @cached_property
    def measured(self) -> tuple[IntArray, ...]:
        """Per side, the vertices of its forearm, hand and fingers."""
        mask = [regions_mask(arm_regions(s, MEASURED_PARTS)) for s in SIDES]
        return tuple(np.flatnonzero(m[self.skin.skin.labels]) for m in mask)

    def vertices(self, frames: Array) -> Array:
        """The skin (..., V, 3) at canonical world frames (..., B, 4, 4)."""
        return self.skin.vertices(frames, self.rest_frames)

    def each_vertices(self, frames: Array, rows: IntArray):
        """The skin (V, 3) at each of the poses ``rows`` of canonical world ``frames``
        (F, B, 4, 4), in order, skinned ``BATCH`` poses at a time (a skin rig's bones are
        evaluated for a batch at once: per pose, a batch costs a tenth of a single pose)."""
        for start in range(0, len(rows), BATCH):
            chunk = rows[start:start + BATCH]
            yield from self.vertices(frames[chunk])

    def toucher(self, bone: int) -> IntArray:
        """The vertices whose heaviest bone is ``bone`` (else those of its region)."""
        own = np.flatnonzero(self.skin.dominant == bone)
        if own.size:
            return own
        return np.flatnonzero(self.skin.skin.labels == self.regions[bone])

    def measure_frame(self, vertices: Array, contacts: Sequence[tuple[int, int, int]]
                      ) -> tuple[Array, float, float]:
        """At one pose's skin vertices (V, 3): the gap (K,) of each (target, toucher bone,
        touched region) in ``contacts`` (0 where a toucher vertex is inside the body), the
        deepest penetration and the share of measured vertices inside."""
        posed = self.clusters.at(vertices)
        deepest, count = 0.0, 0
        inside = np.zeros(len(vertices), dtype=bool)
        for side, rows in zip(SIDES, self.measured, strict=True):
            depth, within = penetration_depths(posed, vertices[rows], body_without_arm(side))
            deepest = max(deepest, float(depth.max(initial=0.0)))
            inside[rows] = within
            count += len(rows)
        gaps = np.empty(len(contacts))
        for k, (_, bone, region) in enumerate(contacts):
            toucher = self.toucher(bone)
            if inside[toucher].any():
                gaps[k] = 0.0
                continue
            mask = np.zeros(len(REGIONS), dtype=bool)
            mask[region] = True
            gaps[k] = region_gap(posed, vertices[toucher], mask)
        return gaps, deepest, int(inside.sum()) / max(count, 1)


@dataclass(frozen=True)
class SkinSide:
    """Skin figures of one pose set: ``gap`` (F, P) metres per source contact (NaN where none
    or not measured), ``penetration`` and ``inside`` (F,) per frame (NaN where not measured)."""

    gap: Array
    penetration: Array
    inside: Array

    def to_json(self) -> dict[str, Any]:
        g = Stats.of(self.gap[np.isfinite(self.gap)])
        p = Stats.of(self.penetration[np.isfinite(self.penetration)])
        ratio = self.inside[np.isfinite(self.inside)]
        return {"contact_gap_mm": {"median": g.median, "p95": g.p95, "max": g.max,
                                   "samples": g.count},
                "penetration_mm": {"median": p.median, "p95": p.p95, "max": p.max,
                                   "frames": p.count},
                "penetration_ratio": float(ratio.mean()) if ratio.size else 0.0}


def measure_skin(meter: SkinMeter, frames: Array, contact: IntArray,
                 element_bones: IntArray, target_bones: IntArray, stride: int = STRIDE,
                 contact_stride: int = CONTACT_STRIDE) -> SkinSide:
    """The skin figures of avatar poses, canonical world ``frames`` (F, B, 4, 4), for the source
    contacts ``contact`` (F, P) (element index, -1 none); ``element_bones`` (E,) each
    element's bone on the avatar (-1: the floor, never a contact), ``target_bones`` (P,);
    frames with a contact one in ``contact_stride``, the others one in ``stride``."""
    f_count, p_count = contact.shape
    gap = np.full((f_count, p_count), np.nan)
    penetration = np.full(f_count, np.nan)
    inside = np.full(f_count, np.nan)
    touched = np.where(element_bones >= 0, meter.regions[np.maximum(element_bones, 0)], -1)
    held_any = (contact >= 0).any(axis=1)
    every = np.arange(f_count)
    rows = every[np.where(held_any, every % contact_stride, every % stride) == 0]
    for f, vertices in zip(rows, meter.each_vertices(frames, rows), strict=True):
        held = np.flatnonzero(contact[f] >= 0)
        pairs = [(int(j), int(target_bones[j]), int(touched[contact[f, j]])) for j in held
                 if touched[contact[f, j]] >= 0]
        gaps, penetration[f], inside[f] = meter.measure_frame(vertices, pairs)
        for (j, _, _), g in zip(pairs, gaps, strict=True):
            gap[f, j] = g
    return SkinSide(gap, penetration, inside)


def toucher_bone(topology: Topology, toucher: str) -> int:
    """The skinning bone whose vertices stand for a scripted toucher: a palm its hand, a
    fingertip its distal phalanx, an elbow its forearm."""
    part, _, side = toucher.rpartition("_")
    if part == "palm":
        return topology.bone_index[f"hand_{side}"]
    if part == "elbow":
        return topology.bone_index[f"forearm_{side}"]
    if part.endswith("_tip"):
        return topology.bone_index[f"{part.removesuffix('_tip')}_03_{side}"]
    raise ValueError(f"expected a toucher palm_s, elbow_s or <finger>_tip_s, got {toucher!r}")


def scripted_contact_figures(meter: SkinMeter, frames: Array, toucher: int, region: int,
                             rows: IntArray) -> tuple[Array, Array]:
    """Over the poses ``rows`` of canonical world ``frames`` (F, B, 4, 4): the skin gap (K,)
    from bone ``toucher``'s vertices to region ``region`` and the deepest penetration (K,)."""
    gaps, depths = np.empty(len(rows)), np.empty(len(rows))
    for k, vertices in enumerate(meter.each_vertices(frames, np.asarray(rows))):
        g, depths[k], _ = meter.measure_frame(vertices, [(0, toucher, region)])
        gaps[k] = g[0]
    return gaps, depths


__all__ = ["BATCH", "CONTACT_STRIDE", "STRIDE", "SkinMeter", "SkinSide", "measure_skin",
           "scripted_contact_figures", "toucher_bone"]
