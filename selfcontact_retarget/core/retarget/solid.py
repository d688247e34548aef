"""Targets kept out of the solid elements: the elements a target's penetration is measured
against (:class:`SolidElements`), how deep a target sinks into them (:func:`penetration`), and
decoded targets moved back out to as deep as they may sink (:func:`pushed_out`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..kernels import solver as solver_kernels
from ..kernels.arrays import writable
from ..model.pose import BodyPose
from ..model.surface import (
    KIND_CAPSULE,
    KIND_FLOOR,
    KIND_SPHERE,
    ClosedShell,
    ClosestPoints,
    PosedSurface,
)
from .egocentric import EgocentricMap

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class SolidElements:
    """The elements of a map that a target's penetration is measured against (E' of them).
    For the performer, every element, whose closest points the encoding takes anyway; for the
    destination, the capsules, the spheres and the floor, in element order, so that
    :func:`pushed_out` queries no triangle: no jaw, palm or sole face ever counts, and the
    torso's faces count only for a target inside the closed torso, whose closest points on
    them the shell takes itself (most targets, most of the time, are nowhere near the trunk).
    ``triangles`` (T',) the triangles queried (None: every one); ``kinds`` (E',), ``active``
    (P, E') the map's arrays for those elements; ``torso`` (E',) which of them are the torso's
    faces; ``torso_active`` (P,) the targets that may touch a torso face; ``shell`` the torso
    closed over its open loops, of the body the closest points are taken on."""

    triangles: IntArray | None
    kinds: IntArray
    active: NDArray[np.bool_]
    torso: NDArray[np.bool_]
    torso_active: NDArray[np.bool_]
    shell: ClosedShell | None

    @cached_property
    def touching(self) -> NDArray[np.bool_]:
        """(P, E') the capsules, spheres and floor each target may touch (the torso's faces
        count through the closed shell)."""
        k = self.kinds
        return self.active & ((k == KIND_CAPSULE) | (k == KIND_SPHERE) | (k == KIND_FLOOR))

    @cached_property
    def torso_queried(self) -> bool:
        return bool(self.torso.any())

    @cached_property
    def kernel_arrays(self) -> tuple:
        """These elements as ``solver_kernels.penetration_kernel`` takes them (built once):
        ``touching`` (P, E'), whether there is a shell, its closed triangles (T + K, 3) as
        indices into the posed triangles' flattened vertices, its faces (T,) among the
        triangles, their positions (T,) among the E' elements where they are queried (else
        none), and ``torso_active`` (P,)."""
        none = np.zeros(0, dtype=np.int64)
        if self.shell is None:
            return (self.touching, False, np.zeros((0, 3), dtype=np.int64), none, none,
                    np.ascontiguousarray(self.torso_active))
        shell = self.shell
        flat = shell.corners[shell.triangles]  # (T + K, 3) into the faces' 3 T vertices
        closed = 3 * shell.faces[flat // 3] + flat % 3
        columns = np.flatnonzero(self.torso) if self.torso_queried else none
        return (np.ascontiguousarray(self.touching), True, closed.astype(np.int64),
                shell.faces.astype(np.int64), columns.astype(np.int64),
                np.ascontiguousarray(self.torso_active))

    @cached_property
    def torso_everywhere(self) -> bool:
        return bool(self.torso_active.all())

    @classmethod
    def of(cls, ego: EgocentricMap, source: bool = False) -> SolidElements:
        """The destination's solid elements, or with ``source`` the performer's, whose
        closest points the encoding takes on every element."""
        torso = ego.torso_faces
        torso_active = ego.active[:, torso].any(axis=-1)
        if source:
            return cls(None, ego.kinds, ego.active, torso, torso_active,
                       ego.source_elements.torso_shell)
        c, s, _ = ego.destination_elements.counts
        keep = np.concatenate([np.arange(c + s), [len(ego.names) - 1]])
        return cls(np.zeros(0, dtype=np.int64), ego.kinds[keep], ego.active[:, keep],
                   torso[keep], torso_active, ego.destination_elements.torso_shell)


def penetration(solid: SolidElements, posed: PosedSurface, points: Array,
                res: ClosestPoints) -> tuple[Array, Array]:
    """Deepest penetration (F, P) of targets ``points`` (F, P, 3) into the solid elements they
    may touch at ``posed``, and the surface point (F, P, 3) it is measured to, from their
    closest points ``res`` on ``solid``'s elements (E' of them): capsules, the skull sphere,
    the floor, and the torso closed over its open loops (the depth of a target inside it is
    the distance to the nearest point of the closed surface, a cap's included)."""
    arrays = posed.compiled_arrays
    if arrays is None or points.ndim != 3 or res.distances.shape[:-1] != points.shape[:-1]:
        raise ValueError(f"expected targets (F, P, 3), their closest points on the solid "
                         f"elements (F, P, E') and a pose of one frame axis, got targets of "
                         f"shape {points.shape} and distances of shape {res.distances.shape}")
    amount, surface = np.empty(points.shape[:-1]), np.empty(points.shape)
    touching, has_shell, closed, faces, columns, torso_active = solid.kernel_arrays
    solver_kernels.penetration_kernel(
        writable(res.distances), writable(res.points), touching, writable(points), has_shell,
        arrays.triangles, closed, faces, columns, torso_active, amount, surface)
    return amount, surface


def pushed_out(ego: EgocentricMap, solid: SolidElements, points: Array, pose: BodyPose,
               allowed: Array, posed: PosedSurface | None = None) -> Array:
    """Decoded targets (F, P, 3) moved toward the surface of the destination's solid element
    they sink deepest into at ``pose``, so that they sink no deeper than ``allowed`` (F, P)
    (the performer's own target did). Eq. 1's blend of offsets can land a touching target
    inside a curved surface that the performer's crude elements do not match (a belly much
    rounder than the performer's). ``posed``: the destination's elements at ``pose`` where
    the caller has them (the decoding's)."""
    if posed is None:
        posed = ego.destination_elements.at_pose(pose)
    arrays = posed.compiled_arrays
    if solid.triangles is None or solid.triangles.size or arrays is None \
            or points.ndim != 3 or arrays.triangles.shape[0] != points.shape[0]:
        raise ValueError(f"expected targets (F, P, 3) at a pose of F frames and the "
                         f"destination's solid elements, got targets of shape {points.shape} "
                         f"and a pose of {None if arrays is None else arrays.triangles.shape[0]}"
                         " frames")
    out = np.empty(points.shape)
    touching, has_shell, closed, faces, _, torso_active = solid.kernel_arrays
    solver_kernels.pushed_out_kernel(writable(points), writable(allowed), *arrays.elements(),
                                     touching, has_shell, closed, faces, torso_active, out)
    return out
