"""Analytic closed triangle meshes for the skin tests, wound counter-clockwise seen from
outside: a box, a UV sphere with its poles on the z axis, and a capsule along z."""

from __future__ import annotations

import numpy as np


def box(low, high) -> tuple[np.ndarray, np.ndarray]:
    """The box from ``low`` to ``high`` (3,): 8 vertices, 12 triangles."""
    lo, hi = np.asarray(low, float), np.asarray(high, float)
    v = np.array([[(lo, hi)[(i >> k) & 1][k] for k in range(3)] for i in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tri = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(tri, dtype=np.int64)


def _rings(profile, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution about z: ``profile`` a list of (radius, z) from the
    bottom pole (radius 0) to the top pole (radius 0), ``segments`` around."""
    angles = 2 * np.pi * np.arange(segments) / segments
    verts = [np.array([0.0, 0.0, profile[0][1]])]
    for r, z in profile[1:-1]:
        verts.extend(np.array([r * np.cos(a), r * np.sin(a), z]) for a in angles)
    verts.append(np.array([0.0, 0.0, profile[-1][1]]))
    rings = len(profile) - 2
    tri = []
    top = 1 + rings * segments
    for k in range(segments):
        n = (k + 1) % segments
        tri.append((0, 1 + n, 1 + k))
        last = 1 + (rings - 1) * segments
        tri.append((top, last + k, last + n))
        for j in range(rings - 1):
            a, b = 1 + j * segments + k, 1 + j * segments + n
            c, d = a + segments, b + segments
            tri.extend([(a, b, d), (a, d, c)])
    return np.array(verts), np.array(tri, dtype=np.int64)


def uv_sphere(radius: float = 1.0, centre=(0.0, 0.0, 0.0), rings: int = 24,
              segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere (vertices on the sphere, the poles on the z axis through ``centre``)."""
    polar = np.linspace(np.pi, 0.0, rings + 1)
    v, t = _rings([(radius * np.sin(a), radius * np.cos(a)) for a in polar], segments)
    v[0, :2] = v[-1, :2] = 0.0
    return v + np.asarray(centre, float), t


def capsule(radius: float, half_length: float, rings: int = 12, segments: int = 32
            ) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along z: a cylinder of ``radius`` from -half_length to +half_length with a
    hemisphere on each end (poles at +-(half_length + radius))."""
    polar = np.linspace(np.pi, np.pi / 2, rings + 1)
    bottom = [(radius * np.sin(a), -half_length + radius * np.cos(a)) for a in polar]
    top = [(r, -z) for r, z in reversed(bottom)]
    v, t = _rings(bottom + top, segments)
    v[0, :2] = v[-1, :2] = 0.0
    return v, t
