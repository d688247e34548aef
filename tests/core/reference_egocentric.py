"""A readable, scalar reference of the egocentric maths (Appendix C), the oracle for the
vectorised ``core.egocentric`` and ``core.surface``.

One target, one element, one bone at a time, straight from the text of DESIGN.md section 6.2:
no shared code with the vectorised implementation beyond the body model, the pose and the
target table (which are data). Slow on purpose; used by tests and the benchmark only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selfcontact_retarget.core.conventions import DISTANCE_EPSILON
from selfcontact_retarget.core.model.body_model import BodyModel
from selfcontact_retarget.core.model.humanoid import BoneKind, Topology
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.surface import FACE_BEHIND_DEPTH

EPS = DISTANCE_EPSILON
TAU_EPS = 1e-6


@dataclass
class Element:
    name: str
    kind: str  # capsule, sphere, triangle, floor
    bone: str | None
    data: dict


def elements_of(body: BodyModel) -> list[Element]:
    """Every element, in the order capsules, spheres, triangles, floor."""
    out = [Element(c.name, "capsule", c.bone, {"r0": c.radius_head, "r1": c.radius_tail})
           for c in body.capsules]
    out += [Element(s.name, "sphere", s.bone, {"center": s.center, "radius": s.radius})
            for s in body.spheres]
    for mesh in body.meshes:
        for k, tri in enumerate(mesh.triangles):
            pts = [mesh.points[int(i)] for i in tri]
            bones = [p.bone for p in pts]
            # the bone most vertices ride on (the first of them on a tie)
            owner = max(bones, key=lambda b, bones=bones: (bones.count(b), -bones.index(b)))
            out.append(Element(f"{mesh.name}[{k}]", "triangle", owner,
                               {"points": [(p.bone, p.position) for p in pts]}))
    out.append(Element("floor", "floor", None, {}))
    return out


def frame_of(pose: BodyPose, bone: str) -> tuple[np.ndarray, np.ndarray, float]:
    i = pose.topology.bone_index[bone]
    return pose.frames[i, :3, :3], pose.frames[i, :3, 3], float(pose.lengths[i])


def joint(pose: BodyPose, name: str) -> np.ndarray:
    return pose.joint(name)


def dot(a, b) -> float:
    return float(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def norm(a) -> float:
    return math.sqrt(dot(a, a))


def closest_on_segment(p, a, b):
    ab = b - a
    t = dot(p - a, ab) / dot(ab, ab)
    t = min(1.0, max(0.0, t))
    return a + t * ab, t


def closest(element: Element, pose: BodyPose, p: np.ndarray):
    """(x, parameters (4,), normal (3,)) of point p on one element."""
    if element.kind == "floor":
        x = np.array([p[0], p[1], 0.0])
        return x, np.array([p[0], p[1], 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    rot, origin, length = frame_of(pose, element.bone)
    if element.kind == "sphere":
        c = rot @ element.data["center"] + origin
        d = p - c
        u = d / norm(d) if norm(d) > 1e-12 else rot[:, 2]
        return c + element.data["radius"] * u, np.append(rot.T @ u, 0.0), u
    if element.kind == "capsule":
        axis = rot[:, 2]
        a, b = origin, origin + length * axis
        on_axis, t = closest_on_segment(p, a, b)
        r = element.data["r0"] + t * (element.data["r1"] - element.data["r0"])
        off = norm(p - on_axis)
        # on the axis itself (a target at the tip of its own finger): the bone's +Y, by rule
        u = (p - on_axis) / off if off > 1e-12 else rot[:, 1]
        return on_axis + r * u, np.concatenate([[t], rot.T @ u]), axis
    # triangle: inside the prism -> plane projection, else the nearest of the three edges
    verts = []
    for bone, local in element.data["points"]:
        r_b, o_b, _ = frame_of(pose, bone)
        verts.append(r_b @ local + o_b)
    a, b, c = verts
    n = np.cross(b - a, c - a)
    n = n / norm(n)
    proj = p - dot(p - a, n) * n
    # barycentric of the projection
    v0, v1, v2 = b - a, c - a, proj - a
    d00, d01, d11 = dot(v0, v0), dot(v0, v1), dot(v1, v1)
    d20, d21 = dot(v2, v0), dot(v2, v1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    u = 1.0 - v - w
    if u >= 0 and v >= 0 and w >= 0:
        return proj, np.array([u, v, w, 0.0]), n
    best = None
    for (i, j) in ((0, 1), (0, 2), (1, 2)):
        x, t = closest_on_segment(p, verts[i], verts[j])
        bary = [0.0, 0.0, 0.0]
        bary[i] = 1.0 - t
        bary[j] = t
        dist = norm(p - x)
        if best is None or dist < best[0]:
            best = (dist, x, bary)
    return best[1], np.array([*best[2], 0.0]), n


def point_from_parameters(element: Element, pose: BodyPose, q: np.ndarray) -> np.ndarray:
    if element.kind == "floor":
        return np.array([q[0], q[1], 0.0])
    rot, origin, length = frame_of(pose, element.bone)
    if element.kind == "sphere":
        c = rot @ element.data["center"] + origin
        return c + element.data["radius"] * (rot @ q[:3])
    if element.kind == "capsule":
        t = q[0]
        r = element.data["r0"] + t * (element.data["r1"] - element.data["r0"])
        return origin + t * length * rot[:, 2] + r * (rot @ q[1:])
    x = np.zeros(3)
    for k, (bone, local) in enumerate(element.data["points"]):
        r_b, o_b, _ = frame_of(pose, bone)
        x = x + q[k] * (r_b @ local + o_b)
    return x


def raw_weight(element: Element, v: np.ndarray, normal: np.ndarray) -> float:
    length = norm(v)
    if element.kind == "floor":
        h = max(v[2], EPS)
        return 1.0 / (h * h)
    inv = 1.0 / max(length, EPS) ** 2
    if element.kind == "sphere" or length < EPS:  # touching: the angle is meaningless
        return inv
    cos = dot(v, normal) / length if length > 0 else 1.0
    if element.kind == "capsule":
        return math.sqrt(max(0.0, 1.0 - cos * cos)) * inv if length > 0 else inv
    if cos >= 0.0:
        return cos * inv
    # a little behind the face still touches it, fading out FACE_BEHIND_DEPTH behind
    return -cos * max(0.0, 1.0 - length / FACE_BEHIND_DEPTH) * inv


# ------------------------------------------------------------------------- the chain tree


def limb(topology: Topology, bone: str) -> str | None:
    b = topology.bone(bone)
    if b.kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.HAND, BoneKind.METACARPAL,
                  BoneKind.PHALANX):
        return "arm_" + b.side
    if b.kind in (BoneKind.THIGH, BoneKind.SHIN, BoneKind.FOOT):
        return "leg_" + b.side
    return None


def tree_edges(topology: Topology) -> list[tuple[str, str]]:
    """Bones without the trunk's, plus the shortcut bones."""
    edges = [(b.head, b.tail) for b in topology.bones
             if b.kind not in (BoneKind.PELVIS, BoneKind.SPINE)]
    return edges + [(s.head, s.tail) for s in topology.shortcut_bones]


def path_edges(topology: Topology, start: str, end: str) -> list[tuple[str, str]]:
    """Depth-first search over the tree; the edges from start to end."""
    edges = tree_edges(topology)

    def search(node: str, came: str | None) -> list[tuple[str, str]] | None:
        if node == end:
            return []
        for a, b in edges:
            other = b if a == node else a if b == node else None
            if other is None or other == came:
                continue
            rest = search(other, node)
            if rest is not None:
                return [(a, b), *rest]
        return None

    found = search(start, None)
    assert found is not None, (start, end)
    return found


def element_root(topology: Topology, element: Element) -> str:
    b = topology.bone(element.bone)
    return "pelvis" if b.kind in (BoneKind.PELVIS, BoneKind.SPINE) else b.head


def tau(topology: Topology, pose: BodyPose, element: Element, vhat, x, p, target_bone: str,
        support: str) -> float:
    root = support if element.kind == "floor" else element_root(topology, element)
    e = topology.bone(target_bone).head
    total = 0.0
    for a, b in path_edges(topology, root, e):
        total += abs(dot(vhat, joint(pose, b) - joint(pose, a)))
    total += abs(dot(vhat, x - joint(pose, root)))
    total += abs(dot(vhat, p - joint(pose, e)))
    return total


def target_position(pose: BodyPose, target) -> np.ndarray:
    rot, origin, length = frame_of(pose, target.bone)
    return origin + length * (target.along * rot[:, 2] + target.across * rot[:, 0])


# ------------------------------------------------------------------------ encode, decode


@dataclass
class Pair:
    element: Element
    params: np.ndarray
    v: np.ndarray
    raw: float
    lam: float = 0.0
    lam_g: float = 0.0
    tau: float = 0.0


def encode_target(body: BodyModel, pose: BodyPose, target, names: list[str]):
    """Pairs for one target over the elements called ``names`` and its supporting ankle."""
    topology = body.topology
    p = target_position(pose, target)
    support = "ankle_l" if joint(pose, "ankle_l")[2] <= joint(pose, "ankle_r")[2] else "ankle_r"
    by_name = {e.name: e for e in elements_of(body)}
    pairs = []
    for name in names:
        element = by_name[name]
        x, params, normal = closest(element, pose, p)
        v = p - x
        own = element.bone is not None and limb(topology, element.bone) == target.limb
        raw = 0.0 if own else raw_weight(element, v, normal)
        pairs.append(Pair(element, params, v, raw))
    total = sum(q.raw for q in pairs)
    body_total = sum(q.raw for q in pairs if q.element.kind != "floor")
    for q in pairs:
        q.lam_g = q.raw / total
        q.lam = 0.0 if q.element.kind == "floor" or body_total == 0 else q.raw / body_total
        if q.raw > 0:
            vhat = np.array([0.0, 0.0, 1.0]) if q.element.kind == "floor" else q.v / norm(q.v)
            x = p - q.v
            q.tau = tau(topology, pose, q.element, vhat, x, p, target.bone, support)
    return p, support, pairs


def decode_target(body: BodyModel, pose: BodyPose, target, p_source, support, pairs):
    topology = body.topology
    by_name = {e.name: e for e in elements_of(body)}
    p_raw = target_position(pose, target)
    horizontal = np.zeros(2)
    vertical = 0.0
    seen = False
    for q in pairs:
        if q.raw == 0:
            continue
        element = by_name[q.element.name]
        x = point_from_parameters(element, pose, q.params)
        vhat = np.array([0.0, 0.0, 1.0]) if element.kind == "floor" else q.v / norm(q.v)
        tau_dst = tau(topology, pose, element, vhat, x, p_raw, target.bone, support)
        ratio = tau_dst / q.tau if q.tau > TAU_EPS else 1.0
        if element.kind == "floor":
            vertical += q.lam_g * p_source[2] * ratio
            continue
        point = x + q.v * ratio
        horizontal += q.lam * point[:2]
        vertical += q.lam_g * point[2]
        seen = seen or q.lam > 0
    if not seen:
        horizontal = p_raw[:2]
    return np.array([horizontal[0], horizontal[1], vertical])
