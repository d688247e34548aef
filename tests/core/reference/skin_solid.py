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


def bone_motions(frames: Array, rest_inverse: Array) -> Array:
    """Each bone's motion from its rest (F, B + 1, 4, 4): W_b W0_b^-1, the identity last (as
    ``AvatarSkin.bone_matrices``)."""
    out = np.empty((frames.shape[0], frames.shape[1] + 1, 4, 4))
    out[:, :-1] = frames @ rest_inverse
    out[:, -1] = np.eye(4)
    return out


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
               starts: NDArray[np.int64], groups: NDArray[np.int64], passes: int,
               start: Array, carry: Array) -> Array:
    """Frame by frame, each point from its share ``carry`` of the frame before's push."""
    out, previous = np.empty(points.shape), np.asarray(start, dtype=np.float64)
    for f in range(len(points)):
        go_on = (carry[f] > 0.0) & np.all(np.isfinite(previous), axis=-1)
        p = points[f] + np.where(go_on[:, None], carry[f] * previous, 0.0)
        for _ in range(passes):
            depth, way = deepest(p[None], centres[f:f + 1], radii, starts, groups)
            move = np.maximum(depth[0] - allowed[f], 0.0)
            p = p + move[:, None] * way[0]
        out[f] = p
        previous = p - points[f]
    return out


def fresh_starts(times: Array, last_time: float, known: bool, origins: Array,
                 last_origin: Array, gap: float, jump: float, carry_time: float, rate: float
                 ) -> tuple[Array, Array]:
    """Each frame's share of the frame before's shift and its swing's step (F,), (F,)."""
    dt = np.diff(times, prepend=last_time)
    moved = np.linalg.norm(np.diff(origins, axis=0, prepend=last_origin[None]), axis=-1)
    with np.errstate(invalid="ignore"):
        on = (dt >= 0.0) & (dt < gap) & (moved < jump)
    on[0] &= known
    safe = np.where(on, dt, 0.0)
    return np.where(on, np.exp(-safe / carry_time), 0.0), np.where(on, rate * safe, np.inf)


def rigid_shift(local: Array, rotations: Array, origins: Array, allowed: float,
                centres: Array, radii: Array, starts: NDArray[np.int64],
                groups: NDArray[np.int64], passes: int, move_bound: Array,
                start: Array, carry: Array) -> Array:
    """Frame by frame, each from its share ``carry`` of the frame before's shift."""
    out, previous = np.zeros(origins.shape), np.asarray(start, dtype=np.float64)
    for f in range(len(origins)):
        go_on = carry[f] > 0.0 and np.all(np.isfinite(previous))
        shift = carry[f] * previous if go_on else np.zeros(3)
        moved = np.linalg.norm(shift)
        for _ in range(passes):
            world = rotations[f] @ local.T + (origins[f] + shift)[:, None]
            depth, way = deepest(world.T[None], centres[f:f + 1], radii, starts, groups)
            k = int(np.argmax(depth[0]))
            move = min(depth[0, k] - allowed, move_bound[f] - moved)
            if move <= 0.0:
                break
            moved += move
            shift = shift + move * way[0, k]
        out[f] = previous = shift
    return out


def signed_depth(points: Array, centres: Array, radii: Array, starts: NDArray[np.int64],
                 groups: NDArray[np.int64], floor: float) -> Array:
    """The deepest chosen ball's r - |x - c| (F, P), no less than ``floor`` (<= 0)."""
    n = _chosen(starts, groups)
    if not n.size:
        return np.full(points.shape[:-1], floor)
    d = np.linalg.norm(points[:, :, None, :] - centres[:, None, n], axis=-1)
    return np.maximum((radii[n] - d).max(axis=-1), floor)


def forearm_poles(rot: Array, root: Array, upper: int, lower: int, l1: float, l2: float,
                  local: Array, allowed: float, angles: Array, pole_reach: float,
                  held: NDArray[np.bool_], pinned: NDArray[np.bool_], touch_reach: float,
                  touch_end: float, touch_cost: float, start: float, step: Array,
                  touch_limb: NDArray[np.int64], change_cost: float, centres: Array,
                  radii: Array, starts: NDArray[np.int64], groups: NDArray[np.int64],
                  group_limbs: NDArray[np.int64]) -> tuple[Array, NDArray[np.bool_], Array]:
    """Frame by frame: the aim of the least cost (a held elbow's forearm's gap near the elbow
    costing as its depth), none where pinned, the swing turned toward it from the frame
    before's by at most ``step``."""
    f = len(rot)
    poles, moved, swing = np.zeros((f, 3)), np.zeros(f, dtype=bool), np.zeros(f)
    previous = float(start)
    for t in range(f):
        if not np.isfinite(previous) or step[t] == np.inf:
            previous = 0.0
        elbow = root[t] + l1 * rot[t, upper, :, 2]
        r = rot[t, lower]
        axis = elbow + l2 * r[:, 2] - root[t]
        axis = axis / np.linalg.norm(axis)
        offset = elbow - root[t]
        off = np.linalg.norm(offset - (offset @ axis) * axis)

        def depth_at(angle: float, t=t, r=r, elbow=elbow, axis=axis
                     ) -> tuple[float, float, Array]:
            turn = tf.axis_angle_matrix(axis, np.array(angle))
            e = root[t] + turn @ (elbow - root[t])
            world = (turn @ r @ local.T).T + e
            depth = deepest(world[None], centres[t:t + 1], radii, starts, groups)[0][0]
            touched = groups[group_limbs[groups] == touch_limb[t]]
            near_elbow = world[local[:, 2] < touch_end * l2]
            gap = signed_depth(near_elbow[None], centres[t:t + 1], radii, starts, touched,
                               -touch_reach)[0]
            touch = gap.max(initial=-touch_reach) if held[t] else 0.0
            return float(depth.max(initial=0.0)), float(touch), e

        aim = 0.0
        now, touch, _ = depth_at(0.0)
        if not pinned[t] and now > allowed:
            least = (now - allowed + touch_cost * max(-touch, 0.0)
                     + change_cost * off * abs(previous))
            tries = ([previous] if previous != 0.0 else []) + list(angles)
            for angle in tries:
                depth, touch, _ = depth_at(angle)
                cost = (max(depth - allowed, 0.0) + touch_cost * max(-touch, 0.0)
                        + change_cost * off * abs(angle - previous))
                if cost < least - 1e-4:
                    least, aim = cost, angle
        swing[t] = previous = previous + float(np.clip(aim - previous, -step[t], step[t]))
        if previous == 0.0:
            continue
        e = depth_at(previous)[2]
        o = e - root[t]
        along = o @ axis
        across = o - along * axis
        size = np.linalg.norm(across)
        scale = pole_reach / size if 1e-9 < size < pole_reach else 1.0
        poles[t] = root[t] + along * axis + scale * across
        moved[t] = True
    return poles, moved, swing
