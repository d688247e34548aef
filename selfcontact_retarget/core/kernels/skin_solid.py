"""Compiled kernels of the skin solid (:mod:`..retarget.skin_solid`): the avatar's body as a
union of balls inside its skin, fitted once at rest, each carried by its vertex's heaviest
bone, and points or rigid point sets kept out of it.

The fit is the shrinking-ball construction of the medial axis (Ma, Bae, Choi and Guibas 2012):
a ball touching the surface at a vertex p from inside, centre p - r n (n the outward normal),
grows until another vertex q would enter it, which happens at r = |p - q|^2 / (2 (p - q) . n)
for every q behind p's tangent plane; its radius is the smallest such r. Such balls lie inside
the skin (between vertices by at most their sag), so the union's depth at a point, the largest
r - |x - c| over the balls, is close to its distance to the skin inside it.

Balls are grouped by their heaviest bone, which carries them rigidly, and by place (consecutive
in the arrays); a group's bounding sphere at a pose skips it for points outside, and its balls
are placed at a pose only once a query comes within it. Conventions as in :mod:`.surface`:
float64 C-contiguous arrays, int64 indices, outputs written into arrays the caller gives.
"""

from __future__ import annotations

import math

import numpy as np

from ..compiled import jit
from .linalg import _rotation_about33 as _rotation_about
from .skin import bone_motions

__all__ = ["deepest_kernel", "forearm_poles_kernel", "fresh_starts_kernel", "place_balls_kernel",
           "pose_groups_kernel", "pushed_out_kernel", "rigid_shift_kernel",
           "shrinking_radii_kernel"]


@jit
def shrinking_radii_kernel(rest, normals, samples, largest, out):
    """The shrinking-ball radius (S,) of each vertex ``samples`` (S,) of ``rest`` (V, 3), with
    outward unit ``normals`` (V, 3), against every other vertex, at most ``largest``."""
    for k in range(samples.shape[0]):
        p = samples[k]
        px, py, pz = rest[p, 0], rest[p, 1], rest[p, 2]
        nx, ny, nz = normals[p, 0], normals[p, 1], normals[p, 2]
        best = largest
        for q in range(rest.shape[0]):
            dx, dy, dz = px - rest[q, 0], py - rest[q, 1], pz - rest[q, 2]
            behind = dx * nx + dy * ny + dz * nz
            if behind <= 1e-9:
                continue
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < 1e-12:
                continue
            r = d2 / (2.0 * behind)
            if r < best:
                best = r
        out[k] = best


@jit
def pose_groups_kernel(rest_centre, bones, reach, frames, rest_inverse, matrices, group_centre,
                       group_radius):
    """The groups' bounding spheres at F poses: each bone's motion from its rest at world
    ``frames`` (F, B, 4, 4) (:func:`.skin.bone_motions`, from ``rest_inverse`` (B, 4, 4))
    into ``matrices`` (F, B + 1, 4, 4); each group's rest centre (G, 3) moved by the
    motion of the bone (G,) all its balls ride into ``group_centre`` (F, G, 3), and its radius
    ``reach`` (G,) into ``group_radius`` (F, G) (the balls themselves are placed only where a
    query comes near, :func:`_placed`)."""
    bone_motions(frames, rest_inverse, matrices)
    for f in range(frames.shape[0]):
        for g in range(rest_centre.shape[0]):
            m = matrices[f, bones[g]]
            x, y, z = rest_centre[g, 0], rest_centre[g, 1], rest_centre[g, 2]
            for i in range(3):
                group_centre[f, g, i] = m[i, 0] * x + m[i, 1] * y + m[i, 2] * z + m[i, 3]
            group_radius[f, g] = reach[g]


@jit
def _placed(f, g, starts, centres, lazy):
    """Group ``g``'s balls placed at pose ``f`` into ``centres`` (F, N, 3), once: ``lazy`` is
    (their rest centres (N, 3), the group's bone (G,), the bone motions (F, B, 4, 4), which
    groups are placed already (F, G))."""
    rest, bones, matrices, placed = lazy
    if placed[f, g]:
        return
    m = matrices[f, bones[g]]
    for n in range(starts[g], starts[g + 1]):
        x, y, z = rest[n, 0], rest[n, 1], rest[n, 2]
        for i in range(3):
            centres[f, n, i] = m[i, 0] * x + m[i, 1] * y + m[i, 2] * z + m[i, 3]
    placed[f, g] = True


@jit
def place_balls_kernel(starts, centres, lazy):
    """Every group's balls placed at every pose into ``centres`` (F, N, 3) (:func:`_placed`)."""
    for f in range(centres.shape[0]):
        for g in range(starts.shape[0] - 1):
            _placed(f, g, starts, centres, lazy)


@jit
def _deepest(x, y, z, f, centres, radii, starts, group_centre, group_radius, lazy, groups,
             out):
    """The deepest ball of ``groups`` (the chosen groups' indices) that point (x, y, z) lies
    in at pose ``f``: its depth r - |x - c| (0 when in none) and the unit direction from its
    centre to the point, into ``out`` (4,)."""
    _deepest_above(x, y, z, 0.0, f, centres, radii, starts, group_centre, group_radius, lazy,
                   groups, out)


@jit
def _deepest_above(x, y, z, floor, f, centres, radii, starts, group_centre, group_radius,
                   lazy, groups, out):
    """:func:`_deepest`, the depth r - |x - c| signed and no less than ``floor`` (<= 0): a
    point outside every ball but within -``floor`` of one gets minus its distance from the
    nearest (a gap), one farther ``floor``."""
    best = floor
    out[0], out[1], out[2], out[3] = floor, 0.0, 0.0, 0.0
    for k in range(groups.shape[0]):
        g = groups[k]
        dx = x - group_centre[f, g, 0]
        dy = y - group_centre[f, g, 1]
        dz = z - group_centre[f, g, 2]
        reach = group_radius[f, g] - floor
        if dx * dx + dy * dy + dz * dz >= reach * reach:
            continue
        _placed(f, g, starts, centres, lazy)
        for n in range(starts[g], starts[g + 1]):
            dx = x - centres[f, n, 0]
            dy = y - centres[f, n, 1]
            dz = z - centres[f, n, 2]
            r = radii[n] - floor
            d2 = dx * dx + dy * dy + dz * dz
            if d2 >= r * r:
                continue
            d = math.sqrt(d2)
            if r - d + floor > best:
                best = r - d + floor
                out[0] = best
                if d > 1e-12:
                    out[1], out[2], out[3] = dx / d, dy / d, dz / d
                else:
                    out[1], out[2], out[3] = 0.0, 0.0, 1.0


@jit
def _nearby(x, y, z, reach, f, group_centre, group_radius, groups, out):
    """The groups of ``groups`` whose bounding sphere at pose ``f`` comes within ``reach`` of
    point (x, y, z), into ``out`` (K,); their count."""
    count = 0
    for k in range(groups.shape[0]):
        g = groups[k]
        dx = x - group_centre[f, g, 0]
        dy = y - group_centre[f, g, 1]
        dz = z - group_centre[f, g, 2]
        bound = group_radius[f, g] + reach
        if dx * dx + dy * dy + dz * dz < bound * bound:
            out[count] = g
            count += 1
    return count


@jit
def deepest_kernel(points, centres, radii, starts, group_centre, group_radius, lazy, groups,
                   depth, direction):
    """How deep each of ``points`` (F, P, 3) lies in the balls of ``groups`` (K,) at its pose
    (``centres`` (F, N, 3), placed as queries need them from ``lazy`` (:func:`_placed`), and
    the groups' bounds of :func:`pose_groups_kernel`): the depth of
    the deepest ball into ``depth`` (F, P) (0 outside every ball) and the unit direction out
    of it into ``direction`` (F, P, 3)."""
    best = np.empty(4)
    for f in range(points.shape[0]):
        for p in range(points.shape[1]):
            _deepest(points[f, p, 0], points[f, p, 1], points[f, p, 2], f, centres, radii,
                     starts, group_centre, group_radius, lazy, groups, best)
            depth[f, p] = best[0]
            for i in range(3):
                direction[f, p, i] = best[i + 1]


@jit
def pushed_out_kernel(points, allowed, centres, radii, starts, group_centre, group_radius,
                      lazy, groups, passes, start, carry, out):
    """``points`` (F, P, 3) moved out of the balls of ``groups`` until they lie no deeper than
    ``allowed`` (F, P) in any (at most ``passes`` moves, each out of the deepest ball), into
    ``out`` (F, P, 3); each frame's point from the share ``carry`` (F,) of how far the frame
    before's was moved (``start`` (P, 3) before the first frame), as
    :func:`rigid_shift_kernel` carries a set."""
    best = np.empty(4)
    for f in range(points.shape[0]):
        for p in range(points.shape[1]):
            if f == 0:
                ox, oy, oz = start[p, 0], start[p, 1], start[p, 2]
            else:
                ox = out[f - 1, p, 0] - points[f - 1, p, 0]
                oy = out[f - 1, p, 1] - points[f - 1, p, 1]
                oz = out[f - 1, p, 2] - points[f - 1, p, 2]
            x, y, z = points[f, p, 0], points[f, p, 1], points[f, p, 2]
            if carry[f] > 0.0 and math.isfinite(ox + oy + oz):  # (not finite: afresh)
                x += carry[f] * ox
                y += carry[f] * oy
                z += carry[f] * oz
            for _ in range(passes):
                _deepest(x, y, z, f, centres, radii, starts, group_centre, group_radius,
                         lazy, groups, best)
                move = best[0] - allowed[f, p]
                if move <= 0.0:
                    break
                x += move * best[1]
                y += move * best[2]
                z += move * best[3]
            out[f, p, 0], out[f, p, 1], out[f, p, 2] = x, y, z


@jit
def fresh_starts_kernel(times, last_time, known, origins, last_origin, gap, jump, carry_time,
                        rate, share, step):
    """How each of F frames at ``times`` (F,) goes on from the frame before (``last_time`` and
    ``last_origin`` (3,) before the first, where ``known``): the share (F,) of the frame
    before's shift it starts from, exp(-dt / ``carry_time``), into ``share``, and the most
    its swing turns, ``rate`` dt, into ``step`` (F,); 0 and inf where it starts afresh: a
    first frame with none known before it, a frame ``gap`` seconds or more after the one
    before (or before it), one whose ``origins`` (F, 3) moved ``jump`` metres or more, or
    any of these not finite."""
    t = last_time
    px, py, pz = last_origin[0], last_origin[1], last_origin[2]
    for f in range(times.shape[0]):
        dt = times[f] - t
        dx, dy, dz = origins[f, 0] - px, origins[f, 1] - py, origins[f, 2] - pz
        on = (f > 0 or known) and 0.0 <= dt < gap and dx * dx + dy * dy + dz * dz < jump * jump
        if on:
            share[f] = math.exp(-dt / carry_time)
            step[f] = rate * dt
        else:
            share[f] = 0.0
            step[f] = math.inf
        t = times[f]
        px, py, pz = origins[f, 0], origins[f, 1], origins[f, 2]


@jit
def rigid_shift_kernel(local, rotations, origins, allowed, centres, radii, starts,
                       group_centre, group_radius, lazy, groups, passes, move_bound, start,
                       carry, shift):
    """The translation (F, 3) that carries a rigid point set out of the balls of ``groups``:
    its points ``local`` (S, 3) placed by ``rotations`` (F, 3, 3) and ``origins`` (F, 3). Each
    frame starts from the share ``carry`` (F,) of the frame before's translation (``start``
    (3,) before the first frame), so that a set deep in the body keeps the way out it came in
    by; each pass moves the set by the push of its deepest point (its depth less
    ``allowed``, out of its deepest ball), at most ``passes`` times and until the translation
    is ``move_bound`` (F,) long (the part carried counted), the sum into ``shift`` (F, 3)."""
    best = np.empty(4)
    near = np.empty(groups.shape[0], dtype=np.int64)
    # the set's centre and reach in its own frame
    cx, cy, cz, reach = 0.0, 0.0, 0.0, 0.0
    for s in range(local.shape[0]):
        cx += local[s, 0]
        cy += local[s, 1]
        cz += local[s, 2]
    cx, cy, cz = cx / local.shape[0], cy / local.shape[0], cz / local.shape[0]
    for s in range(local.shape[0]):
        d = math.sqrt((local[s, 0] - cx) ** 2 + (local[s, 1] - cy) ** 2
                      + (local[s, 2] - cz) ** 2)
        if d > reach:
            reach = d
    px, py, pz = start[0], start[1], start[2]
    for f in range(rotations.shape[0]):
        sx, sy, sz = 0.0, 0.0, 0.0
        if carry[f] > 0.0 and math.isfinite(px + py + pz):  # (a frame not finite: afresh)
            sx, sy, sz = carry[f] * px, carry[f] * py, carry[f] * pz
        moved = math.sqrt(sx * sx + sy * sy + sz * sz)
        # the groups the set can reach, moved by as much as it may still be moved
        wx = rotations[f, 0, 0] * cx + rotations[f, 0, 1] * cy + rotations[f, 0, 2] * cz
        wy = rotations[f, 1, 0] * cx + rotations[f, 1, 1] * cy + rotations[f, 1, 2] * cz
        wz = rotations[f, 2, 0] * cx + rotations[f, 2, 1] * cy + rotations[f, 2, 2] * cz
        count = _nearby(wx + origins[f, 0] + sx, wy + origins[f, 1] + sy,
                        wz + origins[f, 2] + sz, reach + max(move_bound[f] - moved, 0.0), f,
                        group_centre, group_radius, groups, near)
        chosen = near[:count]
        for _ in range(passes):
            deepest, mx, my, mz = allowed, 0.0, 0.0, 0.0
            for s in range(local.shape[0]):
                lx, ly, lz = local[s, 0], local[s, 1], local[s, 2]
                x = (rotations[f, 0, 0] * lx + rotations[f, 0, 1] * ly
                     + rotations[f, 0, 2] * lz + origins[f, 0] + sx)
                y = (rotations[f, 1, 0] * lx + rotations[f, 1, 1] * ly
                     + rotations[f, 1, 2] * lz + origins[f, 1] + sy)
                z = (rotations[f, 2, 0] * lx + rotations[f, 2, 1] * ly
                     + rotations[f, 2, 2] * lz + origins[f, 2] + sz)
                _deepest(x, y, z, f, centres, radii, starts, group_centre, group_radius,
                         lazy, chosen, best)
                if best[0] > deepest:
                    deepest, mx, my, mz = best[0], best[1], best[2], best[3]
            move = min(deepest - allowed, move_bound[f] - moved)
            if move <= 0.0:
                break
            moved += move
            sx += move * mx
            sy += move * my
            sz += move * mz
        shift[f, 0], shift[f, 1], shift[f, 2] = sx, sy, sz
        px, py, pz = sx, sy, sz


@jit
def _forearm_depth(r, ex, ey, ez, local, floor, end, f, centres, radii, starts, group_centre,
                   group_radius, lazy, groups, touched, best):
    """The deepest of a forearm's samples ``local`` (S, 3), placed by rotation ``r`` (3, 3)
    from its elbow (ex, ey, ez), in the balls of ``groups`` at pose ``f`` (0 when in none),
    and the deepest of those within ``end`` of the elbow along the bone in the balls of
    ``touched``, signed down to ``floor`` (:func:`_deepest_above`; ``floor`` when none)."""
    deepest, touch = 0.0, floor
    for s in range(local.shape[0]):
        lx, ly, lz = local[s, 0], local[s, 1], local[s, 2]
        x = r[0, 0] * lx + r[0, 1] * ly + r[0, 2] * lz + ex
        y = r[1, 0] * lx + r[1, 1] * ly + r[1, 2] * lz + ey
        z = r[2, 0] * lx + r[2, 1] * ly + r[2, 2] * lz + ez
        _deepest(x, y, z, f, centres, radii, starts, group_centre, group_radius, lazy, groups,
                 best)
        deepest = max(deepest, best[0])
        if lz < end:
            _deepest_above(x, y, z, floor, f, centres, radii, starts, group_centre,
                           group_radius, lazy, touched, best)
            touch = max(touch, best[0])
    return deepest, touch


@jit
def _swung_depth(angle, wx, wy, wz, r, ex, ey, ez, rx, ry, rz, local, floor, end, f,
                 centres, radii, starts, group_centre, group_radius, lazy, groups, touched,
                 best, turn, turned, elbow):
    """The deepest of a forearm's samples (:func:`_forearm_depth`) with its arm (lower bone
    rotation ``r``, elbow (ex, ey, ez)) turned by ``angle`` radians about the unit axis
    (wx, wy, wz) through its root (rx, ry, rz); the turned elbow into ``elbow`` (3,)."""
    _rotation_about(wx, wy, wz, angle, turn)
    for i in range(3):
        for j in range(3):
            turned[i, j] = turn[i, 0] * r[0, j] + turn[i, 1] * r[1, j] + turn[i, 2] * r[2, j]
    ox, oy, oz = ex - rx, ey - ry, ez - rz
    elbow[0] = rx + turn[0, 0] * ox + turn[0, 1] * oy + turn[0, 2] * oz
    elbow[1] = ry + turn[1, 0] * ox + turn[1, 1] * oy + turn[1, 2] * oz
    elbow[2] = rz + turn[2, 0] * ox + turn[2, 1] * oy + turn[2, 2] * oz
    return _forearm_depth(turned, elbow[0], elbow[1], elbow[2], local, floor, end, f,
                          centres, radii, starts, group_centre, group_radius, lazy, groups,
                          touched, best)


@jit
def forearm_poles_kernel(rot, root, upper, lower, l1, l2, local, allowed, angles,
                         pole_reach, held, pinned, touch_reach, touch_end, touch_cost, start,
                         step,
                         touch_limb, change_cost, centres, radii, starts, group_centre,
                         group_radius, lazy, groups, group_limbs, poles, moved, swing):
    """Where an arm's elbow is to swing about the shoulder-wrist axis so that its forearm
    comes out of the balls of ``groups``, for one limb placed at F poses in turn: its upper
    and lower bones ``upper``, ``lower`` of world rotations ``rot`` (F, B, 3, 3), from its
    ``root`` (F, 3), of lengths ``l1`` and ``l2``; the forearm's samples ``local`` (S, 3) in
    the lower bone's frame.

    Each frame aims at a swing and turns from the frame before's (``start`` radians before
    the first frame) toward it by at most ``step`` (F,) radians, into ``swing`` (F,). The aim:
    where the arm as placed sinks deeper than ``allowed``, the one of ``angles`` (K,) and the
    frame before's swing that leaves the least depth beyond ``allowed``, each costing
    ``change_cost`` metres per metre its elbow travels from where the frame before's swing
    put it (of equal costs the first: no swing, then the frame before's, then ``angles``,
    smallest first). Where the elbow is ``held`` (F,) (its forearm lies along something)
    the gap of the forearm's ``touch_end`` share nearest the elbow to the balls of the limb
    it touches, ``touch_limb`` (F,) (of ``group_limbs`` (G,), each group's; -1: none), down
    to ``touch_reach`` metres, costs ``touch_cost`` a metre: it swings to lie on that skin,
    not off it. Elsewhere, and where the arm is ``pinned`` (F,) (the other hand is on its
    upper arm, which a swing would move, or its elbow touches at a point), the
    aim is no swing. The pole to solve the arm through again, the
    elbow so turned carried at least ``pole_reach`` off the axis (so that the swivel follows
    it wholly), goes into ``poles`` (F, 3), and ``moved`` (F,) says where there is one."""
    best = np.empty(4)
    turn = np.empty((3, 3))
    turned = np.empty((3, 3))
    elbow = np.empty(3)
    near = np.empty(groups.shape[0], dtype=np.int64)
    touched = np.empty(groups.shape[0], dtype=np.int64)
    # the farthest a forearm sample lies from the bone's axis
    skin = 0.0
    for s in range(local.shape[0]):
        skin = max(skin, math.sqrt(local[s, 0] ** 2 + local[s, 1] ** 2))
    previous = start
    for f in range(rot.shape[0]):
        moved[f] = False
        if not math.isfinite(previous) or step[f] == math.inf:
            previous = 0.0  # afresh (or after a frame not finite)
        rx, ry, rz = root[f, 0], root[f, 1], root[f, 2]
        ex = rx + l1 * rot[f, upper, 0, 2]
        ey = ry + l1 * rot[f, upper, 1, 2]
        ez = rz + l1 * rot[f, upper, 2, 2]
        r = rot[f, lower]
        wx = ex + l2 * r[0, 2] - rx
        wy = ey + l2 * r[1, 2] - ry
        wz = ez + l2 * r[2, 2] - rz
        length = math.sqrt(wx * wx + wy * wy + wz * wz)
        if length < 1e-9:
            swing[f] = previous = 0.0
            continue
        wx, wy, wz = wx / length, wy / length, wz / length
        ox, oy, oz = ex - rx, ey - ry, ez - rz
        along = ox * wx + oy * wy + oz * wz
        off = math.sqrt(max(ox * ox + oy * oy + oz * oz - along * along, 0.0))
        aim = 0.0
        # the groups the forearm can reach as it swings: within its half length and skin of
        # its middle, and twice the elbow's distance from the axis (the most a swing moves it)
        floor = -touch_reach if held[f] else 0.0
        end = touch_end * l2 if held[f] else -1.0
        count = _nearby(ex + 0.5 * l2 * r[0, 2], ey + 0.5 * l2 * r[1, 2],
                        ez + 0.5 * l2 * r[2, 2], 0.5 * l2 + skin + 2.0 * off - floor, f,
                        group_centre, group_radius, groups, near)
        chosen = near[:count]
        # (the limb the performer's elbow touches: the skin the forearm is to lie on)
        kept = 0
        for k in range(count):
            if group_limbs[chosen[k]] == touch_limb[f]:
                touched[kept] = chosen[k]
                kept += 1
        now, touch = 0.0, 0.0
        if not pinned[f]:
            now, touch = _forearm_depth(r, ex, ey, ez, local, floor, end, f, centres, radii,
                                        starts, group_centre, group_radius, lazy, chosen,
                                        touched[:kept], best)
        if now > allowed:
            # (a held elbow's forearm is to stay on what it touches: its gap, down to
            # ``touch_reach``, costs as its depth does)
            least = (now - allowed + touch_cost * max(-touch, 0.0)
                     + change_cost * off * abs(previous))
            for k in range(-1, angles.shape[0]):
                angle = previous if k < 0 else angles[k]
                if k < 0 and previous == 0.0:
                    continue
                depth, touch = _swung_depth(angle, wx, wy, wz, r, ex, ey, ez, rx, ry, rz,
                                            local, floor, end, f, centres, radii, starts,
                                            group_centre, group_radius, lazy, chosen,
                                            touched[:kept], best, turn, turned, elbow)
                cost = (max(depth - allowed, 0.0) + touch_cost * max(-touch, 0.0)
                        + change_cost * off * abs(angle - previous))
                if cost < least - 1e-4:
                    least, aim = cost, angle
        angle = previous + min(max(aim - previous, -step[f]), step[f])
        swing[f] = previous = angle
        if angle == 0.0:
            continue
        _rotation_about(wx, wy, wz, angle, turn)
        tx = rx + turn[0, 0] * ox + turn[0, 1] * oy + turn[0, 2] * oz
        ty = ry + turn[1, 0] * ox + turn[1, 1] * oy + turn[1, 2] * oz
        tz = rz + turn[2, 0] * ox + turn[2, 1] * oy + turn[2, 2] * oz
        px, py, pz = tx - rx, ty - ry, tz - rz
        along = px * wx + py * wy + pz * wz
        ax, ay, az = px - along * wx, py - along * wy, pz - along * wz
        across = math.sqrt(ax * ax + ay * ay + az * az)
        scale = pole_reach / across if 1e-9 < across < pole_reach else 1.0
        poles[f, 0] = rx + along * wx + scale * ax
        poles[f, 1] = ry + along * wy + scale * ay
        poles[f, 2] = rz + along * wz + scale * az
        moved[f] = True
