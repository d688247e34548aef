"""Surface geometry: closest points, element parameters, signed distances and raw weights.

A :class:`SurfaceElements` turns a :class:`BodyModel`'s surface into flat arrays once, in a fixed
element order: capsules, then spheres, then one element per crude-mesh triangle, then the floor
(always last, named ``"floor"``). :meth:`SurfaceElements.at_pose` places them at a pose (with
any leading batch axes) and :meth:`PosedSurface.closest` answers, for points (..., P, 3), the
closest point on every element, the signed distance to it (negative inside) and the element
parameters that find the *same* surface point on another body:

- sphere: unit direction from the centre, in the bone frame (3 values, 4th is 0);
- capsule: axial fraction t in [0, 1] and unit radial direction in the bone frame (t, dx, dy, dz);
- triangle: barycentric coordinates (u, v, w, 0) of its vertices, in layout winding;
- floor: the point under the target (x, y, 0, 0).

Parameters are packed as (..., P, E, 4) so that one array carries every element kind;
:meth:`PosedSurface.points_from_parameters` decodes them on any body with the same elements.

A crude mesh is an open shell (the torso is open at the neck and the waist), so "behind the
nearest face" is not "inside" it. :class:`ClosedShell` closes one over its boundary loops, and
a point is inside where its generalised winding number with respect to the closed surface is
above one half.

Capsules are round cones (radius linear from head to tail). Their "closest point" is taken at the
projection onto the axis segment, pushed out radially by the radius there: exact for equal radii
and for the end caps, and within a fraction of the taper otherwise. It is the point the
parameters (t, direction) name, which is what encoding and decoding need to agree on.

Posing, the closest points, the parameters' points, the raw weights and the closed shell's
penetration are the compiled kernels of ``kernels.surface`` (plain Python where numba is not
installed), the only implementation of their formulas: the methods here bring any batch axes to
the kernels' one frame axis and back, and refuse inputs of the wrong shape. Their numpy
reference is ``tests/core/reference/surface.py``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import DISTANCE_EPSILON, FLOOR_HEIGHT
from ..geometry.closest import ClosestPoints, empty_closest, normals_of
from ..geometry.transforms import broadcast_shape
from ..geometry.winding import consistently_wound, loop_caps
from ..kernels import surface as kernels
from ..kernels.arrays import contiguous
from .body_model import TORSO, BodyModel
from .pose import BodyPose

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

KIND_CAPSULE = 0
KIND_SPHERE = 1
KIND_TRIANGLE = 2
KIND_FLOOR = 3
KIND_NAMES = ("capsule", "sphere", "triangle", "floor")

FLOOR = "floor"
TORSO_MESH = TORSO.name

FACE_BEHIND_DEPTH = 0.01
"""Metres: how far behind a crude-mesh face a target still weighs on it (fading to 0)."""


def triangle_element_name(mesh: str, index: int) -> str:
    """Element name of triangle ``index`` of crude mesh ``mesh``: ``torso[3]``."""
    return f"{mesh}[{index}]"


@dataclass(frozen=True, eq=False)
class SurfaceElements:
    """A body's surface elements as arrays, in element order (capsules, spheres, triangles,
    floor). E elements: C capsules, S spheres, T triangles and the floor.

    - ``names`` (E,), ``kinds`` (E,) one of the ``KIND_*`` codes, ``bones`` (E,) the bone index
      that carries each element (-1 for the floor; for a triangle, the bone most of its vertices
      ride on), ``meshes`` (E,) the crude mesh of a triangle ("" otherwise);
    - capsules: ``capsule_bones`` (C,), ``capsule_radii`` (C, 2) at head and tail;
    - spheres: ``sphere_bones`` (S,), ``sphere_centers`` (S, 3) in the bone frame,
      ``sphere_radii`` (S,);
    - triangles: ``triangle_bones`` (T, 3) per vertex, ``triangle_local`` (T, 3, 3) vertex
      positions in their bones' frames, ``triangle_points`` (T,) the vertex point names.
    """

    names: tuple[str, ...]
    kinds: IntArray
    bones: IntArray
    meshes: tuple[str, ...]
    capsule_bones: IntArray
    capsule_radii: Array
    sphere_bones: IntArray
    sphere_centers: Array
    sphere_radii: Array
    triangle_bones: IntArray
    triangle_local: Array
    triangle_points: tuple[tuple[str, str, str], ...]

    @classmethod
    def from_body(cls, body: BodyModel, only: Iterable[str] | None = None,
                  order: Sequence[str] | None = None) -> SurfaceElements:
        """The elements of ``body`` (the floor included). ``only`` keeps just the named elements:
        how two bodies are given the same element set when one of them lacks a part. Elements
        come capsules, spheres, triangles, floor; within each kind in the body's own order, or
        in the order of ``order`` (names) when given, so that two bodies whose profiles list
        their parts differently line up element for element. Unknown names raise
        ``KeyError``."""
        index = body.topology.bone_index
        capsules = list(body.capsules)
        spheres = list(body.spheres)
        tri_names: list[str] = []
        tri_mesh: list[str] = []
        tri_bones: list[list[int]] = []
        tri_local: list[Array] = []
        tri_points: list[tuple[str, str, str]] = []
        for mesh in body.meshes:
            for k, tri in enumerate(np.asarray(mesh.triangles)):
                pts = [mesh.points[int(i)] for i in tri]
                tri_names.append(triangle_element_name(mesh.name, k))
                tri_mesh.append(mesh.name)
                tri_bones.append([index[p.bone] for p in pts])
                tri_local.append(np.array([p.position for p in pts], dtype=np.float64))
                tri_points.append((pts[0].name, pts[1].name, pts[2].name))
        if only is not None:
            keep = set(only)
            known = {c.name for c in capsules} | {s.name for s in spheres} | set(tri_names)
            known.add(FLOOR)
            unknown = sorted(keep - known)
            if unknown:
                raise KeyError(f"the body has no surface elements {unknown}")
            capsules = [c for c in capsules if c.name in keep]
            spheres = [s for s in spheres if s.name in keep]
            tri_keep = [i for i, n in enumerate(tri_names) if n in keep]
            tri_names = [tri_names[i] for i in tri_keep]
            tri_mesh = [tri_mesh[i] for i in tri_keep]
            tri_bones = [tri_bones[i] for i in tri_keep]
            tri_local = [tri_local[i] for i in tri_keep]
            tri_points = [tri_points[i] for i in tri_keep]
        if order is not None:
            rank = {n: k for k, n in enumerate(order)}
            capsules.sort(key=lambda c: rank.get(c.name, len(rank)))
            spheres.sort(key=lambda x: rank.get(x.name, len(rank)))
            perm = sorted(range(len(tri_names)), key=lambda i: rank.get(tri_names[i], len(rank)))
            tri_names = [tri_names[i] for i in perm]
            tri_mesh = [tri_mesh[i] for i in perm]
            tri_bones = [tri_bones[i] for i in perm]
            tri_local = [tri_local[i] for i in perm]
            tri_points = [tri_points[i] for i in perm]
        triangle_bones = np.array(tri_bones, dtype=np.int64).reshape(-1, 3)
        # A triangle's own bone (for chains and exclusions) is the one most of its vertices ride.
        tri_owner = [max(set(b), key=lambda x, b=b: (b.count(x), -b.index(x))) for b in tri_bones]
        names = (*(c.name for c in capsules), *(s.name for s in spheres), *tri_names, FLOOR)
        kinds = np.array([KIND_CAPSULE] * len(capsules) + [KIND_SPHERE] * len(spheres)
                         + [KIND_TRIANGLE] * len(tri_names) + [KIND_FLOOR], dtype=np.int64)
        bones = np.array([index[c.bone] for c in capsules] + [index[s.bone] for s in spheres]
                         + tri_owner + [-1], dtype=np.int64)
        return cls(
            names=names, kinds=kinds, bones=bones,
            meshes=("",) * (len(capsules) + len(spheres)) + tuple(tri_mesh) + ("",),
            capsule_bones=np.array([index[c.bone] for c in capsules], dtype=np.int64),
            capsule_radii=np.array([[c.radius_head, c.radius_tail] for c in capsules],
                                   dtype=np.float64).reshape(-1, 2),
            sphere_bones=np.array([index[s.bone] for s in spheres], dtype=np.int64),
            sphere_centers=np.array([s.center for s in spheres], dtype=np.float64).reshape(-1, 3),
            sphere_radii=np.array([s.radius for s in spheres], dtype=np.float64),
            triangle_bones=triangle_bones,
            triangle_local=np.array(tri_local, dtype=np.float64).reshape(-1, 3, 3),
            triangle_points=tuple(tri_points),
        )

    # ------------------------------------------------------------------------------ queries

    def __len__(self) -> int:
        return len(self.names)

    @property
    def counts(self) -> tuple[int, int, int]:
        """(capsules, spheres, triangles); the floor is one more."""
        return len(self.capsule_bones), len(self.sphere_bones), len(self.triangle_bones)

    @cached_property
    def index(self) -> dict[str, int]:
        """Element name -> position."""
        return {n: i for i, n in enumerate(self.names)}

    @cached_property
    def torso_shell(self) -> ClosedShell | None:
        """The torso crude mesh closed over its open loops, for the inside test (built once:
        every frame asks); None where these elements hold no torso face."""
        return ClosedShell.of(self, TORSO_MESH)

    @cached_property
    def last_bone(self) -> int:
        """The highest bone index the elements ride on (-1 for none): a pose needs more bones
        than this (the kernels do not check their indices)."""
        return int(max(self.capsule_bones.max(initial=-1), self.sphere_bones.max(initial=-1),
                       self.triangle_bones.max(initial=-1)))

    def at_pose(self, pose: BodyPose) -> PosedSurface:
        """The elements placed at ``pose`` (frames (..., B, 4, 4), lengths (..., B))."""
        frames = pose.frames
        lengths = pose.lengths
        if frames.ndim < 3 or frames.shape[-2:] != (4, 4) or frames.shape[-3] <= self.last_bone:
            raise ValueError(f"expected bone frames (..., B, 4, 4) with B > {self.last_bone}, "
                             f"got an array of shape {frames.shape}")
        if lengths.shape != frames.shape[:-2]:
            lengths = np.broadcast_to(lengths, frames.shape[:-2])
        if frames.ndim <= 4:
            return self._compiled_at_pose(frames, lengths)
        # more batch axes: placed along one frame axis, given back the pose's axes
        batch = frames.shape[:-3]
        flat = self._compiled_at_pose(frames.reshape(-1, *frames.shape[-3:]),
                                      lengths.reshape(-1, lengths.shape[-1]))

        def back(x: Array) -> Array:
            return x.reshape(*batch, *x.shape[1:])

        return PosedSurface(self, frames[..., :3, :3], back(flat.capsule_heads),
                            back(flat.capsule_axes), back(flat.capsule_lengths),
                            back(flat.sphere_centers), back(flat.triangles))

    @cached_property
    def kernel_constants(self) -> tuple[Array, ...]:
        """The arrays the compiled kernels read, contiguous (taken once): capsule bones and
        radii, sphere bones, centres and radii, triangle bones and local vertices."""
        return tuple(contiguous(a) for a in (
            self.capsule_bones, self.capsule_radii, self.sphere_bones, self.sphere_centers,
            self.sphere_radii, self.triangle_bones, self.triangle_local))

    def _compiled_at_pose(self, frames: Array, lengths: Array) -> PosedSurface:
        """:meth:`at_pose` by the compiled kernel (frames (B, 4, 4) or (F, B, 4, 4)); the
        kernels' view of the placed elements comes with it (:attr:`PosedSurface.compiled`)."""
        batched = frames.ndim == 4
        flat = contiguous(frames if batched else frames[None])
        n = flat.shape[0]
        c, s, t = self.capsule_bones.size, self.sphere_bones.size, self.triangle_bones.shape[0]
        heads, axes, cap_lengths = np.empty((n, c, 3)), np.empty((n, c, 3)), np.empty((n, c))
        centers, tri = np.empty((n, s, 3)), np.empty((n, t, 3, 3))
        capsule_bones, capsule_radii, sphere_bones, sphere_local, sphere_radii, \
            triangle_bones, triangle_local = self.kernel_constants
        kernels.pose_elements(flat, contiguous(lengths if batched else lengths[None]),
                              capsule_bones, sphere_bones, sphere_local, triangle_bones,
                              triangle_local, heads, axes, cap_lengths, centers, tri)
        compiled = CompiledSurface(flat, capsule_bones, heads, axes, cap_lengths, capsule_radii,
                                   sphere_bones, centers, sphere_radii, tri, batched)
        if batched:
            return PosedSurface(self, frames[..., :3, :3], heads, axes, cap_lengths, centers,
                                tri, flat, compiled)
        return PosedSurface(self, frames[..., :3, :3], heads[0], axes[0], cap_lengths[0],
                            centers[0], tri[0], flat, compiled)


@dataclass(frozen=True, eq=False)
class PosedSurface:
    """Surface elements placed at a pose; arrays in world coordinates, batch axes ``...``.

    ``rotations`` (..., B, 3, 3) every bone's world rotation; ``capsule_heads`` (..., C, 3),
    ``capsule_axes`` (..., C, 3) unit, ``capsule_lengths`` (..., C); ``sphere_centers``
    (..., S, 3); ``triangles`` (..., T, 3, 3) vertex positions; ``frames`` the bones' world
    frames (F, B, 4, 4), one frame axis, contiguous, where the compiled path placed the
    elements (the kernels read the rotations from them without a copy; None otherwise);
    ``compiled`` the kernels' view of these arrays where the compiled path placed them (see
    :attr:`compiled_arrays`)."""

    elements: SurfaceElements
    rotations: Array
    capsule_heads: Array
    capsule_axes: Array
    capsule_lengths: Array
    sphere_centers: Array
    triangles: Array
    frames: Array | None = None
    compiled: CompiledSurface | None = None

    def of_frames(self, rows: slice) -> PosedSurface:
        """These elements at some frames only (``rows`` of the leading axis of every array;
        a pose with a frame axis)."""
        return PosedSurface(self.elements, self.rotations[rows], self.capsule_heads[rows],
                            self.capsule_axes[rows], self.capsule_lengths[rows],
                            self.sphere_centers[rows], self.triangles[rows],
                            None if self.frames is None else self.frames[rows])

    @property
    def triangle_normals(self) -> Array:
        """Outward unit normals (..., T, 3) (counter-clockwise winding seen from outside)."""
        return normals_of(self.triangles)

    @cached_property
    def compiled_arrays(self) -> CompiledSurface | None:
        """These elements as the compiled kernels take them (one frame axis, contiguous);
        None where the pose has more than one batch axis (:meth:`flattened` serves those)."""
        if self.compiled is not None:
            return self.compiled
        if self.capsule_heads.ndim > 3:
            return None
        one = self.capsule_heads.ndim == 2  # no batch axis: a frame axis of length 1

        def frames(x: Array) -> Array:
            return contiguous(x[None] if one else x)

        capsule_bones, capsule_radii, sphere_bones, _, sphere_radii, _, _ = \
            self.elements.kernel_constants
        rotations = frames(self.rotations) if self.frames is None else self.frames
        return CompiledSurface(rotations, capsule_bones, frames(self.capsule_heads),
                               frames(self.capsule_axes), frames(self.capsule_lengths),
                               capsule_radii, sphere_bones, frames(self.sphere_centers),
                               sphere_radii, frames(self.triangles), not one)

    def flattened(self, batch: tuple[int, ...]) -> CompiledSurface:
        """These elements broadcast to the batch axes ``batch`` (their own broadcast to it) as
        the kernels take them, those axes flattened into one frame axis."""
        def frames(x: Array, tail: int) -> Array:
            shape = x.shape[x.ndim - tail:]
            return contiguous(np.broadcast_to(x, (*batch, *shape)).reshape(-1, *shape))

        capsule_bones, capsule_radii, sphere_bones, _, sphere_radii, _, _ = \
            self.elements.kernel_constants
        return CompiledSurface(frames(self.rotations, 3), capsule_bones,
                               frames(self.capsule_heads, 2), frames(self.capsule_axes, 2),
                               frames(self.capsule_lengths, 1), capsule_radii, sphere_bones,
                               frames(self.sphere_centers, 2), sphere_radii,
                               frames(self.triangles, 3), True)

    def closest(self, points: ArrayLike, triangles: IntArray | None = None,
                full: bool = True) -> ClosestPoints:
        """Closest points of ``points`` (..., P, 3) on every element (see :class:`ClosestPoints`).
        The batch axes of the points and of the pose broadcast. ``triangles`` (T',) keeps only
        those triangles (positions among the triangles) for a caller that needs no others: the
        elements are then the capsules, the spheres, those triangles and the floor. With
        ``full`` False only the points and distances are computed, for a caller that reads
        nothing else (the parameters and normals are NaN)."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim < 2 or p.shape[-1] != 3:
            raise ValueError(f"expected points (..., P, 3), got an array of shape {p.shape}")
        if p.ndim <= 3 and (arrays := self.compiled_arrays) is not None:
            return arrays.closest(p, triangles, full)
        # more batch axes: along one frame axis, given back the batch axes
        batch = broadcast_shape(p.shape[:-2], self.capsule_heads.shape[:-2])
        flat = np.broadcast_to(p, (*batch, *p.shape[-2:])).reshape(-1, *p.shape[-2:])
        res = self.flattened(batch).closest(flat, triangles, full)
        return ClosestPoints(*(x.reshape(*batch, *x.shape[1:]) for x in (
            res.points, res.distances, res.parameters, res.normals)))

    def points_from_parameters(self, parameters: ArrayLike) -> Array:
        """World points (..., P, E, 3) named by element ``parameters`` (..., P, E, 4) on these
        elements (as :meth:`closest` returns them, possibly from another body). The floor's
        parameters name the point itself."""
        q = np.asarray(parameters, dtype=np.float64)
        count = self.elements.counts
        elements = sum(count) + 1
        if q.ndim < 3 or q.shape[-2:] != (elements, 4):
            raise ValueError(f"expected element parameters (..., P, {elements}, 4), got an "
                             f"array of shape {q.shape}")
        batch = broadcast_shape(q.shape[:-3], self.capsule_heads.shape[:-2])
        out = np.empty((*batch, q.shape[-3], elements, 3))
        if len(batch) <= 1 and q.ndim <= 4 and (arrays := self.compiled_arrays) is not None:
            arrays.points_from_parameters(q, out)
            return out
        # more batch axes: along one frame axis
        flat = np.broadcast_to(q, (*batch, *q.shape[-3:])).reshape(-1, *q.shape[-3:])
        self.flattened(batch).points_from_parameters(flat, out)
        return out


@dataclass(frozen=True, eq=False)
class CompiledSurface:
    """A :class:`PosedSurface` as the compiled kernels (:mod:`.kernels`) take it: every posed
    array with one frame axis (of length 1 for a pose without batch axes), C-contiguous.
    ``rotations`` (F, B, 3, 3), or the bone frames (F, B, 4, 4) whose top-left they are;
    ``capsule_bones`` (C,), ``capsule_heads``, ``capsule_axes`` (F, C, 3), ``capsule_lengths``
    (F, C), ``capsule_radii`` (C, 2); ``sphere_bones`` (S,), ``sphere_centers`` (F, S, 3),
    ``sphere_radii`` (S,); ``triangles`` (F, T, 3, 3)."""

    rotations: Array
    capsule_bones: IntArray
    capsule_heads: Array
    capsule_axes: Array
    capsule_lengths: Array
    capsule_radii: Array
    sphere_bones: IntArray
    sphere_centers: Array
    sphere_radii: Array
    triangles: Array
    batched: bool
    """Whether the pose had a frame axis (else the one here is of length 1, and answers have
    none)."""

    @property
    def element_count(self) -> int:
        """E: the capsules, spheres, triangles and the floor."""
        return self.capsule_bones.size + self.sphere_bones.size + self.triangles.shape[1] + 1

    def elements(self, triangles: Array | None = None) -> tuple:
        """The kernels' element arguments, from the rotations to the triangles (these, or
        ``triangles`` (F, T', 3, 3) in their place), then the floor's height."""
        return (self.rotations, self.capsule_bones, self.capsule_heads, self.capsule_axes,
                self.capsule_lengths, self.capsule_radii, self.sphere_bones, self.sphere_centers,
                self.sphere_radii, self.triangles if triangles is None else triangles,
                FLOOR_HEIGHT)

    def closest(self, p: Array, triangles: IntArray | None, full: bool) -> ClosestPoints:
        """:meth:`PosedSurface.closest` of points ``p`` (P, 3) or (F, P, 3), whose frame axis
        broadcasts with this surface's."""
        tri = self.triangles if triangles is None else contiguous(
            self.triangles[:, triangles])
        frames = broadcast_shape(p.shape[:-2] or (1,), self.triangles.shape[:1])
        batch = frames if p.ndim == 3 or self.batched else ()
        count = self.capsule_bones.size + self.sphere_bones.size + tri.shape[1] + 1
        out = empty_closest((*batch, p.shape[-2]), count, full)
        lead = (-1, p.shape[-2], count)
        kernels.closest_points(contiguous(p.reshape(-1, *p.shape[-2:])),
                               *self.elements(tri), bool(full), out.points.reshape(*lead, 3),
                               out.distances.reshape(lead), out.parameters.reshape(*lead, 4),
                               out.normals.reshape(*lead, 3))
        return out

    def points_from_parameters(self, q: Array, out: Array) -> None:
        """:meth:`PosedSurface.points_from_parameters` of ``q`` (P, E, 4) or (F, P, E, 4)
        into ``out`` (its batch axes none or one)."""
        kernels.points_from_parameters(contiguous(q.reshape(-1, *q.shape[-3:])),
                                       *self.elements(), out.reshape(-1, *out.shape[-3:]))


# ---------------------------------------------------------------------------- raw weights


def raw_weights(kinds: ArrayLike, offsets: ArrayLike, normals: ArrayLike,
                epsilon: float = DISTANCE_EPSILON) -> Array:
    """Raw egocentric weights (..., P, E) (Appendix C) from the offsets v = p - x (..., P, E, 3)
    and the element normals (..., P, E, 3) of :class:`ClosestPoints`, for element ``kinds``
    (E,):

    - sphere 1/|v|^2; capsule |sin(v, axis)|/|v|^2; triangle max(0, cos(v, n))/|v|^2 in
      front of the face, |cos(v, n)| (1 - |v| / FACE_BEHIND_DEPTH)/|v|^2 up to
      ``FACE_BEHIND_DEPTH`` behind it, 0 deeper;
    - floor 1/h^2 with h the height above the floor.

    |v| (and h) are clamped below at ``epsilon`` so that a touching element dominates without a
    division by zero, and within ``epsilon`` the angle factor is 1; a point on or below the
    floor gets the floor's largest weight."""
    k = np.asarray(kinds)
    v = np.asarray(offsets, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if v.ndim < 2 or v.shape[-1] != 3 or k.shape != v.shape[-2:-1] \
            or k.dtype.kind not in "biu":
        raise ValueError(f"expected offsets (..., P, E, 3) and E element kinds, got offsets of "
                         f"shape {v.shape} and kinds of shape {k.shape}")
    if n.shape != v.shape:
        shape = np.broadcast_shapes(v.shape, n.shape)
        v, n = np.broadcast_to(v, shape), np.broadcast_to(n, shape)
    out = np.empty(v.shape[:-1])
    e = v.shape[-2]
    kernels.raw_weights(k.astype(np.int64), contiguous(v.reshape(-1, e, 3)),
                        contiguous(n.reshape(-1, e, 3)), float(epsilon),
                        FACE_BEHIND_DEPTH, out.reshape(-1, e))
    return out


# ------------------------------------------------------------------------ closed crude meshes


@dataclass(frozen=True, eq=False)
class ClosedShell:
    """A crude mesh closed for an inside test: its faces and a cap over each boundary loop.

    ``faces`` (T,) the mesh's triangles as positions among the elements' triangles, ascending
    (element order); ``corners`` (V,) for each of its V distinct points, the flattened corner
    (3 t + k) of ``faces`` where it sits; ``triangles`` (T + K, 3) the closed surface over those
    V points: the T faces, wound consistently (their own winding where the mesh's already is),
    then K cap triangles wound to match."""

    faces: IntArray
    corners: IntArray
    triangles: IntArray

    @classmethod
    def of(cls, elements: SurfaceElements, mesh: str) -> ClosedShell | None:
        """The closed shell of crude mesh ``mesh`` of ``elements`` (None: no face of it)."""
        c, s, _ = elements.counts
        faces = np.array([i - c - s for i, m in enumerate(elements.meshes) if m == mesh],
                         dtype=np.int64)
        if faces.size == 0:
            return None
        names = [elements.triangle_points[f] for f in faces]
        point_index: dict[str, int] = {}
        corners: list[int] = []
        own = np.empty((len(faces), 3), dtype=np.int64)
        for t, triangle in enumerate(names):
            for k, name in enumerate(triangle):
                if name not in point_index:
                    point_index[name] = len(corners)
                    corners.append(3 * t + k)
                own[t, k] = point_index[name]
        wound = consistently_wound(own)
        return cls(faces, np.array(corners, dtype=np.int64),
                   np.concatenate([wound, loop_caps(wound)]))

    def at_pose(self, posed: PosedSurface) -> Array:
        """The closed surface's triangles (..., T + K, 3, 3) at ``posed``'s pose."""
        corners = posed.triangles[..., self.faces, :, :]
        flat = corners.reshape(*corners.shape[:-3], 3 * len(self.faces), 3)
        return flat[..., self.corners, :][..., self.triangles, :]

    def penetration(self, posed: PosedSurface, points: ArrayLike,
                    face_distances: ArrayLike | None = None, face_points: ArrayLike | None = None
                    ) -> tuple[Array, Array]:
        """How deep points (..., P, 3) are inside the closed shell at ``posed`` (..., P) (0
        outside) and, for a point inside, the nearest point of the shell's surface, caps
        included (..., P, 3): where it leaves the shell soonest (a point outside is given
        back as it is). ``face_distances`` (..., P, T) and ``face_points`` (..., P, T, 3) are
        the points' closest points on the mesh's faces, as :meth:`PosedSurface.closest`
        answers them, where the caller has them (None: computed here, as the caps' are, for
        the points inside only)."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim < 2 or p.shape[-1] != 3:
            raise ValueError(f"expected points (..., P, 3), got an array of shape {p.shape}")
        closed = self.at_pose(posed)
        faces = posed.triangles[..., self.faces, :, :]
        if p.ndim > 3 or closed.ndim > 4:
            # more batch axes: every array broadcast to them all, along one frame axis
            shape = broadcast_shape(p.shape[:-2], closed.shape[:-3])
            p = np.broadcast_to(p, (*shape, *p.shape[-2:]))
            closed = np.broadcast_to(closed, (*shape, *closed.shape[-3:]))
            faces = np.broadcast_to(faces, (*shape, *faces.shape[-3:]))
        return self._compiled_penetration(p, closed, faces, face_distances, face_points)

    def _compiled_penetration(self, p: Array, closed: Array, faces: Array,
                              face_distances: ArrayLike | None, face_points: ArrayLike | None
                              ) -> tuple[Array, Array]:
        """:meth:`penetration` by the compiled kernel, for points (..., P, 3), the closed shell
        (..., T + K, 3, 3) and the mesh's faces (..., T, 3, 3) whose batch axes are one,
        none, or the same."""
        shape = broadcast_shape(p.shape[:-2], closed.shape[:-3])
        count = p.shape[-2]
        depth, nearest = np.empty((*shape, count)), np.empty((*shape, count, 3))
        t = len(self.faces)
        given = face_distances is not None and face_points is not None
        if given:
            lead = (*broadcast_shape(np.shape(face_distances)[:-1], (*shape, count)), t)
            distances = contiguous(np.broadcast_to(face_distances, lead)
                                             .reshape(-1, count, t))
            points = contiguous(np.broadcast_to(face_points, (*lead, 3))
                                          .reshape(-1, count, t, 3))
        else:
            distances, points = np.zeros((1, 1, 1)), np.zeros((1, 1, 1, 3))
        kernels.shell_penetration(
            contiguous(p.reshape(-1, count, 3)),
            contiguous(closed.reshape(-1, *closed.shape[-3:])),
            contiguous(faces.reshape(-1, t, 3, 3)), given, distances, points,
            depth.reshape(-1, count), nearest.reshape(-1, count, 3))
        return depth, nearest


