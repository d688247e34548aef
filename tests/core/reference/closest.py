"""The numpy reference of the closest points the kernels take (``core/kernels/surface.py``):
each element kind's closest points, signed distances, parameters and normals, vectorised over
points (..., P, 3) and elements, in the same order of operations, which the agreement tests
hold the kernels to (to rounding)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from selfcontact_retarget.core.conventions import FLOOR_HEIGHT
from selfcontact_retarget.core.geometry.closest import ClosestPoints, empty_closest

Array = NDArray[np.float64]


def slice_closest(out: ClosestPoints, start: int, stop: int) -> ClosestPoints:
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


def closest_capsules(p: Array, heads: Array, axes: Array, lengths: Array, radii: Array,
                     rotations: Array, out: ClosestPoints | None = None, full: bool = True
                     ) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3); heads, axes (..., C, 3); lengths (..., C); radii (C, 2); rotations
    (..., C, 3, 3). Returns points, distances, parameters, axes over (..., P, C), written into
    ``out`` when given."""
    if out is None:
        lead = (*np.broadcast_shapes(p.shape[:-2], heads.shape[:-2]), p.shape[-2])
        out = empty_closest(lead, heads.shape[-2])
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


def closest_spheres(p: Array, centers: Array, radii: Array, rotations: Array,
                    out: ClosestPoints | None = None, full: bool = True
                    ) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3); centers (..., S, 3); radii (S,); rotations (..., S, 3, 3)."""
    if out is None:
        lead = (*np.broadcast_shapes(p.shape[:-2], centers.shape[:-2]), p.shape[-2])
        out = empty_closest(lead, centers.shape[-2])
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


def select(conditions: list[Array], choices: list[Array], default: Array) -> Array:
    """``np.select``: where several conditions hold, the first one's choice. Applied as
    ``np.where`` from the last condition to the first, which costs a third of np.select's
    general set-up for the small arrays of a live frame."""
    out = default
    for condition, choice in zip(conditions[::-1], choices[::-1], strict=True):
        out = np.where(condition, choice, out)
    return out


def dot3(a: Array, b: Array) -> Array:
    """Dot products over the last axis (size 3), component by component: much faster than a
    reduction over a 3-long axis."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def rotate(rotations: Array, vectors: Array) -> Array:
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


def closest_triangles(p: Array, tri: Array, normals: Array, out: ClosestPoints | None = None,
                      full: bool = True) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3); tri (..., T, 3, 3); normals (..., T, 3). Barycentric closest points
    (Ericson, Real-Time Collision Detection, 5.1.5), region by region. Only the two dot
    products with the query point are per pair; the other four follow from per-triangle ones
    (b - a and c - a against themselves and each other)."""
    if out is None:
        lead = (*np.broadcast_shapes(p.shape[:-2], tri.shape[:-3]), p.shape[-2])
        out = empty_closest(lead, tri.shape[-3])
    a = tri[..., 0, :]
    ab = tri[..., 1, :] - a
    ac = tri[..., 2, :] - a
    ab_ab = dot3(ab, ab)[..., None, :]
    ab_ac = dot3(ab, ac)[..., None, :]
    ac_ac = dot3(ac, ac)[..., None, :]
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
    v = select(conditions, [0.0, 1.0, 0.0, t_ab, 0.0, 1 - t_bc], v_in)
    w = select(conditions, [0.0, 0.0, 1.0, 0.0, t_ac, t_bc], w_in)
    if full:
        # exact vertex and edge weights where the region says so (1 - v - w would round)
        u = select(conditions[:5], [1.0, 0.0, 0.0, 1 - t_ab, 1 - t_ac], 1.0 - v - w)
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


def closest_floor(p: Array, out: ClosestPoints | None = None, full: bool = True
                  ) -> tuple[Array, Array, Array, Array]:
    """p (..., P, 3): the point under each on the floor plane."""
    if out is None:
        out = empty_closest(p.shape[:-1], 1)
    q = p[..., :, None, :]
    out.points[...] = q
    out.points[..., 2] = FLOOR_HEIGHT
    np.subtract(q[..., 2], FLOOR_HEIGHT, out=out.distances)
    if full:
        out.parameters[..., :2] = q[..., :2]
        out.parameters[..., 2:] = 0.0
        out.normals[...] = (0.0, 0.0, 1.0)
    return _answer(out)
