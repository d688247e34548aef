"""Triangles on arrays in numpy: closest points and generalised winding numbers, for the skin
measure's pairs that the compiled loops do not take (normals and the closest-point record are
:mod:`.closest`'s; a mesh's winding, loops and caps are :mod:`.winding`'s).

Shapes as everywhere: points (..., P, 3), triangles (..., T, 3, 3) (corner positions) or
(T, 3) (vertex indices); the per-pair work runs on components (see :func:`components`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .closest import ClosestPoints, empty_closest
from .closest import normals_of as triangle_normals

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def answer(out: ClosestPoints) -> tuple[Array, Array, Array, Array]:
    return out.points, out.distances, out.parameters, out.normals


def components(x: Array, where: tuple) -> tuple[Array, Array, Array]:
    """The x, y, z components of vectors ``x`` (..., 3), each indexed by ``where`` (views).

    The per-pair work below runs on components: an operation on (..., P, E, 3) arrays
    broadcast from (..., P, 1, 3) and (..., 1, E, 3) runs an inner loop of 3 per pair, one on
    (..., P, E) components a loop of E, with the same products and sums in the same order."""
    return x[(*where, 0)], x[(*where, 1)], x[(*where, 2)]


PER_POINT = (Ellipsis, slice(None), None)     # (..., P, 3) -> (..., P, 1)
PER_ELEMENT = (Ellipsis, None, slice(None))   # (..., E, 3) -> (..., 1, E)


def select_first(conditions: list[Array], choices: list[Array], default: Array) -> Array:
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


def closest_on_triangles(p: Array, tri: Array, normals: Array, out: ClosestPoints | None = None,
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
    px, py, pz = components(p, PER_POINT)
    ax, ay, az = components(a, PER_ELEMENT)
    bx, by, bz = components(ab, PER_ELEMENT)
    cx, cy, cz = components(ac, PER_ELEMENT)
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
    v = select_first(conditions, [0.0, 1.0, 0.0, t_ab, 0.0, 1 - t_bc], v_in)
    w = select_first(conditions, [0.0, 0.0, 1.0, 0.0, t_ac, t_bc], w_in)
    if full:
        # exact vertex and edge weights where the region says so (1 - v - w would round)
        u = select_first(conditions[:5], [1.0, 0.0, 0.0, 1 - t_ab, 1 - t_ac], 1.0 - v - w)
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
    nx, ny, nz = components(normals, PER_ELEMENT)
    signed = np.sqrt(ox * ox + oy * oy + oz * oz, out=out.distances)
    np.negative(signed, out=signed, where=ox * nx + oy * ny + oz * nz < 0)
    if full:
        out.normals[...] = normals[..., None, :, :]
    return answer(out)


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


__all__ = ["PER_ELEMENT", "PER_POINT", "ClosestPoints", "answer", "closest_on_triangles",
           "components", "dot3", "empty_closest", "select_first", "triangle_normals",
           "winding_numbers"]
