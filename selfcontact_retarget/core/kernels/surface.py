"""Compiled kernels of the surface elements: posing them, their closest points and signed
distances, the points their parameters name, the raw weights and the closed torso's
penetration (winding numbers).

Whole-array numpy spends most of a one-frame step in its per-call overhead (a few microseconds
for each of some hundreds of small array operations), which no vectorisation removes. These
kernels are loops over (frame, point, element), compiled by numba (plain Python where numba
cannot be imported, a Blender without the wheel: the same results, slower), and the only
implementation of these formulas: ``model.surface`` calls them always. Their numpy reference,
which the agreement tests hold them to (to rounding), is ``tests/core/reference/surface.py``;
the scalar oracle is ``tests/core/reference_egocentric.py``.

Conventions of every kernel: float64 C-contiguous arrays (``arrays.contiguous``), int64
indices, a leading frame axis on every per-frame array; a posed or per-point array whose frame
axis has length 1 serves every frame (the broadcast of whole-array numpy). Outputs are written
into arrays the caller gives. The kernels do not check their indices: their callers refuse
inputs of the wrong shape. One core: no parallel loops (a batch is parallel over processes, a
live step is one frame).
"""

from __future__ import annotations

import math

import numpy as np

from ..compiled import jit

_compiled = jit


# The element kinds, as model.surface.KIND_* (that module imports this one; a test checks that
# they agree). Every other constant comes in as an argument: a compiled kernel keeps the
# globals it was compiled with, and its cache is keyed on this file alone.
_CAPSULE = 0
_SPHERE = 1
_TRIANGLE = 2
_FLOOR = 3
KINDS = (_CAPSULE, _SPHERE, _TRIANGLE, _FLOOR)


# ------------------------------------------------------------------------------ one pair


@_compiled
def _maximum(a: float, b: float) -> float:
    """np.maximum of two floats: NaN where either is (Python's max would drop it, and a pose
    with a NaN would then weigh and decode as if it were finite)."""
    if a > b:
        return a
    if a <= b:
        return b
    return a + b


@_compiled
def _minimum(a: float, b: float) -> float:
    """np.minimum of two floats (NaN where either is)."""
    if a < b:
        return a
    if a >= b:
        return b
    return a + b


@_compiled
def _clip01(x: float) -> float:
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@_compiled
def _ratio(num: float, den: float) -> float:
    """num / den clipped to [0, 1] (a vanishing denominator taken as 1)."""
    return _clip01(num / (den if abs(den) > 1e-300 else 1.0))


@_compiled
def _triangle_frame(tri, frame, t, out):
    """Per-triangle constants of triangle ``t`` of ``tri`` (F, T, 3, 3) at ``frame`` into
    row ``t`` of ``out`` (T, 16): a (3), ab (3), ac (3), ab.ab, ab.ac, ac.ac, 0, and its unit
    normal (as geometry.closest.normals_of)."""
    for k in range(3):
        a = tri[frame, t, 0, k]
        out[t, k] = a
        out[t, 3 + k] = tri[frame, t, 1, k] - a
        out[t, 6 + k] = tri[frame, t, 2, k] - a
    bx, by, bz = out[t, 3], out[t, 4], out[t, 5]
    cx, cy, cz = out[t, 6], out[t, 7], out[t, 8]
    out[t, 9] = bx * bx + by * by + bz * bz
    out[t, 10] = bx * cx + by * cy + bz * cz
    out[t, 11] = cx * cx + cy * cy + cz * cz
    nx = by * cz - bz * cy
    ny = bz * cx - bx * cz
    nz = bx * cy - by * cx
    norm = _maximum(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
    out[t, 12] = 0.0
    out[t, 13] = nx / norm
    out[t, 14] = ny / norm
    out[t, 15] = nz / norm


@_compiled
def _closest_on_triangle(px, py, pz, constants, t):
    """Barycentric closest point of (px, py, pz) on triangle ``t`` of ``constants`` (T, 16)
    (see :func:`_triangle_frame`), region by region (Ericson, Real-Time Collision Detection,
    5.1.5; the numpy reference is ``closest_triangles`` in tests/core/reference/closest.py):
    (u, v, w) and the offset o = p - x."""
    apx, apy, apz = px - constants[t, 0], py - constants[t, 1], pz - constants[t, 2]
    bx, by, bz = constants[t, 3], constants[t, 4], constants[t, 5]
    cx, cy, cz = constants[t, 6], constants[t, 7], constants[t, 8]
    d1 = bx * apx + by * apy + bz * apz
    d2 = cx * apx + cy * apy + cz * apz
    d3 = d1 - constants[t, 9]
    d4 = d2 - constants[t, 10]
    d5 = d1 - constants[t, 10]
    d6 = d2 - constants[t, 11]
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0 and d2 <= 0:  # vertex A
        u, v, w = 1.0, 0.0, 0.0
    elif d3 >= 0 and d4 <= d3:  # vertex B
        u, v, w = 0.0, 1.0, 0.0
    elif d6 >= 0 and d5 <= d6:  # vertex C
        u, v, w = 0.0, 0.0, 1.0
    elif vc <= 0 and d1 >= 0 and d3 <= 0:  # edge AB
        t_ab = _ratio(d1, d1 - d3)
        u, v, w = 1 - t_ab, t_ab, 0.0
    elif vb <= 0 and d2 >= 0 and d6 <= 0:  # edge AC
        t_ac = _ratio(d2, d2 - d6)
        u, v, w = 1 - t_ac, 0.0, t_ac
    elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:  # edge BC
        t_bc = _ratio(d4 - d3, (d4 - d3) + (d5 - d6))
        v, w = 1 - t_bc, t_bc
        u = 1.0 - v - w
    else:
        inside_den = va + vb + vc
        v = _ratio(vb, inside_den)
        w = _ratio(vc, inside_den)
        u = 1.0 - v - w
    ox = apx - v * bx - w * cx
    oy = apy - v * by - w * cy
    oz = apz - v * bz - w * cz
    return u, v, w, ox, oy, oz


@_compiled
def _raw_weight(kind, length, vn, epsilon, behind_depth):
    """.surface.raw_weights for one pair, from the offset's length |v| and its dot product
    v . n with the element normal (``behind_depth`` .surface.FACE_BEHIND_DEPTH)."""
    if kind == _FLOOR:
        height = _maximum(vn, epsilon)
        return 1.0 / (height * height)
    clamped = _maximum(length, epsilon)
    inv_sq = 1.0 / (clamped * clamped)
    if length < epsilon:
        return inv_sq
    if kind == _CAPSULE:
        cos = vn / _maximum(length, 1e-300)
        return math.sqrt(_maximum(0.0, 1.0 - cos * cos)) * inv_sq
    if kind == _TRIANGLE:
        cos = vn / _maximum(length, 1e-300)
        if cos >= 0.0:
            return cos * inv_sq
        return abs(cos) * _clip01(1.0 - length / behind_depth) * inv_sq
    return inv_sq


# ---------------------------------------------------------------------------- posed elements


@_compiled
def pose_elements(frames, lengths, capsule_bones, sphere_bones, sphere_local, triangle_bones,
                  triangle_local, capsule_heads, capsule_axes, capsule_lengths, sphere_centers,
                  triangles):
    """.surface.SurfaceElements.at_pose for F frames: bone ``frames`` (F, B, 4, 4) and
    ``lengths`` (F, B); sphere centres ``sphere_local`` (S, 3) and triangle vertices
    ``triangle_local`` (T, 3, 3) in their bones' frames (``triangle_bones`` (T, 3)). Writes
    ``capsule_heads``, ``capsule_axes`` (F, C, 3), ``capsule_lengths`` (F, C),
    ``sphere_centers`` (F, S, 3) and ``triangles`` (F, T, 3, 3)."""
    for f in range(frames.shape[0]):
        for c in range(capsule_bones.shape[0]):
            b = capsule_bones[c]
            for i in range(3):
                capsule_heads[f, c, i] = frames[f, b, i, 3]
                capsule_axes[f, c, i] = frames[f, b, i, 2]
            capsule_lengths[f, c] = lengths[f, b]
        for s in range(sphere_bones.shape[0]):
            _place(frames, f, sphere_bones[s], sphere_local[s], sphere_centers[f, s])
        for t in range(triangle_bones.shape[0]):
            for k in range(3):
                _place(frames, f, triangle_bones[t, k], triangle_local[t, k], triangles[f, t, k])


@_compiled
def _place(frames, f, b, local, out):
    """Bone ``b``'s frame ``f`` applied to the point ``local`` (3,), into ``out`` (3,) (the
    products and sums of the reference's ``rotate``, then the origin)."""
    for i in range(3):
        out[i] = (frames[f, b, i, 0] * local[0] + frames[f, b, i, 1] * local[1]
                  + frames[f, b, i, 2] * local[2]) + frames[f, b, i, 3]


# --------------------------------------------------------------------------- closest points


@_compiled
def closest_points(p, rotations, capsule_bones, capsule_heads, capsule_axes, capsule_lengths,
                   capsule_radii, sphere_bones, sphere_centers, sphere_radii, triangles,
                   floor_height, full, points, distances, parameters, normals):
    """.surface.PosedSurface.closest for F frames: ``p`` (F|1, P, 3); ``rotations``
    (F|1, B, 3, 3) (or the bone frames (F|1, B, 4, 4) whose top-left they are);
    ``capsule_bones`` (C,), heads and axes (F|1, C, 3), lengths (F|1, C), radii (C, 2);
    ``sphere_bones`` (S,), centres (F|1, S, 3), radii (S,); ``triangles`` (F|1, T, 3, 3).
    Writes points (F, P, E, 3), distances (F, P, E) and, with ``full``, parameters
    (F, P, E, 4) and normals (F, P, E, 3), E = C + S + T + 1 (the floor at ``floor_height``)."""
    frames, count = points.shape[0], points.shape[1]
    n_cap, n_sph, n_tri = capsule_bones.shape[0], sphere_bones.shape[0], triangles.shape[1]
    first_tri = n_cap + n_sph
    floor = first_tri + n_tri
    constants = np.empty((n_tri, 16))
    for f in range(frames):
        fp = f if p.shape[0] > 1 else 0
        fs = f if capsule_heads.shape[0] > 1 else 0
        for t in range(n_tri):
            _triangle_frame(triangles, fs, t, constants)
        for j in range(count):
            px, py, pz = p[fp, j, 0], p[fp, j, 1], p[fp, j, 2]
            for c in range(n_cap):
                hx, hy, hz = capsule_heads[fs, c, 0], capsule_heads[fs, c, 1], \
                    capsule_heads[fs, c, 2]
                ax, ay, az = capsule_axes[fs, c, 0], capsule_axes[fs, c, 1], \
                    capsule_axes[fs, c, 2]
                length = capsule_lengths[fs, c]
                t = _clip01(((px - hx) * ax + (py - hy) * ay + (pz - hz) * az) / length)
                reach = t * length
                qx, qy, qz = hx + reach * ax, hy + reach * ay, hz + reach * az
                rx, ry, rz = px - qx, py - qy, pz - qz
                dist_axis = math.sqrt(rx * rx + ry * ry + rz * rz)
                radius = capsule_radii[c, 0] + t * (capsule_radii[c, 1] - capsule_radii[c, 0])
                b = capsule_bones[c]
                if dist_axis > 1e-12:
                    ux, uy, uz = rx / dist_axis, ry / dist_axis, rz / dist_axis
                else:  # on the axis: the bone's +Y
                    ux, uy, uz = rotations[fs, b, 0, 1], rotations[fs, b, 1, 1], \
                        rotations[fs, b, 2, 1]
                points[f, j, c, 0] = qx + radius * ux
                points[f, j, c, 1] = qy + radius * uy
                points[f, j, c, 2] = qz + radius * uz
                distances[f, j, c] = dist_axis - radius
                if full:
                    parameters[f, j, c, 0] = t
                    for i in range(3):
                        parameters[f, j, c, 1 + i] = (rotations[fs, b, 0, i] * ux
                                                      + rotations[fs, b, 1, i] * uy
                                                      + rotations[fs, b, 2, i] * uz)
                    normals[f, j, c, 0] = ax
                    normals[f, j, c, 1] = ay
                    normals[f, j, c, 2] = az
            for s in range(n_sph):
                e = n_cap + s
                cx, cy, cz = sphere_centers[fs, s, 0], sphere_centers[fs, s, 1], \
                    sphere_centers[fs, s, 2]
                dx, dy, dz = px - cx, py - cy, pz - cz
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                b = sphere_bones[s]
                if dist > 1e-12:
                    ux, uy, uz = dx / dist, dy / dist, dz / dist
                else:  # at the centre: the bone's +Z
                    ux, uy, uz = rotations[fs, b, 0, 2], rotations[fs, b, 1, 2], \
                        rotations[fs, b, 2, 2]
                radius = sphere_radii[s]
                points[f, j, e, 0] = cx + radius * ux
                points[f, j, e, 1] = cy + radius * uy
                points[f, j, e, 2] = cz + radius * uz
                distances[f, j, e] = dist - radius
                if full:
                    for i in range(3):
                        parameters[f, j, e, i] = (rotations[fs, b, 0, i] * ux
                                                  + rotations[fs, b, 1, i] * uy
                                                  + rotations[fs, b, 2, i] * uz)
                    parameters[f, j, e, 3] = 0.0
                    normals[f, j, e, 0] = ux
                    normals[f, j, e, 1] = uy
                    normals[f, j, e, 2] = uz
            for t in range(n_tri):
                e = first_tri + t
                u, v, w, ox, oy, oz = _closest_on_triangle(px, py, pz, constants, t)
                nx, ny, nz = constants[t, 13], constants[t, 14], constants[t, 15]
                points[f, j, e, 0] = px - ox
                points[f, j, e, 1] = py - oy
                points[f, j, e, 2] = pz - oz
                signed = math.sqrt(ox * ox + oy * oy + oz * oz)
                if ox * nx + oy * ny + oz * nz < 0:
                    signed = -signed
                distances[f, j, e] = signed
                if full:
                    parameters[f, j, e, 0] = u
                    parameters[f, j, e, 1] = v
                    parameters[f, j, e, 2] = w
                    parameters[f, j, e, 3] = 0.0
                    normals[f, j, e, 0] = nx
                    normals[f, j, e, 1] = ny
                    normals[f, j, e, 2] = nz
            points[f, j, floor, 0] = px
            points[f, j, floor, 1] = py
            points[f, j, floor, 2] = floor_height
            distances[f, j, floor] = pz - floor_height
            if full:
                parameters[f, j, floor, 0] = px
                parameters[f, j, floor, 1] = py
                parameters[f, j, floor, 2] = 0.0
                parameters[f, j, floor, 3] = 0.0
                normals[f, j, floor, 0] = 0.0
                normals[f, j, floor, 1] = 0.0
                normals[f, j, floor, 2] = 1.0


@_compiled
def raw_weights(kinds, offsets, normals, epsilon, behind_depth, out):
    """.surface.raw_weights: ``offsets``, ``normals`` (N, E, 3), ``kinds`` (E,); writes
    ``out`` (N, E)."""
    for n in range(offsets.shape[0]):
        for e in range(offsets.shape[1]):
            vx, vy, vz = offsets[n, e, 0], offsets[n, e, 1], offsets[n, e, 2]
            length = math.sqrt(vx * vx + vy * vy + vz * vz)
            vn = vx * normals[n, e, 0] + vy * normals[n, e, 1] + vz * normals[n, e, 2]
            out[n, e] = _raw_weight(kinds[e], length, vn, epsilon, behind_depth)


@_compiled
def points_from_parameters(parameters, rotations, capsule_bones, capsule_heads, capsule_axes,
                           capsule_lengths, capsule_radii, sphere_bones, sphere_centers,
                           sphere_radii, triangles, floor_height, out):
    """.surface.PosedSurface.points_from_parameters: ``parameters`` (F|1, P, E, 4) on the
    posed elements (as :func:`closest_points` takes them); writes ``out`` (F, P, E, 3)."""
    for f in range(out.shape[0]):
        _points_of_frame(parameters, f if parameters.shape[0] > 1 else 0, rotations,
                         capsule_bones, capsule_heads, capsule_axes, capsule_lengths,
                         capsule_radii, sphere_bones, sphere_centers, sphere_radii, triangles,
                         f if capsule_heads.shape[0] > 1 else 0, floor_height, out[f])


@_compiled
def _points_of_frame(parameters, fq, rotations, capsule_bones, capsule_heads, capsule_axes,
                     capsule_lengths, capsule_radii, sphere_bones, sphere_centers, sphere_radii,
                     triangles, fs, floor_height, out):
    """One frame of :func:`points_from_parameters` into ``out`` (P, E, 3)."""
    n_cap, n_sph, n_tri = capsule_bones.shape[0], sphere_bones.shape[0], triangles.shape[1]
    floor = n_cap + n_sph + n_tri
    for j in range(out.shape[0]):
        for c in range(n_cap):
            tt = parameters[fq, j, c, 0]
            radius = capsule_radii[c, 0] + tt * (capsule_radii[c, 1] - capsule_radii[c, 0])
            reach = tt * capsule_lengths[fs, c]
            b = capsule_bones[c]
            for i in range(3):
                radial = (rotations[fs, b, i, 0] * parameters[fq, j, c, 1]
                          + rotations[fs, b, i, 1] * parameters[fq, j, c, 2]
                          + rotations[fs, b, i, 2] * parameters[fq, j, c, 3])
                axis_point = capsule_heads[fs, c, i] + reach * capsule_axes[fs, c, i]
                out[j, c, i] = axis_point + radius * radial
        for s in range(n_sph):
            e = n_cap + s
            b = sphere_bones[s]
            for i in range(3):
                direction = (rotations[fs, b, i, 0] * parameters[fq, j, e, 0]
                             + rotations[fs, b, i, 1] * parameters[fq, j, e, 1]
                             + rotations[fs, b, i, 2] * parameters[fq, j, e, 2])
                out[j, e, i] = sphere_centers[fs, s, i] + sphere_radii[s] * direction
        for t in range(n_tri):
            e = n_cap + n_sph + t
            for i in range(3):
                out[j, e, i] = (parameters[fq, j, e, 0] * triangles[fs, t, 0, i]
                                + parameters[fq, j, e, 1] * triangles[fs, t, 1, i]
                                + parameters[fq, j, e, 2] * triangles[fs, t, 2, i])
        out[j, floor, 0] = parameters[fq, j, floor, 0]
        out[j, floor, 1] = parameters[fq, j, floor, 1]
        out[j, floor, 2] = floor_height


# ------------------------------------------------------------------------------ penetration


@_compiled
def shell_penetration(p, closed, faces, have_face_closest, face_distances, face_points, depth,
                      nearest):
    """.surface.ClosedShell.penetration for F frames: points ``p`` (F|1, P, 3); the closed
    shell's triangles ``closed`` (F|1, T + K, 3, 3) (its T faces, then K caps); the mesh's
    ``faces`` (F|1, T, 3, 3) in their own winding; with ``have_face_closest``, the points'
    closest points on those faces, ``face_distances`` (F|1, P, T) and ``face_points``
    (F|1, P, T, 3) (else computed here). Writes ``depth`` (F, P) and ``nearest`` (F, P, 3)."""
    frames, count = depth.shape
    n_faces, n_closed = faces.shape[1], closed.shape[1]
    constants = np.empty((n_closed, 16))
    face_constants = np.empty((n_faces, 16))
    low = np.empty(3)
    high = np.empty(3)
    placed = -1  # the frame of closed whose constants are in ``constants``
    for f in range(frames):
        fp = f if p.shape[0] > 1 else 0
        fc = f if closed.shape[0] > 1 else 0
        for k in range(3):
            low[k] = closed[fc, 0, 0, k]
            high[k] = closed[fc, 0, 0, k]
        for t in range(n_closed):
            for v in range(3):
                for k in range(3):
                    low[k] = _minimum(low[k], closed[fc, t, v, k])
                    high[k] = _maximum(high[k], closed[fc, t, v, k])
        for j in range(count):
            px, py, pz = p[fp, j, 0], p[fp, j, 1], p[fp, j, 2]
            depth[f, j] = 0.0
            nearest[f, j, 0], nearest[f, j, 1], nearest[f, j, 2] = px, py, pz
            if not (low[0] <= px <= high[0] and low[1] <= py <= high[1]
                    and low[2] <= pz <= high[2]):
                continue
            if not _winding_number(px, py, pz, closed, fc) > 0.5:
                continue
            if placed != fc:
                for t in range(n_closed):
                    _triangle_frame(closed, fc, t, constants)
                for t in range(n_faces):
                    _triangle_frame(faces, fc, t, face_constants)
                placed = fc
            best = np.inf
            bx = by = bz = 0.0
            ff = f if face_distances.shape[0] > 1 else 0
            for t in range(n_faces):
                if have_face_closest:
                    distance = abs(face_distances[ff, j, t])
                    sx, sy, sz = face_points[ff, j, t, 0], face_points[ff, j, t, 1], \
                        face_points[ff, j, t, 2]
                else:
                    _, _, _, ox, oy, oz = _closest_on_triangle(px, py, pz, face_constants, t)
                    distance = math.sqrt(ox * ox + oy * oy + oz * oz)
                    sx, sy, sz = px - ox, py - oy, pz - oz
                if distance < best:
                    best, bx, by, bz = distance, sx, sy, sz
            for t in range(n_faces, n_closed):  # the caps
                _, _, _, ox, oy, oz = _closest_on_triangle(px, py, pz, constants, t)
                distance = math.sqrt(ox * ox + oy * oy + oz * oz)
                if distance < best:
                    best, bx, by, bz = distance, px - ox, py - oy, pz - oz
            depth[f, j] = best
            nearest[f, j, 0], nearest[f, j, 1], nearest[f, j, 2] = bx, by, bz


@_compiled
def _winding_number(px, py, pz, closed, fc):
    """The generalised winding number of one point with respect to triangles ``closed[fc]``
    (T, 3, 3): the sum of their signed solid angles (Van Oosterom and Strackee) over 4 pi
    (the numpy reference is ``winding_numbers`` in tests/core/reference/winding.py)."""
    total = 0.0
    for t in range(closed.shape[1]):
        ax, ay, az = closed[fc, t, 0, 0] - px, closed[fc, t, 0, 1] - py, closed[fc, t, 0, 2] - pz
        bx, by, bz = closed[fc, t, 1, 0] - px, closed[fc, t, 1, 1] - py, closed[fc, t, 1, 2] - pz
        cx, cy, cz = closed[fc, t, 2, 0] - px, closed[fc, t, 2, 1] - py, closed[fc, t, 2, 2] - pz
        la = math.sqrt(ax * ax + ay * ay + az * az)
        lb = math.sqrt(bx * bx + by * by + bz * bz)
        lc = math.sqrt(cx * cx + cy * cy + cz * cz)
        triple = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
               + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
        total += math.atan2(triple, den)
    return total / (2.0 * np.pi)
