"""The avatar's crude-mesh points measured on its mesh, one ray each from an anchor on the
skeleton: torso front, back and belly centre, jaw and the back-of-head sphere, palms, soles."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.geometry import transforms
from ..core.geometry.fitting import FitError, fit_sphere
from ..core.model.body_model import (
    BELLY_CENTRE,
    TORSO,
    CrudeMesh,
    Skeleton,
    Sphere,
    crude_mesh_from_world,
    palm_layout,
    sole_layout,
)
from ..core.model.humanoid import Topology, finger_joint_name, side_name, vertebra_joint_name
from .avatar_rays import _Rays, _unit
from .avatar_skeleton import _Body

Array = NDArray[np.float64]


@dataclass(frozen=True)
class _PointRay:
    """A surface point to find: from ``origin`` (inside the body) along ``direction`` (toward
    the surface). With ``reach`` the ray comes from outside instead, from ``origin + reach *
    direction`` back toward the origin, so inner geometry (a mouth cavity, eyes, teeth) and
    folds are never what it meets first."""

    name: str
    origin: Array
    direction: Array
    reach: float | None = None


def _cast_points(requests: list[_PointRay], rays: _Rays, warnings: list[str],
                 what: str) -> dict[str, Array]:
    origins = np.array([r.origin for r in requests])
    dirs = np.array([_unit(r.direction) for r in requests])
    reach = np.array([np.nan if r.reach is None else r.reach for r in requests])
    outside = np.isfinite(reach)
    start = np.where(outside[:, None], origins + np.nan_to_num(reach)[:, None] * dirs, origins)
    hits, mask = rays(start, np.where(outside[:, None], -dirs, dirs))
    # A ray from outside that passed the anchor went through the body without meeting the
    # surface in front of it: that is a miss too.
    along = np.einsum("ij,ij->i", hits - origins, dirs)
    mask &= ~outside | (along > -1e-4)
    if not np.all(mask):
        inner, inner_mask = rays(origins[~mask], dirs[~mask])
        hits[~mask] = inner
        mask[~mask] = inner_mask
    out = {}
    for k, r in enumerate(requests):
        if mask[k]:
            out[r.name] = hits[k]
        else:
            out[r.name] = r.origin
            warnings.append(f"{what} point {r.name}: the ray missed the mesh; placed at its "
                            "anchor (move it by hand with Edit Avatar Points)")
    return out


def _spine_point_at_height(joints: Mapping[str, Array], topo: Topology, z: float) -> Array:
    """The point (3,) of the spine polyline (spine root .. skull base) at height ``z``."""
    names = ["pelvis", "spine_root", *(vertebra_joint_name(k) for k in range(1, topo.vertebrae)),
             "skull_base"]
    pts = np.array([joints[n] for n in names])
    zs = pts[:, 2]
    order = np.argsort(zs, kind="stable")
    zs, pts = zs[order], pts[order]
    return np.array([np.interp(z, zs, pts[:, k]) for k in range(3)])


def _half_width(origin: Array, lateral: Array, rays: _Rays) -> float | None:
    hits, mask = rays(np.array([origin, origin]), np.array([lateral, -lateral]))
    if not np.all(mask):
        return None
    return float(0.5 * np.sum(np.linalg.norm(hits - origin, axis=-1)))


# Torso points: (height as a fraction from the hips to the shoulders, lateral offset as a
# fraction of the half-width toward the character's left (+) or right (-), front or back).
_TORSO_ANCHORS: Mapping[str, tuple[float, float, bool]] = {
    "clavicle_front_r": (0.93, -0.5, True), "sternum": (0.78, 0.0, True),
    "clavicle_front_l": (0.93, 0.5, True),
    "belly_upper_r": (0.55, -0.6, True), "belly_upper_l": (0.55, 0.6, True),
    "belly_lower_r": (0.15, -0.6, True), "belly_lower_l": (0.15, 0.6, True),
    "belly_centre_upper_r": (0.55 - 0.4 / 3, -0.2, True),
    "belly_centre_upper_l": (0.55 - 0.4 / 3, 0.2, True),
    "belly_centre_lower_r": (0.55 - 0.8 / 3, -0.2, True),
    "belly_centre_lower_l": (0.55 - 0.8 / 3, 0.2, True),
    "back_upper_r": (0.82, -0.45, False), "back_upper_l": (0.82, 0.45, False),
    "back_lower": (0.25, 0.0, False),
}
assert set(_TORSO_ANCHORS) == set(TORSO.point_names)
assert set(BELLY_CENTRE) <= set(_TORSO_ANCHORS)


def _torso(body: _Body, skeleton: Skeleton, rays: _Rays) -> CrudeMesh:
    j, topo = body.joints, body.topology
    hips_z = j["pelvis"][2]
    shoulders = 0.5 * (j["shoulder_l"] + j["shoulder_r"])
    shoulder_half = 0.5 * float(np.linalg.norm(j["shoulder_l"] - j["shoulder_r"]))
    requests = []
    for name, (f, lateral, front) in _TORSO_ANCHORS.items():
        z = hips_z + f * (shoulders[2] - hips_z)
        spine = _spine_point_at_height(j, topo, z)
        # Pull the anchor to the body's mid-plane (a spine drawn off-centre must not push it out).
        spine = spine - np.dot(spine - j["pelvis"], body.left) * body.left
        if f > 0.7:
            # Near the shoulders a sideways ray would run into the arm: use the shoulder span.
            half = shoulder_half
        else:
            measured = _half_width(spine, body.left, rays)
            half = measured if measured is not None else 0.6 * shoulder_half
        origin = spine + lateral * half * body.left
        direction = body.forward if front else -body.forward
        requests.append(_PointRay(name, origin, direction, 1.0))
    world = _cast_points(requests, rays, body.warnings, "torso")
    inside = _spine_point_at_height(j, topo, hips_z + 0.5 * (shoulders[2] - hips_z))
    inside = inside + 0.5 * (world["sternum"] - inside) * 0.5
    return crude_mesh_from_world(skeleton, "torso", world, ("pelvis", *topo.spine_bone_names),
                                 inside)


def _head(body: _Body, skeleton: Skeleton, rays: _Rays,
          warnings: list[str]) -> tuple[CrudeMesh, Sphere | None]:
    j = body.joints
    base, top = j["skull_base"], j["head_top"]
    hh = float(np.linalg.norm(top - base))
    fwd, left = body.forward, body.left
    # A profile of the face and neck seen from the front, from well below the skull base to
    # above it: depth = how far in front of the head axis the surface is at each height.
    heights = np.linspace(-1.0, 0.6, 33)
    axis_points = base + heights[:, None] * hh * UP
    reach = 4.0 * hh
    hits, mask = rays(axis_points + reach * fwd, np.broadcast_to(-fwd, axis_points.shape))
    depth = np.where(mask, np.einsum("ij,j->i", hits - axis_points, fwd), np.nan)
    valid = np.isfinite(depth) & (depth > 0)
    if valid.sum() < 8:
        raise ValueError("the face profile could not be measured: fewer than 8 of 33 rays "
                         "toward the head axis met the face; expected the head bone inside the "
                         "head and the face toward the character's front")
    d = np.where(valid, depth, 0.0)
    upper = heights >= -0.3
    nose = int(np.argmax(np.where(upper, d, -np.inf)))
    below = d[:nose]
    throat = float(np.min(below)) if len(below) else float(np.min(d))
    threshold = throat + 0.5 * (d[nose] - throat)
    chin = nose
    for k in range(nose, -1, -1):
        if d[k] >= threshold:
            chin = k
        else:
            break
    step = heights[1] - heights[0]
    chin_h = heights[chin] + 0.5 * step
    nose_h = heights[nose]
    lip_h = chin_h + 0.65 * (nose_h - chin_h)
    ear_h = nose_h + 0.1
    jaw_h = chin_h + 0.35 * (ear_h - chin_h)
    ear_back = -0.15 * hh * fwd  # ears sit a little behind the head axis

    def at(h: float) -> Array:
        return base + h * hh * UP

    requests = [
        _PointRay("chin", at(chin_h), fwd, reach),
        _PointRay("upper_lip", at(lip_h), fwd, reach),
        _PointRay("ear_l", at(ear_h) + ear_back, left, reach),
        _PointRay("ear_r", at(ear_h) + ear_back, -left, reach),
        _PointRay("jaw_l", at(jaw_h), _unit(left + 0.8 * fwd), reach),
        _PointRay("jaw_r", at(jaw_h), _unit(-left + 0.8 * fwd), reach),
    ]
    world = _cast_points(requests, rays, warnings, "jaw")
    jaw = crude_mesh_from_world(skeleton, "jaw", world, ("head",), base + 0.3 * hh * UP)
    # Back of the skull: a fan of rays from the middle of the head over its back half.
    centre = base + 0.5 * hh * UP
    n = 60
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    fib = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], -1)
    local = fib[:, 0:1] * left + fib[:, 1:2] * (-fwd) + fib[:, 2:3] * UP
    keep = (np.einsum("ij,j->i", local, fwd) < 0.2) & (local[:, 2] > 0.0)
    fan = local[keep]
    hits, mask = rays(centre + 4.0 * hh * fan, -fan)
    sphere = None
    try:
        fit = fit_sphere(hits[mask], what="back of the skull ray hits", min_points=12)
        frame = skeleton.frame("head")
        c = transforms.transform_points(transforms.rigid_inverse(frame), fit.center)
        sphere = Sphere("skull", "head", c, fit.radius)
    except FitError as exc:
        warnings.append(f"skull sphere: {exc}")
    return jaw, sphere


def _palm(body: _Body, skeleton: Skeleton, side: str, rays: _Rays) -> CrudeMesh:
    j = body.joints
    w = j[side_name("wrist", side)]
    index = j[finger_joint_name("index", "base", side)]
    middle = j[finger_joint_name("middle", "base", side)]
    pinky = j[finger_joint_name("pinky", "base", side)]
    palm = body.palm_normals[side]
    across = index - pinky  # toward the thumb side
    anchors = {
        "centre": w + 0.55 * (middle - w),
        "heel": w + 0.15 * (middle - w),
        "thenar": w + 0.35 * (index - w) + 0.1 * across,
        "index_knuckle": w + 0.9 * (index - w),
        "pinky_knuckle": w + 0.9 * (pinky - w),
        "hypothenar": w + 0.35 * (pinky - w) - 0.1 * across,
    }
    reach = 0.6 * float(np.linalg.norm(middle - w))
    requests = [_PointRay(n, o, palm, reach) for n, o in anchors.items()]
    world = _cast_points(requests, rays, body.warnings, f"palm_{side}")
    layout = palm_layout(side)
    inside = np.mean([world[p] for p in layout.point_names], axis=0) - 0.05 * palm
    return crude_mesh_from_world(skeleton, layout.name, world, (side_name("hand", side),), inside)


def _sole(body: _Body, skeleton: Skeleton, side: str, rays: _Rays) -> CrudeMesh:
    """Sole points: rays up from below the floor onto the underside of the foot, at the heel
    and the ball (inner and outer edges, from the foot's width there) and under the toes."""
    j = body.joints
    ankle, toe = j[side_name("ankle", side)], j[side_name("toe", side)]
    along = toe - ankle
    along = _unit(along - np.dot(along, UP) * UP)
    outward = np.cross(UP, along)  # the character's left for a foot pointing forward
    if side == "r":
        outward = -outward
    length = float(np.dot(toe - ankle, along))
    heel = ankle - 0.15 * length * along
    heel[2] = 0.4 * ankle[2]
    ball = toe.copy()
    widths = {}
    for label, origin in (("heel", heel), ("ball", ball)):
        hits, mask = rays(np.array([origin, origin]), np.array([outward, -outward]))
        out = float(np.linalg.norm(hits[0] - origin)) if mask[0] else 0.2 * length
        inn = float(np.linalg.norm(hits[1] - origin)) if mask[1] else 0.2 * length
        widths[label] = (out, inn)
    # Under the toes: the furthest of a few anchors ahead of the ball that still has toe above.
    ahead = np.array([ball + f * length * along for f in (0.45, 0.35, 0.25, 0.15)])
    ahead[:, 2] = ball[2]
    up_hits, up_ok = rays(ahead - (max(float(ball[2]), 0.0) + 0.3) * UP,
                          np.broadcast_to(UP, ahead.shape))
    under = up_ok & (up_hits[:, 2] < ball[2] + 0.005)
    down = -UP

    anchors = {
        "heel_inner": heel - 0.35 * widths["heel"][1] * outward,
        "heel_outer": heel + 0.5 * widths["heel"][0] * outward,
        "ball_inner": ball - 0.6 * widths["ball"][1] * outward,
        "ball_outer": ball + 0.6 * widths["ball"][0] * outward,
    }
    if not np.any(under):
        anchors["toe"] = ball + 0.1 * length * along
    # From below the floor (or below the foot, for an avatar standing lower than the floor).
    requests = [_PointRay(n, p, down, max(float(p[2]), 0.0) + 0.3) for n, p in anchors.items()]
    world = _cast_points(requests, rays, body.warnings, f"sole_{side}")
    if np.any(under):
        world["toe"] = up_hits[int(np.argmax(under))]
    layout = sole_layout(side)
    inside = np.mean([world[p] for p in layout.point_names], axis=0) + 0.05 * UP
    return crude_mesh_from_world(skeleton, layout.name, world, (side_name("foot", side),), inside)
