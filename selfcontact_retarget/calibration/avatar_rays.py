"""The rays an avatar's calibration casts on its skinned mesh: the injected ray cast, counted
and its answers checked, and capsule radii from rings of rays around a limb or finger bone."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms
from ..core.model.body_model import Capsule, MissingPart, Skeleton
from ..core.model.humanoid import BoneKind

Array = NDArray[np.float64]
RayCast = Callable[[Array, Array], tuple[Array, NDArray[np.bool_]]]
"""(origins (N, 3), unit directions (N, 3)) -> (first hit points (N, 3), hit mask (N,))."""

CAPSULE_RING_FRACTIONS = (0.15, 0.3, 0.5, 0.7, 0.85)
FINGER_RING_FRACTIONS = (0.15, 0.3, 0.5, 0.7, 0.85)
RAYS_PER_RING = 32


class _Rays:
    """Counts rays and turns misses into per-ray fallbacks."""

    def __init__(self, cast: RayCast) -> None:
        self.cast = cast
        self.count = 0

    def __call__(self, origins: Array, directions: Array) -> tuple[Array, NDArray[np.bool_]]:
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = transforms.normalized(np.asarray(directions, dtype=np.float64).reshape(-1, 3))
        d = np.broadcast_to(d, o.shape).copy()
        self.count += len(o)
        hits, mask = self.cast(o, d)
        hits = np.asarray(hits, dtype=np.float64).reshape(-1, 3)
        mask = np.asarray(mask, dtype=bool).reshape(-1) & np.all(np.isfinite(hits), axis=-1)
        if hits.shape != o.shape or mask.shape != (len(o),):
            raise ValueError(f"the ray cast returned hits {hits.shape} and mask {mask.shape} "
                             f"for {len(o)} rays; expected ({len(o)}, 3) and ({len(o)},)")
        return hits, mask


def _unit(v: Array) -> Array:
    return transforms.normalized(v)


def _perpendicular_basis(axis: Array) -> tuple[Array, Array]:
    """Two unit vectors (3,) perpendicular to ``axis`` and to each other."""
    a = _unit(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(a, helper))
    return u, np.cross(a, u)


# ------------------------------------------------------------------------------ capsules


def _robust_mean(distances: Array) -> float | None:
    """Mean of the distances near their median (rays that escaped through a neighbouring body
    part, or hit a touching one, are dropped); None when nothing is left."""
    d = distances[np.isfinite(distances)]
    if len(d) < 3:
        return None
    # The mean distance, not a surface fit: a rig's bone need not run through the middle of
    # its limb (finger bones often lie toward the palm), and the capsule stands for the mean
    # distance from the bone to the skin. Only rays that escaped far (into the torso, the
    # other leg) are dropped.
    median = float(np.median(d))
    keep = d[d < 3.0 * median]
    return float(keep.mean()) if len(keep) else median


def measure_capsule(head: Array, tail: Array, rays: RayCast,
                    fractions: tuple[float, ...] = CAPSULE_RING_FRACTIONS,
                    per_ring: int = RAYS_PER_RING,
                    x_axis: Array | None = None) -> tuple[float, float] | None:
    """Radius at the head and at the tail (metres) of a capsule around ``head`` -> ``tail``
    (3,): rings of rays outward from the axis, a robust radius per ring, a line fit in the
    axial fraction; None when too few rays hit. ``x_axis`` (3,), the bone's +X, starts the
    rings so they turn with the bone (the same rays wherever the avatar stands)."""
    axis = tail - head
    if x_axis is None:
        u, v = _perpendicular_basis(axis)
    else:
        u = _unit(x_axis - np.dot(x_axis, _unit(axis)) * _unit(axis))
        v = np.cross(_unit(axis), u)
    angles = np.linspace(0.0, 2 * np.pi, per_ring, endpoint=False)
    dirs = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v
    t = np.asarray(fractions)
    origins = head + t[:, None, None] * axis + np.zeros((1, per_ring, 1))
    directions = np.broadcast_to(dirs, origins.shape)
    hits, mask = rays(origins.reshape(-1, 3), directions.reshape(-1, 3))
    dist = np.where(mask, np.linalg.norm(hits - origins.reshape(-1, 3), axis=-1), np.nan)
    ring_t, ring_r = [], []
    for k, row in enumerate(dist.reshape(len(t), per_ring)):
        r = _robust_mean(row)
        if r is not None:
            ring_t.append(t[k])
            ring_r.append(r)
    if not ring_r:
        return None
    if len(ring_r) == 1:
        return ring_r[0], ring_r[0]
    slope, intercept = np.polyfit(ring_t, ring_r, 1)
    r_head, r_tail = intercept, intercept + slope
    floor = 0.25 * min(ring_r)
    return float(max(r_head, floor)), float(max(r_tail, floor))


def _capsules(skeleton: Skeleton, rays: _Rays, warnings: list[str],
              missing: list[MissingPart]) -> list[Capsule]:
    joints = skeleton.joint_positions()
    out = []
    for bone in skeleton.topology.bones:
        if bone.kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.THIGH, BoneKind.SHIN):
            fractions, per_ring = CAPSULE_RING_FRACTIONS, RAYS_PER_RING
        elif bone.kind == BoneKind.PHALANX:
            fractions, per_ring = FINGER_RING_FRACTIONS, RAYS_PER_RING
        else:
            continue
        radii = measure_capsule(joints[bone.head], joints[bone.tail], rays, fractions, per_ring,
                                skeleton.frame(bone.name)[:3, 0])
        if radii is None:
            missing.append(MissingPart(bone.name, "no ray from the bone axis hit the mesh (is "
                                       "the bone inside the skinned mesh?)"))
            warnings.append(f"capsule {bone.name}: no ray hit the mesh")
            continue
        out.append(Capsule(bone.name, *radii))
    return out


__all__ = ["RayCast", "measure_capsule"]
