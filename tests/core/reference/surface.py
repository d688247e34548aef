"""The numpy reference of the surface kernels (``core/kernels/surface.py``): the elements
placed at a pose, their closest points, the points their parameters name, the raw weights and
the closed torso's penetration, in whole-array numpy over any batch axes, in the same order of
operations as the kernels, which the agreement tests hold them to (to rounding)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfcontact_retarget.core.conventions import DISTANCE_EPSILON, FLOOR_HEIGHT
from selfcontact_retarget.core.geometry.closest import ClosestPoints, empty_closest, normals_of
from selfcontact_retarget.core.geometry.transforms import broadcast_shape
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.surface import (
    FACE_BEHIND_DEPTH,
    KIND_CAPSULE,
    KIND_FLOOR,
    KIND_TRIANGLE,
    ClosedShell,
    PosedSurface,
    SurfaceElements,
)
from tests.core.reference.closest import (
    closest_capsules,
    closest_floor,
    closest_spheres,
    closest_triangles,
    dot3,
    rotate,
    select,
    slice_closest,
)
from tests.core.reference.winding import inside_shell

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def at_pose(elements: SurfaceElements, pose: BodyPose) -> PosedSurface:
    """:meth:`SurfaceElements.at_pose`: the elements placed at ``pose`` (frames
    (..., B, 4, 4), lengths (..., B))."""
    frames = pose.frames
    lengths = pose.lengths
    rot = frames[..., :3, :3]
    origin = frames[..., :3, 3]
    cb = elements.capsule_bones
    cap_head = origin[..., cb, :]
    cap_axis = rot[..., cb, :, :][..., 2]
    cap_length = lengths[..., cb]
    sb = elements.sphere_bones
    sphere_center = rotate(rot[..., sb, :, :], elements.sphere_centers) + origin[..., sb, :]
    tb = elements.triangle_bones
    tri = rotate(rot[..., tb, :, :], elements.triangle_local) + origin[..., tb, :]
    return PosedSurface(elements, rot, cap_head, cap_axis, cap_length, sphere_center, tri)


BLOCK_FRAMES = 16
"""Frames per block of a many-frame closest-point query (the temporaries of 16 frames of 26
targets on 40 triangles fit a core's cache)."""


def closest(posed: PosedSurface, points: ArrayLike, triangles: IntArray | None = None,
            full: bool = True) -> ClosestPoints:
    """:meth:`PosedSurface.closest`: closest points of ``points`` (..., P, 3) on every element
    (those ``triangles`` only, where given; the points and distances only without ``full``)."""
    p = np.asarray(points, dtype=np.float64)
    el = posed.elements
    tri = posed.triangles if triangles is None else posed.triangles[..., triangles, :, :]
    c, s, t = len(el.capsule_bones), len(el.sphere_bones), tri.shape[-3]
    batch = broadcast_shape(p.shape[:-2], posed.capsule_heads.shape[:-2])
    out = empty_closest((*batch, p.shape[-2]), c + s + t + 1, full)
    parts = (p, posed.rotations, posed.capsule_heads, posed.capsule_axes,
             posed.capsule_lengths, posed.sphere_centers, tri)
    lasts = (2, 3, 2, 2, 1, 2, 3)  # the trailing (non-batch) axes of each
    if len(batch) != 1 or batch[0] <= BLOCK_FRAMES:
        _fill_closest(el, *parts, out, full)
        return out
    # Many frames: in blocks, so that each block's temporaries stay in the cache (the
    # same work frame by frame); a part without the frame axis serves every block.
    for start in range(0, batch[0], BLOCK_FRAMES):
        rows = slice(start, start + BLOCK_FRAMES)
        block = [x[rows] if x.ndim > last and x.shape[0] > 1 else x
                 for x, last in zip(parts, lasts, strict=True)]
        _fill_closest(el, *block, ClosestPoints(out.points[rows], out.distances[rows],
                                                out.parameters[rows], out.normals[rows]),
                      full)
    return out


def _fill_closest(elements: SurfaceElements, p: Array, rotations: Array, capsule_heads: Array,
                  capsule_axes: Array, capsule_lengths: Array, sphere_centers: Array,
                  triangles: Array, out: ClosestPoints, full: bool = True) -> None:
    """:func:`closest` of points ``p`` (..., P, 3) written into ``out``, from the posed arrays
    (``triangles`` those queried): each kind into its slice of the elements (with ``full``
    False, the points and distances only)."""
    el = elements
    c, s, t = len(el.capsule_bones), len(el.sphere_bones), triangles.shape[-3]
    closest_capsules(p, capsule_heads, capsule_axes, capsule_lengths, el.capsule_radii,
                     rotations[..., el.capsule_bones, :, :], out=slice_closest(out, 0, c),
                     full=full)
    closest_spheres(p, sphere_centers, el.sphere_radii, rotations[..., el.sphere_bones, :, :],
                    out=slice_closest(out, c, c + s), full=full)
    if t:
        closest_triangles(p, triangles, normals_of(triangles),
                          out=slice_closest(out, c + s, c + s + t), full=full)
    closest_floor(p, out=slice_closest(out, c + s + t, c + s + t + 1), full=full)


def points_from_parameters(posed: PosedSurface, parameters: ArrayLike) -> Array:
    """:meth:`PosedSurface.points_from_parameters`: world points (..., P, E, 3) named by
    element ``parameters`` (..., P, E, 4) on ``posed``'s elements."""
    q = np.asarray(parameters, dtype=np.float64)
    el = posed.elements
    c, s, t = el.counts
    lead = (*broadcast_shape(q.shape[:-3], posed.capsule_heads.shape[:-2]), q.shape[-3])
    out = np.empty((*lead, c + s + t + 1, 3))
    # component by component (see _parts), each kind into its slice of ``out``
    # Capsules: the axis point at t plus the radius there along the radial direction.
    cap = q[..., :c, :]
    tt = cap[..., 0]
    radius = el.capsule_radii[:, 0] + tt * (el.capsule_radii[:, 1] - el.capsule_radii[:, 0])
    rot_c = posed.rotations[..., None, el.capsule_bones, :, :]
    reach = tt * posed.capsule_lengths[..., None, :]
    for i in range(3):
        radial = (rot_c[..., i, 0] * cap[..., 1] + rot_c[..., i, 1] * cap[..., 2]
                  + rot_c[..., i, 2] * cap[..., 3])
        axis_point = (posed.capsule_heads[..., None, :, i]
                      + reach * posed.capsule_axes[..., None, :, i])
        np.add(axis_point, radius * radial, out=out[..., :c, i])
    sph = q[..., c:c + s, :]
    rot_s = posed.rotations[..., None, el.sphere_bones, :, :]
    for i in range(3):
        direction = (rot_s[..., i, 0] * sph[..., 0] + rot_s[..., i, 1] * sph[..., 1]
                     + rot_s[..., i, 2] * sph[..., 2])
        np.add(posed.sphere_centers[..., None, :, i], el.sphere_radii * direction,
               out=out[..., c:c + s, i])
    tri = q[..., c + s:c + s + t, :]
    corners = posed.triangles[..., None, :, :, :]
    for i in range(3):
        np.add(tri[..., 0] * corners[..., 0, i] + tri[..., 1] * corners[..., 1, i],
               tri[..., 2] * corners[..., 2, i], out=out[..., c + s:c + s + t, i])
    floor = out[..., c + s + t:, :]
    floor[..., :2] = q[..., c + s + t:, :2]
    floor[..., 2] = FLOOR_HEIGHT
    return out


def raw_weights(kinds: ArrayLike, offsets: ArrayLike, normals: ArrayLike,
                epsilon: float = DISTANCE_EPSILON) -> Array:
    """``surface.raw_weights``: raw egocentric weights (..., P, E) (Appendix C) from the
    offsets (..., P, E, 3) and element normals (..., P, E, 3), for element ``kinds`` (E,)."""
    k = np.asarray(kinds)
    v = np.asarray(offsets, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    length = np.sqrt(dot3(v, v))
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
    factor = select([k == KIND_CAPSULE, k == KIND_TRIANGLE], [sin, facing],
                    np.ones_like(sin))
    # Closer than epsilon the target touches: the offset's direction is rounding noise there,
    # so the angle factor is 1 (a touching element always weighs fully).
    factor = np.where(length < epsilon, 1.0, factor)
    # The floor's offset is vertical (its normal is up), so h = v.n; a point at or below the
    # floor takes the clamped, largest weight.
    height = np.maximum(vn, epsilon)
    return np.where(k == KIND_FLOOR, 1.0 / (height * height), factor * inv_sq)


def penetration(shell: ClosedShell, posed: PosedSurface, points: ArrayLike,
                face_distances: ArrayLike | None = None, face_points: ArrayLike | None = None
                ) -> tuple[Array, Array]:
    """:meth:`ClosedShell.penetration`: how deep points (..., P, 3) are inside ``shell`` at
    ``posed`` (0 outside) and the nearest point of its surface for a point inside."""
    p = np.asarray(points, dtype=np.float64)
    closed = shell.at_pose(posed)
    # the bounding box of each pose's shell, taken once rather than once per point
    low = closed.min(axis=(-3, -2))[..., None, :]
    high = closed.max(axis=(-3, -2))[..., None, :]
    shape = broadcast_shape(p.shape[:-2], closed.shape[:-3])
    if p.shape[:-2] != shape:
        p = np.broadcast_to(p, (*shape, *p.shape[-2:]))
    # one (view of the) shell per point, so that an index over (..., P) picks its shell
    closed = np.broadcast_to(closed[..., None, :, :, :], (*p.shape[:-1], *closed.shape[-3:]))
    inside = np.nonzero(inside_shell(p, closed, low, high))
    depth = np.zeros(p.shape[:-1])
    nearest = p.copy()
    if inside[0].size == 0:
        return depth, nearest
    t = len(shell.faces)
    q = p[inside]  # (N, 3)
    caps = closed[inside][:, t:]  # (N, K, 3, 3)
    cap_points, cap_distances, _, _ = closest_triangles(q[:, None, :], caps,
                                                         normals_of(caps))
    if face_distances is None or face_points is None:
        # the mesh's own faces (as posed, in their own winding), one per point inside
        faces = posed.triangles[..., shell.faces, :, :]
        faces = np.broadcast_to(faces[..., None, :, :, :],
                                (*p.shape[:-1], *faces.shape[-3:]))[inside]
        face_p, face_d, _, _ = closest_triangles(q[:, None, :], faces, normals_of(faces))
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
