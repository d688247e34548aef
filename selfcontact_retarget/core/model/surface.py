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

Where numba is installed, posing, the closest points, the parameters' points, the raw weights and
the closed shell's penetration run as the compiled kernels of :mod:`.kernels` (for inputs with at
most one batch axis); the numpy code here is their twin, with the same results, and serves
everywhere else.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import DISTANCE_EPSILON, FLOOR_HEIGHT
from ..geometry.transforms import broadcast_shape
from ..kernels import egocentric as kernels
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

    def at_pose(self, pose: BodyPose) -> PosedSurface:
        """The elements placed at ``pose`` (frames (..., B, 4, 4), lengths (..., B))."""
        frames = pose.frames
        lengths = pose.lengths
        if kernels.active() and frames.ndim <= 4:
            return self._compiled_at_pose(frames, lengths)
        rot = frames[..., :3, :3]
        origin = frames[..., :3, 3]
        cb = self.capsule_bones
        cap_head = origin[..., cb, :]
        cap_axis = rot[..., cb, :, :][..., 2]
        cap_length = lengths[..., cb]
        sb = self.sphere_bones
        sphere_center = _rotate(rot[..., sb, :, :], self.sphere_centers) + origin[..., sb, :]
        tb = self.triangle_bones
        tri = _rotate(rot[..., tb, :, :], self.triangle_local) + origin[..., tb, :]
        return PosedSurface(self, rot, cap_head, cap_axis, cap_length, sphere_center, tri)

    @cached_property
    def kernel_constants(self) -> tuple[Array, ...]:
        """The arrays the compiled kernels read, contiguous (taken once): capsule bones and
        radii, sphere bones, centres and radii, triangle bones and local vertices."""
        return tuple(kernels.contiguous(a) for a in (
            self.capsule_bones, self.capsule_radii, self.sphere_bones, self.sphere_centers,
            self.sphere_radii, self.triangle_bones, self.triangle_local))

    def _compiled_at_pose(self, frames: Array, lengths: Array) -> PosedSurface:
        """:meth:`at_pose` by the compiled kernel (frames (B, 4, 4) or (F, B, 4, 4)); the
        kernels' view of the placed elements comes with it (:attr:`PosedSurface.compiled`)."""
        batched = frames.ndim == 4
        flat = kernels.contiguous(frames if batched else frames[None])
        n = flat.shape[0]
        c, s, t = self.capsule_bones.size, self.sphere_bones.size, self.triangle_bones.shape[0]
        heads, axes, cap_lengths = np.empty((n, c, 3)), np.empty((n, c, 3)), np.empty((n, c))
        centers, tri = np.empty((n, s, 3)), np.empty((n, t, 3, 3))
        capsule_bones, capsule_radii, sphere_bones, sphere_local, sphere_radii, \
            triangle_bones, triangle_local = self.kernel_constants
        kernels.pose_elements(flat, kernels.contiguous(lengths if batched else lengths[None]),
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
class ClosestPoints:
    """Closest points of P query points on E elements (leading batch axes ``...``).

    ``points`` (..., P, E, 3) on the surfaces; ``distances`` (..., P, E) signed (negative
    inside a capsule or sphere, behind a triangle, below the floor); ``parameters``
    (..., P, E, 4) as described in the module docstring; ``normals`` (..., P, E, 3) unit: the
    capsule axis for capsules, the outward normal for triangles and the floor, the outward
    radial direction for spheres."""

    points: Array
    distances: Array
    parameters: Array
    normals: Array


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
        return _normals_of(self.triangles)

    @cached_property
    def compiled_arrays(self) -> CompiledSurface | None:
        """These elements as the compiled kernels take them (one frame axis, contiguous);
        None where the pose has more than one batch axis (the numpy path serves those)."""
        if self.compiled is not None:
            return self.compiled
        if self.capsule_heads.ndim > 3:
            return None
        one = self.capsule_heads.ndim == 2  # no batch axis: a frame axis of length 1

        def frames(x: Array) -> Array:
            return kernels.contiguous(x[None] if one else x)

        capsule_bones, capsule_radii, sphere_bones, _, sphere_radii, _, _ = \
            self.elements.kernel_constants
        rotations = frames(self.rotations) if self.frames is None else self.frames
        return CompiledSurface(rotations, capsule_bones, frames(self.capsule_heads),
                               frames(self.capsule_axes), frames(self.capsule_lengths),
                               capsule_radii, sphere_bones, frames(self.sphere_centers),
                               sphere_radii, frames(self.triangles), not one)

    def closest(self, points: ArrayLike, triangles: IntArray | None = None,
                full: bool = True) -> ClosestPoints:
        """Closest points of ``points`` (..., P, 3) on every element (see :class:`ClosestPoints`).
        The batch axes of the points and of the pose broadcast. ``triangles`` (T',) keeps only
        those triangles (positions among the triangles) for a caller that needs no others: the
        elements are then the capsules, the spheres, those triangles and the floor. With
        ``full`` False only the points and distances are computed, for a caller that reads
        nothing else (the parameters and normals are NaN)."""
        p = np.asarray(points, dtype=np.float64)
        el = self.elements
        if kernels.active() and p.ndim in (2, 3) and p.shape[-1] == 3 \
                and (arrays := self.compiled_arrays) is not None:
            return arrays.closest(p, triangles, full)
        tri = self.triangles if triangles is None else self.triangles[..., triangles, :, :]
        c, s, t = len(el.capsule_bones), len(el.sphere_bones), tri.shape[-3]
        batch = broadcast_shape(p.shape[:-2], self.capsule_heads.shape[:-2])
        out = _empty_closest((*batch, p.shape[-2]), c + s + t + 1, full)
        parts = (p, self.rotations, self.capsule_heads, self.capsule_axes, self.capsule_lengths,
                 self.sphere_centers, tri)
        lasts = (2, 3, 2, 2, 1, 2, 3)  # the trailing (non-batch) axes of each
        if len(batch) != 1 or batch[0] <= _BLOCK_FRAMES:
            _fill_closest(el, *parts, out, full)
            return out
        # Many frames: in blocks, so that each block's temporaries stay in the cache (the
        # same work frame by frame); a part without the frame axis serves every block.
        for start in range(0, batch[0], _BLOCK_FRAMES):
            rows = slice(start, start + _BLOCK_FRAMES)
            block = [x[rows] if x.ndim > last and x.shape[0] > 1 else x
                     for x, last in zip(parts, lasts, strict=True)]
            _fill_closest(el, *block, ClosestPoints(out.points[rows], out.distances[rows],
                                                    out.parameters[rows], out.normals[rows]),
                          full)
        return out

    def points_from_parameters(self, parameters: ArrayLike) -> Array:
        """World points (..., P, E, 3) named by element ``parameters`` (..., P, E, 4) on these
        elements (as :meth:`closest` returns them, possibly from another body). The floor's
        parameters name the point itself."""
        q = np.asarray(parameters, dtype=np.float64)
        el = self.elements
        c, s, t = el.counts
        lead = (*broadcast_shape(q.shape[:-3], self.capsule_heads.shape[:-2]), q.shape[-3])
        out = np.empty((*lead, c + s + t + 1, 3))
        if kernels.active() and len(lead) <= 2 and q.ndim <= 4 \
                and q.shape[-2:] == (c + s + t + 1, 4) \
                and (arrays := self.compiled_arrays) is not None:
            arrays.points_from_parameters(q, out)
            return out
        # component by component (see _parts), each kind into its slice of ``out``
        # Capsules: the axis point at t plus the radius there along the radial direction.
        cap = q[..., :c, :]
        tt = cap[..., 0]
        radius = el.capsule_radii[:, 0] + tt * (el.capsule_radii[:, 1] - el.capsule_radii[:, 0])
        rot_c = self.rotations[..., None, el.capsule_bones, :, :]
        reach = tt * self.capsule_lengths[..., None, :]
        for i in range(3):
            radial = (rot_c[..., i, 0] * cap[..., 1] + rot_c[..., i, 1] * cap[..., 2]
                      + rot_c[..., i, 2] * cap[..., 3])
            axis_point = (self.capsule_heads[..., None, :, i]
                          + reach * self.capsule_axes[..., None, :, i])
            np.add(axis_point, radius * radial, out=out[..., :c, i])
        sph = q[..., c:c + s, :]
        rot_s = self.rotations[..., None, el.sphere_bones, :, :]
        for i in range(3):
            direction = (rot_s[..., i, 0] * sph[..., 0] + rot_s[..., i, 1] * sph[..., 1]
                         + rot_s[..., i, 2] * sph[..., 2])
            np.add(self.sphere_centers[..., None, :, i], el.sphere_radii * direction,
                   out=out[..., c:c + s, i])
        tri = q[..., c + s:c + s + t, :]
        corners = self.triangles[..., None, :, :, :]
        for i in range(3):
            np.add(tri[..., 0] * corners[..., 0, i] + tri[..., 1] * corners[..., 1, i],
                   tri[..., 2] * corners[..., 2, i], out=out[..., c + s:c + s + t, i])
        floor = out[..., c + s + t:, :]
        floor[..., :2] = q[..., c + s + t:, :2]
        floor[..., 2] = FLOOR_HEIGHT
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
        tri = self.triangles if triangles is None else kernels.contiguous(
            self.triangles[:, triangles])
        frames = broadcast_shape(p.shape[:-2] or (1,), self.triangles.shape[:1])
        batch = frames if p.ndim == 3 or self.batched else ()
        count = self.capsule_bones.size + self.sphere_bones.size + tri.shape[1] + 1
        out = _empty_closest((*batch, p.shape[-2]), count, full)
        lead = (-1, p.shape[-2], count)
        kernels.closest_points(kernels.contiguous(p.reshape(-1, *p.shape[-2:])),
                               *self.elements(tri), bool(full), out.points.reshape(*lead, 3),
                               out.distances.reshape(lead), out.parameters.reshape(*lead, 4),
                               out.normals.reshape(*lead, 3))
        return out

    def points_from_parameters(self, q: Array, out: Array) -> None:
        """:meth:`PosedSurface.points_from_parameters` of ``q`` (P, E, 4) or (F, P, E, 4)
        into ``out`` (its batch axes none or one)."""
        kernels.points_from_parameters(kernels.contiguous(q.reshape(-1, *q.shape[-3:])),
                                       *self.elements(), out.reshape(-1, *out.shape[-3:]))


# ------------------------------------------------------------------------ per element kind


_BLOCK_FRAMES = 16
"""Frames per block of a many-frame closest-point query (measured: about the fastest; the
temporaries of 16 frames of 26 targets on 40 triangles fit a core's cache)."""


def _fill_closest(elements: SurfaceElements, p: Array, rotations: Array, capsule_heads: Array,
                  capsule_axes: Array, capsule_lengths: Array, sphere_centers: Array,
                  triangles: Array, out: ClosestPoints, full: bool = True) -> None:
    """:meth:`PosedSurface.closest` of points ``p`` (..., P, 3) written into ``out``, from the
    posed arrays (see :class:`PosedSurface`; ``triangles`` those queried): each kind into its
    slice of the elements (with ``full`` False, the points and distances only)."""
    el = elements
    c, s, t = len(el.capsule_bones), len(el.sphere_bones), triangles.shape[-3]
    _closest_capsules(p, capsule_heads, capsule_axes, capsule_lengths, el.capsule_radii,
                      rotations[..., el.capsule_bones, :, :], out=_slice_closest(out, 0, c),
                      full=full)
    _closest_spheres(p, sphere_centers, el.sphere_radii, rotations[..., el.sphere_bones, :, :],
                     out=_slice_closest(out, c, c + s), full=full)
    if t:
        _closest_triangles(p, triangles, _normals_of(triangles),
                           out=_slice_closest(out, c + s, c + s + t), full=full)
    _closest_floor(p, out=_slice_closest(out, c + s + t, c + s + t + 1), full=full)


def _empty_closest(lead: tuple[int, ...], count: int, full: bool = True) -> ClosestPoints:
    """Uninitialised :class:`ClosestPoints` for ``count`` elements, leading axes ``lead``
    (without ``full``, the parameters and normals NaN: they are not computed)."""
    if full:
        parameters, normals = np.empty((*lead, count, 4)), np.empty((*lead, count, 3))
    else:
        parameters, normals = np.full((*lead, count, 4), np.nan), np.full((*lead, count, 3),
                                                                          np.nan)
    return ClosestPoints(np.empty((*lead, count, 3)), np.empty((*lead, count)), parameters,
                         normals)


def _slice_closest(out: ClosestPoints, start: int, stop: int) -> ClosestPoints:
    """Views of elements ``start:stop`` of ``out``."""
    return ClosestPoints(out.points[..., start:stop, :], out.distances[..., start:stop],
                         out.parameters[..., start:stop, :], out.normals[..., start:stop, :])


def _answer(out: ClosestPoints) -> tuple[Array, Array, Array, Array]:
    return out.points, out.distances, out.parameters, out.normals


def _parts(x: Array, where: tuple) -> tuple[Array, Array, Array]:
    """The x, y, z components of vectors ``x`` (..., 3), each indexed by ``where`` (views).

    The per-pair work below runs on components: an operation on (..., P, E, 3) arrays
    broadcast from (..., P, 1, 3) and (..., 1, E, 3) runs an inner loop of 3 per pair, one on
    (..., P, E) components a loop of E, with the same products and sums in the same order."""
    return x[(*where, 0)], x[(*where, 1)], x[(*where, 2)]


_PER_POINT = (Ellipsis, slice(None), None)     # (..., P, 3) -> (..., P, 1)
_PER_ELEMENT = (Ellipsis, None, slice(None))   # (..., E, 3) -> (..., 1, E)


def _closest_capsules(p: Array, heads: Array, axes: Array, lengths: Array, radii: Array,
                      rotations: Array, out: ClosestPoints | None = None, full: bool = True
                      ) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3); heads, axes (..., C, 3); lengths (..., C); radii (C, 2); rotations
    (..., C, 3, 3). Returns points, distances, parameters, axes over (..., P, C), written into
    ``out`` when given."""
    if out is None:
        lead = (*np.broadcast_shapes(p.shape[:-2], heads.shape[:-2]), p.shape[-2])
        out = _empty_closest(lead, heads.shape[-2])
    px, py, pz = _parts(p, _PER_POINT)
    hx, hy, hz = _parts(heads, _PER_ELEMENT)
    ax, ay, az = _parts(axes, _PER_ELEMENT)
    lengths_ = lengths[..., None, :]
    t = np.clip(((px - hx) * ax + (py - hy) * ay + (pz - hz) * az) / lengths_, 0.0, 1.0)
    reach = t * lengths_
    # the axis point, and the radial offset from it
    qx, qy, qz = hx + reach * ax, hy + reach * ay, hz + reach * az
    rx, ry, rz = px - qx, py - qy, pz - qz
    dist_axis = np.sqrt(rx * rx + ry * ry + rz * rz)
    radius = radii[:, 0] + t * (radii[:, 1] - radii[:, 0])
    # a point on the axis itself takes the bone's +Y (a direction orthogonal to the axis) so
    # the parameters stay defined
    ux, uy, uz = _unit_or(rx, ry, rz, dist_axis,
                          (rotations[..., None, :, k, 1] for k in range(3)))
    points = out.points
    np.add(qx, radius * ux, out=points[..., 0])
    np.add(qy, radius * uy, out=points[..., 1])
    np.add(qz, radius * uz, out=points[..., 2])
    np.subtract(dist_axis, radius, out=out.distances)
    if full:
        out.parameters[..., 0] = t
        _rotate_back_into(rotations[..., None, :, :, :], ux, uy, uz, out.parameters[..., 1:])
        out.normals[...] = axes[..., None, :, :]
    return _answer(out)


def _unit_or(x: Array, y: Array, z: Array, length: Array,
             fallback: Iterable[Array]) -> tuple[Array, Array, Array]:
    """The components of (x, y, z) / length, each (...), and those of ``fallback`` (three
    arrays, broadcastable) where ``length`` is too small to give a direction."""
    away = length > 1e-12
    if away.all():
        return x / length, y / length, z / length
    safe = np.maximum(length, 1e-300)
    fx, fy, fz = fallback
    return (np.where(away, x / safe, fx), np.where(away, y / safe, fy),
            np.where(away, z / safe, fz))


def _closest_spheres(p: Array, centers: Array, radii: Array, rotations: Array,
                     out: ClosestPoints | None = None, full: bool = True
                     ) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3); centers (..., S, 3); radii (S,); rotations (..., S, 3, 3)."""
    if out is None:
        lead = (*np.broadcast_shapes(p.shape[:-2], centers.shape[:-2]), p.shape[-2])
        out = _empty_closest(lead, centers.shape[-2])
    px, py, pz = _parts(p, _PER_POINT)
    cx, cy, cz = _parts(centers, _PER_ELEMENT)
    dx, dy, dz = px - cx, py - cy, pz - cz
    dist = np.sqrt(dx * dx + dy * dy + dz * dz)
    # A point at the very centre has no direction: take the bone's +Z (any direction would do).
    ux, uy, uz = _unit_or(dx, dy, dz, dist, (rotations[..., None, :, k, 2] for k in range(3)))
    points, normals = out.points, out.normals
    for k, (c, u) in enumerate(((cx, ux), (cy, uy), (cz, uz))):
        np.add(c, radii * u, out=points[..., k])
        if full:
            normals[..., k] = u
    np.subtract(dist, radii, out=out.distances)
    if full:
        _rotate_back_into(rotations[..., None, :, :, :], ux, uy, uz, out.parameters[..., :3])
        out.parameters[..., 3] = 0.0
    return _answer(out)


def _select(conditions: list[Array], choices: list[Array], default: Array) -> Array:
    """``np.select``: where several conditions hold, the first one's choice. Applied as
    ``np.where`` from the last condition to the first, which costs a third of np.select's
    general set-up for the small arrays of a live frame."""
    out = default
    for condition, choice in zip(conditions[::-1], choices[::-1], strict=True):
        out = np.where(condition, choice, out)
    return out


def _normals_of(t: Array) -> Array:
    """Outward unit normals (..., T, 3) of triangles (..., T, 3, 3)."""
    a = t[..., 1, :] - t[..., 0, :]
    b = t[..., 2, :] - t[..., 0, :]
    # np.cross and np.linalg.norm written out (the same products, differences and sums)
    n = np.empty(a.shape)
    n[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    n[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    n[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    x, y, z = n[..., 0:1], n[..., 1:2], n[..., 2:3]
    return n / np.maximum(np.sqrt(x * x + y * y + z * z), 1e-300)


def _dot3(a: Array, b: Array) -> Array:
    """Dot products over the last axis (size 3), component by component: much faster than a
    reduction over a 3-long axis."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _rotate(rotations: Array, vectors: Array) -> Array:
    """``rotations @ vectors`` (..., 3) for rotations (..., 3, 3) and vectors (..., 3)
    (broadcasting), column by column: an einsum's set-up and its broadcast strides cost more
    than these few products."""
    return (rotations[..., :, 0] * vectors[..., 0:1] + rotations[..., :, 1] * vectors[..., 1:2]
            + rotations[..., :, 2] * vectors[..., 2:3])


def _rotate_back_into(rotations: Array, x: Array, y: Array, z: Array, out: Array) -> None:
    """``rotations^T @ (x, y, z)`` written into ``out`` (..., 3), from the vectors' components
    (...): each output component the dot product with one column, as :func:`_rotate_back`."""
    for i in range(3):
        np.add(rotations[..., 0, i] * x + rotations[..., 1, i] * y, rotations[..., 2, i] * z,
               out=out[..., i])


def _closest_triangles(p: Array, tri: Array, normals: Array, out: ClosestPoints | None = None,
                       full: bool = True) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3); tri (..., T, 3, 3); normals (..., T, 3). Barycentric closest points
    (Ericson, Real-Time Collision Detection, 5.1.5), region by region. Only the two dot
    products with the query point are per pair; the other four follow from per-triangle ones
    (b - a and c - a against themselves and each other)."""
    if out is None:
        lead = (*np.broadcast_shapes(p.shape[:-2], tri.shape[:-3]), p.shape[-2])
        out = _empty_closest(lead, tri.shape[-3])
    a = tri[..., 0, :]
    ab = tri[..., 1, :] - a
    ac = tri[..., 2, :] - a
    ab_ab = _dot3(ab, ab)[..., None, :]
    ab_ac = _dot3(ab, ac)[..., None, :]
    ac_ac = _dot3(ac, ac)[..., None, :]
    px, py, pz = _parts(p, _PER_POINT)
    ax, ay, az = _parts(a, _PER_ELEMENT)
    bx, by, bz = _parts(ab, _PER_ELEMENT)
    cx, cy, cz = _parts(ac, _PER_ELEMENT)
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = bx * apx + by * apy + bz * apz
    d2 = cx * apx + cy * apy + cz * apz
    d3 = d1 - ab_ab
    d4 = d2 - ab_ac
    d5 = d1 - ab_ac
    d6 = d2 - ac_ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def ratio(num: Array, den: Array) -> Array:
        return np.clip(num / np.where(np.abs(den) > 1e-300, den, 1.0), 0.0, 1.0)

    # Barycentric (v, w) of b and c for every region; the first region that applies wins.
    inside_den = va + vb + vc
    v_in = ratio(vb, inside_den)
    w_in = ratio(vc, inside_den)
    t_ab = ratio(d1, d1 - d3)
    t_ac = ratio(d2, d2 - d6)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    conditions = [
        (d1 <= 0) & (d2 <= 0),                              # vertex A
        (d3 >= 0) & (d4 <= d3),                             # vertex B
        (d6 >= 0) & (d5 <= d6),                             # vertex C
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),                  # edge AB
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),                  # edge AC
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),    # edge BC
    ]
    v = _select(conditions, [0.0, 1.0, 0.0, t_ab, 0.0, 1 - t_bc], v_in)
    w = _select(conditions, [0.0, 0.0, 1.0, 0.0, t_ac, t_bc], w_in)
    if full:
        # exact vertex and edge weights where the region says so (1 - v - w would round)
        u = _select(conditions[:5], [1.0, 0.0, 0.0, 1 - t_ab, 1 - t_ac], 1.0 - v - w)
        params = out.parameters
        params[..., 0] = u
        params[..., 1] = v
        params[..., 2] = w
        params[..., 3] = 0.0
    ox, oy, oz = apx - v * bx - w * cx, apy - v * by - w * cy, apz - v * bz - w * cz
    points = out.points
    np.subtract(px, ox, out=points[..., 0])
    np.subtract(py, oy, out=points[..., 1])
    np.subtract(pz, oz, out=points[..., 2])
    nx, ny, nz = _parts(normals, _PER_ELEMENT)
    signed = np.sqrt(ox * ox + oy * oy + oz * oz, out=out.distances)
    np.negative(signed, out=signed, where=ox * nx + oy * ny + oz * nz < 0)
    if full:
        out.normals[...] = normals[..., None, :, :]
    return _answer(out)


def _closest_floor(p: Array, out: ClosestPoints | None = None, full: bool = True
                   ) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3): the point under each on the floor plane."""
    if out is None:
        out = _empty_closest(p.shape[:-1], 1)
    q = p[..., :, None, :]
    out.points[...] = q
    out.points[..., 2] = FLOOR_HEIGHT
    np.subtract(q[..., 2], FLOOR_HEIGHT, out=out.distances)
    if full:
        out.parameters[..., :2] = q[..., :2]
        out.parameters[..., 2:] = 0.0
        out.normals[...] = (0.0, 0.0, 1.0)
    return _answer(out)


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
    if kernels.active() and v.shape == n.shape and v.ndim >= 2 and v.shape[-1] == 3 \
            and k.shape == v.shape[-2:-1]:
        out = np.empty(v.shape[:-1])
        e = v.shape[-2]
        kernels.raw_weights(k.astype(np.int64), kernels.contiguous(v.reshape(-1, e, 3)),
                            kernels.contiguous(n.reshape(-1, e, 3)), float(epsilon),
                            FACE_BEHIND_DEPTH, out.reshape(-1, e))
        return out
    length = np.sqrt(_dot3(v, v))
    clamped = np.maximum(length, epsilon)
    inv_sq = 1.0 / (clamped * clamped)
    vn = v[..., 0] * n[..., 0] + v[..., 1] * n[..., 1] + v[..., 2] * n[..., 2]
    cos = vn / np.maximum(length, 1e-300)
    sin = np.sqrt(np.maximum(0.0, 1.0 - cos * cos))
    # A target a little behind a face (skin pressed in, or tracking error) still touches it:
    # its weight fades from full at the face to 0 at FACE_BEHIND_DEPTH behind, continuous
    # with the front's max(0, cos) at the face, rather than dropping to 0 the moment the
    # target crosses it (which left a touching elbow decoded from farther elements and made
    # its target jump when it flickered across the face).
    behind = np.abs(cos) * np.clip(1.0 - length / FACE_BEHIND_DEPTH, 0.0, 1.0)
    facing = np.where(cos >= 0.0, cos, behind)
    factor = _select([k == KIND_CAPSULE, k == KIND_TRIANGLE], [sin, facing],
                     np.ones_like(sin))
    # Closer than epsilon the target touches: the offset's direction is rounding noise there,
    # so the angle factor is 1 (a touching element always weighs fully).
    factor = np.where(length < epsilon, 1.0, factor)
    # The floor's offset is vertical (its normal is up), so h = v.n; a point at or below the
    # floor takes the clamped, largest weight.
    height = np.maximum(vn, epsilon)
    return np.where(k == KIND_FLOOR, 1.0 / (height * height), factor * inv_sq)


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
        closed = self.at_pose(posed)
        if kernels.active() and p.ndim <= 3 and closed.ndim <= 4:
            return self._compiled_penetration(posed, p, closed, face_distances, face_points)
        # the bounding box of each pose's shell, taken once rather than once per point
        low = closed.min(axis=(-3, -2))[..., None, :]
        high = closed.max(axis=(-3, -2))[..., None, :]
        shape = broadcast_shape(p.shape[:-2], closed.shape[:-3])
        if p.shape[:-2] != shape:
            p = np.broadcast_to(p, (*shape, *p.shape[-2:]))
        # one (view of the) shell per point, so that an index over (..., P) picks its shell
        closed = np.broadcast_to(closed[..., None, :, :, :], (*p.shape[:-1], *closed.shape[-3:]))
        inside = np.nonzero(_inside(p, closed, low, high))
        depth = np.zeros(p.shape[:-1])
        nearest = p.copy()
        if inside[0].size == 0:
            return depth, nearest
        t = len(self.faces)
        q = p[inside]  # (N, 3)
        caps = closed[inside][:, t:]  # (N, K, 3, 3)
        cap_points, cap_distances, _, _ = _closest_triangles(q[:, None, :], caps,
                                                             _normals_of(caps))
        if face_distances is None or face_points is None:
            # the mesh's own faces (as posed, in their own winding), one per point inside
            faces = posed.triangles[..., self.faces, :, :]
            faces = np.broadcast_to(faces[..., None, :, :, :],
                                    (*p.shape[:-1], *faces.shape[-3:]))[inside]
            face_p, face_d, _, _ = _closest_triangles(q[:, None, :], faces, _normals_of(faces))
            faces_d, faces_p = face_d[:, 0], face_p[:, 0]
        else:
            faces_d = np.broadcast_to(face_distances, (*p.shape[:-1], t))[inside]
            faces_p = np.broadcast_to(face_points, (*p.shape[:-1], t, 3))[inside]
        distance = np.concatenate([np.abs(faces_d), np.abs(cap_distances[:, 0])], axis=-1)
        surface = np.concatenate([faces_p, cap_points[:, 0]], axis=-2)
        best = np.argmin(distance, axis=-1)
        rows = np.arange(len(best))
        depth[inside] = distance[rows, best]
        nearest[inside] = surface[rows, best]
        return depth, nearest


    def _compiled_penetration(self, posed: PosedSurface, p: Array, closed: Array,
                              face_distances: ArrayLike | None, face_points: ArrayLike | None
                              ) -> tuple[Array, Array]:
        """:meth:`penetration` by the compiled kernel, for points (P, 3) or (F, P, 3) and a
        pose with none or one batch axis; ``closed`` the shell at ``posed``."""
        shape = broadcast_shape(p.shape[:-2], closed.shape[:-3])
        count = p.shape[-2]
        depth, nearest = np.empty((*shape, count)), np.empty((*shape, count, 3))
        t = len(self.faces)
        given = face_distances is not None and face_points is not None
        if given:
            lead = (*broadcast_shape(np.shape(face_distances)[:-1], (*shape, count)), t)
            distances = kernels.contiguous(np.broadcast_to(face_distances, lead)
                                             .reshape(-1, count, t))
            points = kernels.contiguous(np.broadcast_to(face_points, (*lead, 3))
                                          .reshape(-1, count, t, 3))
        else:
            distances, points = np.zeros((1, 1, 1)), np.zeros((1, 1, 1, 3))
        faces = posed.triangles[..., self.faces, :, :]
        kernels.shell_penetration(
            kernels.contiguous(p.reshape(-1, count, 3)),
            kernels.contiguous(closed.reshape(-1, *closed.shape[-3:])),
            kernels.contiguous(faces.reshape(-1, t, 3, 3)), given, distances, points,
            depth.reshape(-1, count), nearest.reshape(-1, count, 3))
        return depth, nearest


def _inside(points: Array, closed: Array, low: Array, high: Array) -> NDArray[np.bool_]:
    """Whether points (..., P, 3) are inside their closed triangles (..., P, T, 3, 3): the
    winding number, taken only for the points within the triangles' bounding box ``low`` to
    ``high`` (broadcasting with the points) (most targets, most of the time, are nowhere near
    the trunk)."""
    near = np.nonzero(np.logical_and.reduce((points >= low) & (points <= high), axis=-1))
    inside = np.zeros(points.shape[:-1], dtype=bool)
    if near[0].size:
        inside[near] = winding_numbers(points[near][:, None, :], closed[near])[:, 0] > 0.5
    return inside


def winding_numbers(points: ArrayLike, triangles: ArrayLike) -> Array:
    """Generalised winding numbers (..., P) of points (..., P, 3) with respect to triangles
    (..., T, 3, 3): the sum of the triangles' signed solid angles seen from each point (Van
    Oosterom and Strackee's formula) over 4 pi. For a closed surface wound counter-clockwise
    seen from outside it is 1 inside and 0 outside; it degrades smoothly across holes, which is
    why one half is the inside threshold."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    # vertex minus point, one (..., P, T) array per vertex and component: far less memory
    # traffic than (..., P, T, 3, 3) slices
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (
        [t[..., None, :, k, i] - p[..., :, None, i] for i in range(3)] for k in range(3))
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    triple = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
           + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
    return np.arctan2(triple, den).sum(axis=-1) / (2.0 * np.pi)


def consistently_wound(triangles: ArrayLike) -> IntArray:
    """Triangles (T, 3) (vertex indices) rewound so that every edge two of them share runs
    opposite ways in the two: each connected piece takes the winding most of its triangles
    already have. Raises ``ValueError`` for an edge of more than two triangles or a piece that
    cannot be wound consistently (a Moebius strip)."""
    tri = np.array(triangles, dtype=np.int64).reshape(-1, 3)
    by_edge: dict[tuple[int, int], list[int]] = {}
    for f, (a, b, c) in enumerate(tri.tolist()):
        for edge in ((a, b), (b, c), (c, a)):
            by_edge.setdefault((min(edge), max(edge)), []).append(f)
    if any(len(faces) > 2 for faces in by_edge.values()):
        raise ValueError("expected a manifold mesh (each edge in at most two triangles)")

    def runs_forward(f: int, edge: tuple[int, int]) -> bool:
        """Whether triangle f, as it is wound so far, runs ``edge`` from its first vertex."""
        a, b, c = tri[f].tolist()
        return (edge in ((a, b), (b, c), (c, a))) != bool(flip[f])

    flip = np.zeros(len(tri), dtype=bool)
    seen = np.zeros(len(tri), dtype=bool)
    for start in range(len(tri)):
        if seen[start]:
            continue
        piece, queue = [start], [start]
        seen[start] = True
        while queue:
            f = queue.pop()
            a, b, c = tri[f].tolist()
            for edge in ((a, b), (b, c), (c, a)):
                for g in by_edge[(min(edge), max(edge))]:
                    if g == f:
                        continue
                    if not seen[g]:
                        # wound so that g runs the shared edge against f
                        flip[g] = runs_forward(g, edge) == runs_forward(f, edge)
                        seen[g] = True
                        piece.append(g)
                        queue.append(g)
                    elif runs_forward(g, edge) == runs_forward(f, edge):
                        raise ValueError("the mesh cannot be wound consistently")
        if 2 * int(flip[piece].sum()) > len(piece):
            flip[piece] = ~flip[piece]
    out = tri.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def boundary_loops(triangles: ArrayLike) -> list[IntArray]:
    """The boundary loops of consistently wound triangles (T, 3): the edges only one triangle
    uses, chained head to tail in the direction those triangles run them, each loop (n,) its
    vertex indices starting at its lowest. Raises ``ValueError`` where two boundary edges leave
    one vertex (two loops touching there)."""
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    directed = {(int(a), int(b)) for t in tri for a, b in ((t[0], t[1]), (t[1], t[2]),
                                                            (t[2], t[0]))}
    following: dict[int, int] = {}
    for a, b in directed:
        if (b, a) in directed:
            continue
        if a in following:
            raise ValueError(f"expected boundary loops that do not touch; vertex {a} starts "
                             "two boundary edges")
        following[a] = b
    loops: list[IntArray] = []
    while following:
        start = min(following)
        loop = [start]
        nxt = following.pop(start)
        while nxt != start:
            loop.append(nxt)
            nxt = following.pop(nxt)
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def loop_caps(triangles: ArrayLike) -> IntArray:
    """Cap triangles (K, 3) that close consistently wound triangles (T, 3): a fan over each
    boundary loop from its first vertex, wound against the loop's edges (as a neighbouring
    face would run them), so that the closed surface keeps one winding."""
    caps = [(loop[0], loop[k + 1], loop[k]) for loop in boundary_loops(triangles)
            for k in range(1, len(loop) - 1)]
    return np.array(caps, dtype=np.int64).reshape(-1, 3)
