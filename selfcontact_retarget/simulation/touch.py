"""Skin points to touch and the body parts that touch them.

A :class:`Target` names a point on the true body's surface that moves with it (a point rigid on
one bone, a crude-mesh vertex, a point inside a crude-mesh triangle) and answers, for posed world
frames, where it is and which way its surface faces. A :class:`Toucher` is what is put on a
target: a fingertip marker (the very end of the fingertip) or the palm's centre; it knows where
that point is in its hand's frame and which hand axis must point into the skin.
:func:`place_toucher` solves the hand frame and arm IK so the toucher lands on a target, at an
optional stand-off along the surface normal (how the approach and release are made).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from ..core.model.body_model import BodyModel
from ..core.model.humanoid import finger_bone_name
from .kinematics import PoseBuilder, hand_rotation_aligning

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BonePoint:
    """A point rigid on ``bone``: ``point`` and outward ``normal`` in the bone's frame."""

    bone: str
    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    element: str
    label: str

    def world(self, body: BodyModel, frames: Array) -> tuple[Array, Array]:
        f = frames[:, body.topology.bone_index[self.bone]]
        q = tf.transform_points(f, np.array(self.point))
        n = tf.rotate_vectors(f[:, :3, :3], np.array(self.normal))
        return q, tf.normalized(n)


@dataclass(frozen=True)
class MeshTarget:
    """A point of crude mesh ``mesh``: the vertex ``points[0]`` when one name is given, else
    the barycentric combination ``weights`` of the named vertices (one triangle)."""

    mesh: str
    points: tuple[str, ...]
    weights: tuple[float, ...] = (1.0,)
    label: str = ""

    @property
    def element(self) -> str:
        return self.mesh

    def world(self, body: BodyModel, frames: Array) -> tuple[Array, Array]:
        mesh = body.mesh(self.mesh)
        index = body.topology.bone_index
        verts = np.stack([tf.transform_points(frames[:, index[p.bone]], p.position)
                          for p in mesh.points], axis=1)  # (F, P, 3)
        names = [p.name for p in mesh.points]
        ids = [names.index(p) for p in self.points]
        q = np.einsum("k,fki->fi", np.array(self.weights), verts[:, ids])
        tri = np.asarray(mesh.triangles)
        a, b, c = verts[:, tri[:, 0]], verts[:, tri[:, 1]], verts[:, tri[:, 2]]
        normals = tf.normalized(np.cross(b - a, c - a))  # (F, T, 3), outward by winding
        if len(ids) == 1:
            touching = np.any(tri == ids[0], axis=1)
        else:
            touching = np.all(np.isin(tri, ids), axis=1)
            if not np.any(touching):
                raise ValueError(f"mesh target {self.points} is not a triangle of '{self.mesh}'")
        return q, tf.normalized(np.sum(normals[:, touching], axis=1))


Target = BonePoint | MeshTarget


@dataclass(frozen=True)
class Toucher:
    """A fingertip marker (``finger`` set) or the palm centre (``finger`` None) of hand
    ``side``."""

    side: str
    finger: str | None = None

    @property
    def name(self) -> str:
        return f"{self.finger}_tip_{self.side}" if self.finger else f"palm_{self.side}"

    def in_hand(self, body: BodyModel, frames: Array) -> tuple[Array, Array]:
        """The toucher point (F, 3) and the axis that must point into the skin (F, 3), both in
        the hand's frame, for the finger configuration of ``frames``."""
        index = body.topology.bone_index
        hand = frames[:, index[f"hand_{self.side}"]]
        inverse = tf.rigid_inverse(hand)
        if self.finger is None:
            point = body.mesh(f"palm_{self.side}").point("centre").position
            return (np.broadcast_to(point, (len(frames), 3)),
                    np.broadcast_to([0.0, -1.0, 0.0], (len(frames), 3)))
        world, axis = fingertip_marker(body, frames, self.finger, self.side)
        return tf.transform_points(inverse, world), tf.rotate_vectors(inverse[:, :3, :3], axis)

    def world(self, body: BodyModel, frames: Array) -> Array:
        """World position (F, 3) of the toucher point."""
        if self.finger is None:
            hand = frames[:, body.topology.bone_index[f"hand_{self.side}"]]
            return tf.transform_points(hand, body.mesh(f"palm_{self.side}").point("centre")
                                       .position)
        return fingertip_marker(body, frames, self.finger, self.side)[0]


def fingertip_marker(body: BodyModel, frames: Array, finger: str,
                     side: str) -> tuple[Array, Array]:
    """World position (F, 3) of a fingertip marker, the very end of the fingertip (the tip
    joint plus the finger radius along the last phalanx), and that phalanx's direction."""
    i = body.topology.bone_index[finger_bone_name(finger, "03", side)]
    f = frames[:, i]
    length = body.skeleton.lengths[i]
    radius = body.capsule(finger_bone_name(finger, "03", side)).radius_tail
    axis = f[:, :3, 2]
    return f[:, :3, 3] + (length + radius) * axis, axis


def place_toucher(builder: PoseBuilder, body: BodyModel, toucher: Toucher, target: Target,
                  hand_direction: Array, elbow_pole: Array, standoff: Array | float = 0.0,
                  strict: bool = True) -> None:
    """Put ``toucher`` on ``target`` (``standoff`` (F,) metres out along the surface normal),
    the hand's fingers turned toward ``hand_direction`` (F, 3) as far as pointing into the skin
    allows, the elbow toward ``elbow_pole`` (F, 3). The toucher's own fingers must already be
    set; the target must not move with the toucher's arm."""
    frames = builder.frames()
    q, n = target.world(body, frames)
    local_point, local_axis = toucher.in_hand(body, frames)
    if toucher.finger is None:
        rotation = hand_rotation_aligning(local_axis[0], -n, [0.0, 0.0, 1.0], hand_direction)
    else:
        # A pointing finger fixes where the hand points; its roll about the finger turns the
        # palm down as far as it can (then onward, if the finger points straight down).
        palm_down = np.broadcast_to([0.0, 0.0, -1.0], q.shape) + 0.3 * hand_direction
        rotation = hand_rotation_aligning(local_axis[0], -n, [0.0, -1.0, 0.0], palm_down)
    off = np.asarray(standoff, dtype=np.float64)
    wrist = q + off[..., None] * n - tf.rotate_vectors(rotation, local_point)
    builder.arm_ik(toucher.side, wrist, rotation, elbow_pole, frames, strict)


def capsule_point(body: BodyModel, bone: str, t: float, radial_world_rest: Array,
                  label: str) -> BonePoint:
    """A point on ``bone``'s capsule at axial fraction ``t``, on the side that faces
    ``radial_world_rest`` (3,) in the rest pose."""
    sk = body.skeleton
    frame = sk.frame(bone)
    z = frame[:3, 2]
    radial = np.asarray(radial_world_rest, dtype=np.float64)
    radial = tf.normalized(radial - np.dot(radial, z) * z)
    capsule = body.capsule(bone)
    radius = capsule.radius_head + t * (capsule.radius_tail - capsule.radius_head)
    local_dir = frame[:3, :3].T @ radial
    point = np.array([0.0, 0.0, t * sk.lengths[sk.topology.bone_index[bone]]]) + radius * \
        local_dir
    return BonePoint(bone, tuple(point), tuple(local_dir), bone, label)


def joint_side_point(body: BodyModel, bone: str, offset_world_rest: Array,
                     at_tail: bool, label: str, element: str = "") -> BonePoint:
    """A point at ``offset_world_rest`` (3,) from ``bone``'s head (or tail) joint, rigid on
    ``bone``, facing along the offset: the sides of a joint."""
    sk = body.skeleton
    frame = sk.frame(bone)
    off = frame[:3, :3].T @ np.asarray(offset_world_rest, dtype=np.float64)
    base = np.array([0.0, 0.0, sk.lengths[sk.topology.bone_index[bone]] if at_tail else 0.0])
    return BonePoint(bone, tuple(base + off), tuple(tf.normalized(off)), element, label)


def sphere_point(body: BodyModel, sphere: str, direction_world_rest: Array,
                 label: str) -> BonePoint:
    """A point on a sphere element facing ``direction_world_rest`` (3,) in the rest pose."""
    s = body.sphere(sphere)
    frame = body.skeleton.frame(s.bone)
    local = frame[:3, :3].T @ tf.normalized(np.asarray(direction_world_rest, dtype=np.float64))
    return BonePoint(s.bone, tuple(s.center + s.radius * local), tuple(local), sphere, label)
