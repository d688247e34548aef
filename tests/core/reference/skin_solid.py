"""The numpy reference of the skin solid's kernels (``core/kernels/skin_solid.py``): the
shrinking-ball radii, the balls skinned at a pose with their groups' bounds, the deepest ball of
a point, points and rigid point sets moved out of the balls, and an arm's forearm swung out, in
whole-array numpy, which the agreement tests hold the kernels to (to rounding)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from selfcontact_retarget.core.geometry import transforms as tf

Array = NDArray[np.float64]


def shrinking_radii(rest: Array, normals: Array, samples: NDArray[np.int64],
                    largest: float) -> Array:
    d = rest[samples][:, None, :] - rest[None]  # p - q (S, V, 3)
    behind = np.einsum("svi,si->sv", d, normals[samples])
    d2 = np.einsum("svi,svi->sv", d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where((behind > 1e-9) & (d2 >= 1e-12), d2 / (2.0 * behind), np.inf)
    return np.minimum(r.min(axis=1), largest)


def placed_balls(centres: Array, group_bones: NDArray[np.int64], starts: NDArray[np.int64],
                 rest_centre: Array, reach: Array, matrices: Array
                 ) -> tuple[Array, Array, Array]:
    """Every ball's centre (F, N, 3) carried by its group's bone, and the groups' bounding
    spheres (F, G, 3), (F, G)."""
    bone = np.repeat(group_bones, np.diff(starts))
    m = matrices[:, bone]  # (F, N, 4, 4)
    out = np.einsum("fnij,nj->fni", m[..., :3, :3], centres) + m[..., :3, 3]
    g = matrices[:, group_bones]
    gc = np.einsum("fgij,gj->fgi", g[..., :3, :3], rest_centre) + g[..., :3, 3]
    return out, gc, np.broadcast_to(reach, gc.shape[:-1])


def _chosen(starts: NDArray[np.int64], groups: NDArray[np.int64]) -> NDArray[np.int64]:
    return np.concatenate([np.arange(starts[g], starts[g + 1]) for g in groups]
                          + [np.zeros(0, dtype=np.int64)])


def deepest(points: Array, centres: Array, radii: Array, starts: NDArray[np.int64],
            groups: NDArray[np.int64]) -> tuple[Array, Array]:
    """Depth (F, P) and unit direction out (F, P, 3) of the deepest chosen ball (the groups'
    bounds only skip balls a point is outside of, so the reference takes every chosen ball)."""
    n = _chosen(starts, groups)
    offset = points[:, :, None, :] - centres[:, None, n]  # (F, P, N, 3)
    d = np.linalg.norm(offset, axis=-1)
    depth = radii[n] - d
    if not n.size:
        return np.zeros(points.shape[:-1]), np.zeros(points.shape)
    k = np.argmax(depth, axis=-1)
    best = np.take_along_axis(depth, k[..., None], -1)[..., 0]
    way = np.take_along_axis(offset, k[..., None, None], -2)[..., 0, :]
    dist = np.take_along_axis(d, k[..., None], -1)
    way = np.where(dist > 1e-12, way / np.maximum(dist, 1e-300), [0.0, 0.0, 1.0])
    inside = best > 0
    return np.where(inside, best, 0.0), np.where(inside[..., None], way, 0.0)


def pushed_out(points: Array, allowed: Array, centres: Array, radii: Array,
               starts: NDArray[np.int64], groups: NDArray[np.int64], passes: int) -> Array:
    p = points.copy()
    for _ in range(passes):
        depth, way = deepest(p, centres, radii, starts, groups)
        move = np.maximum(depth - allowed, 0.0)
        p = p + move[..., None] * way
    return p


def rigid_shift(local: Array, rotations: Array, origins: Array, allowed: float,
                centres: Array, radii: Array, starts: NDArray[np.int64],
                groups: NDArray[np.int64], passes: int, move_bound: Array) -> Array:
    shift, moved = np.zeros(origins.shape), np.zeros(len(origins))
    for _ in range(passes):
        world = np.einsum("fij,sj->fsi", rotations, local) + (origins + shift)[:, None]
        depth, way = deepest(world, centres, radii, starts, groups)
        k = np.argmax(depth, axis=-1)
        worst = np.take_along_axis(depth, k[:, None], 1)[:, 0]
        out = np.take_along_axis(way, k[:, None, None], 1)[:, 0]
        move = np.maximum(np.minimum(worst - allowed, move_bound - moved), 0.0)
        moved += move
        shift = shift + move[:, None] * out
    return shift


def forearm_poles(rot: Array, root: Array, upper: int, lower: int, l1: float, l2: float,
                  local: Array, allowed: float, angles: Array, pole_reach: float,
                  held: NDArray[np.bool_], centres: Array, radii: Array,
                  starts: NDArray[np.int64], groups: NDArray[np.int64]
                  ) -> tuple[Array, NDArray[np.bool_]]:
    elbow = root + l1 * rot[:, upper, :, 2]
    r = rot[:, lower]

    def depth_of(turn: Array) -> tuple[Array, Array]:
        """The forearm's deepest depth (F,) and elbow (F, 3) with the arm turned by
        ``turn`` (F, 3, 3) about the root."""
        e = root + np.einsum("fij,fj->fi", turn, elbow - root)
        world = np.einsum("fij,sj->fsi", turn @ r, local) + e[:, None]
        return deepest(world, centres, radii, starts, groups)[0].max(axis=1), e

    now, _ = depth_of(np.broadcast_to(np.eye(3), r.shape))
    axis = tf.normalized(elbow + l2 * r[..., 2] - root)
    least = now - allowed
    poles, pick = np.zeros(root.shape), np.full(len(rot), -1)
    for k, angle in enumerate(angles):
        depth, e = depth_of(tf.axis_angle_matrix(axis, np.full(len(rot), angle)))
        cost = np.maximum(depth - allowed, 0.0)
        better = ~held & (now > allowed) & (cost < least - 1e-4)
        least = np.where(better, cost, least)
        pick = np.where(better, k, pick)
        poles[better] = e[better]
    moved = pick >= 0
    offset = poles - root
    along = np.einsum("fi,fi->f", offset, axis)
    across = offset - along[:, None] * axis
    size = np.linalg.norm(across, axis=-1)
    scale = np.where((size > 1e-9) & (size < pole_reach), pole_reach / np.maximum(size, 1e-300),
                     1.0)
    poles = np.where(moved[:, None], root + along[:, None] * axis + scale[:, None] * across,
                     poles)
    return poles, moved
