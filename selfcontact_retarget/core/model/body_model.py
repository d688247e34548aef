"""BodyModel: a skeleton in its rest pose, its surface elements and its flex axes.

The same class describes the performer (calibrated from self-touch) and each avatar (calibrated
from its rig and skinned mesh). Surface elements are stored in the frame of the bone that carries
them, so they follow the skeleton when it moves:

- capsules around limb bones and finger segments (radius at the head and at the tail joint);
- spheres (the back of the skull);
- crude meshes (torso, jaw, palms, soles): named points, each in its closest bone's frame, and
  triangles over them whose outward side is given by their winding (counter-clockwise seen from
  outside);
- the floor, z = 0, which every body has and which needs no data.

The flex axis of a hinge bone is the +X column of its rest frame (see ``conventions``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import ORTHONORMAL_TOLERANCE
from ..geometry import transforms
from .humanoid import SIDES, Topology, side_name

Array = NDArray[np.float64]


# ------------------------------------------------------------------------------- crude meshes


@dataclass(frozen=True)
class MeshLayout:
    """The fixed topology of one crude mesh: its point names and triangles (indices into them)."""

    name: str
    point_names: tuple[str, ...]
    triangles: tuple[tuple[int, int, int], ...]

    def index(self, point: str) -> int:
        return self.point_names.index(point)


def _layout(name: str, points: tuple[str, ...],
            triangles: list[tuple[str, str, str]]) -> MeshLayout:
    indexed = tuple((points.index(a), points.index(b), points.index(c)) for a, b, c in triangles)
    return MeshLayout(name, points, indexed)


# Torso: 7 front points, 4 belly-centre points, 3 back points. "_r" is the character's right
# (-X in the rest pose). Triangles wind counter-clockwise seen from outside the body.
BELLY_CORNERS = ("belly_upper_r", "belly_upper_l", "belly_lower_r", "belly_lower_l")
BELLY_CENTRE = ("belly_centre_upper_r", "belly_centre_upper_l", "belly_centre_lower_r",
                "belly_centre_lower_l")
TORSO = _layout(
    "torso",
    ("clavicle_front_r", "sternum", "clavicle_front_l", *BELLY_CORNERS,
     *BELLY_CENTRE, "back_upper_r", "back_upper_l", "back_lower"),
    [
        # chest (seen from the front, -Y: the character's right is on the viewer's left)
        ("clavicle_front_r", "belly_upper_r", "sternum"),
        ("sternum", "belly_upper_l", "clavicle_front_l"),
        ("sternum", "belly_upper_r", "belly_upper_l"),
        # belly: outer ring of corners around the 2 x 2 centre points
        ("belly_upper_r", "belly_centre_upper_r", "belly_centre_upper_l"),
        ("belly_upper_r", "belly_centre_upper_l", "belly_upper_l"),
        ("belly_upper_l", "belly_centre_upper_l", "belly_centre_lower_l"),
        ("belly_upper_l", "belly_centre_lower_l", "belly_lower_l"),
        ("belly_lower_l", "belly_centre_lower_l", "belly_centre_lower_r"),
        ("belly_lower_l", "belly_centre_lower_r", "belly_lower_r"),
        ("belly_lower_r", "belly_centre_lower_r", "belly_centre_upper_r"),
        ("belly_lower_r", "belly_centre_upper_r", "belly_upper_r"),
        ("belly_centre_upper_r", "belly_centre_lower_r", "belly_centre_lower_l"),
        ("belly_centre_upper_r", "belly_centre_lower_l", "belly_centre_upper_l"),
        # back (seen from behind, +Y)
        ("back_upper_l", "back_lower", "back_upper_r"),
        # flanks, joining front and back
        ("clavicle_front_r", "back_upper_r", "belly_upper_r"),
        ("belly_upper_r", "back_upper_r", "back_lower"),
        ("belly_upper_r", "back_lower", "belly_lower_r"),
        ("clavicle_front_l", "belly_upper_l", "back_upper_l"),
        ("belly_upper_l", "back_lower", "back_upper_l"),
        ("belly_upper_l", "belly_lower_l", "back_lower"),
    ],
)

JAW = _layout(
    "jaw",
    ("ear_r", "jaw_r", "chin", "upper_lip", "jaw_l", "ear_l"),
    [
        ("ear_r", "jaw_r", "upper_lip"),
        ("jaw_r", "chin", "upper_lip"),
        ("upper_lip", "chin", "jaw_l"),
        ("upper_lip", "jaw_l", "ear_l"),
    ],
)


def palm_layout(side: str) -> MeshLayout:
    """The palm of hand ``side``: a fan of five rim points around the palm centre."""
    rim = ("heel", "thenar", "index_knuckle", "pinky_knuckle", "hypothenar")
    points = ("centre", *rim)
    triangles = [("centre", rim[k], rim[(k + 1) % len(rim)]) for k in range(len(rim))]
    return _layout(side_name("palm", side), points, triangles)


def sole_layout(side: str) -> MeshLayout:
    """The sole of foot ``side``: heel, ball and toe points touching the floor."""
    points = ("heel_inner", "heel_outer", "ball_inner", "ball_outer", "toe")
    triangles = [("heel_inner", "heel_outer", "ball_outer"),
                 ("heel_inner", "ball_outer", "ball_inner"),
                 ("ball_inner", "ball_outer", "toe")]
    return _layout(side_name("sole", side), points, triangles)


MESH_LAYOUTS: Mapping[str, MeshLayout] = {
    layout.name: layout
    for layout in (TORSO, JAW, *(palm_layout(s) for s in SIDES), *(sole_layout(s) for s in SIDES))
}
"""Every crude mesh of the canonical body, by name. Palms and soles wind so that the winding's
outward side is the palm's and the sole's contact side; each body's calibration orients its
triangles outward (see :func:`oriented_outward`)."""


def belly_centre_from_corners(corners: ArrayLike) -> Array:
    """The 4 belly-centre points (4, 3) interpolated bilinearly at thirds of the belly quad.

    ``corners`` (4, 3) in :data:`BELLY_CORNERS` order (upper r, upper l, lower r, lower l); the
    result is in :data:`BELLY_CENTRE` order."""
    c = np.asarray(corners, dtype=np.float64)
    upper_r, upper_l, lower_r, lower_l = c

    def at(u: float, v: float) -> Array:
        top = upper_r + u * (upper_l - upper_r)
        bottom = lower_r + u * (lower_l - lower_r)
        return top + v * (bottom - top)

    third = 1.0 / 3.0
    return np.stack([at(third, third), at(2 * third, third), at(third, 2 * third),
                     at(2 * third, 2 * third)])


def oriented_outward(points: ArrayLike, triangles: ArrayLike,
                     inside: ArrayLike) -> NDArray[np.int64]:
    """Triangles (T, 3) rewound so that each normal points away from ``inside`` (3,) or (T, 3).

    ``points`` (P, 3) are world positions; a triangle whose normal points toward ``inside`` gets
    its last two vertices swapped."""
    p = np.asarray(points, dtype=np.float64)
    t = np.array(triangles, dtype=np.int64)
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    normal = np.cross(b - a, c - a)
    centroid = (a + b + c) / 3.0
    flip = np.sum(normal * (centroid - np.asarray(inside, dtype=np.float64)), axis=-1) < 0
    t[flip] = t[flip][:, [0, 2, 1]]
    return t


# ----------------------------------------------------------------------------- the elements


@dataclass(frozen=True)
class Capsule:
    """A capsule along a bone, from its head (``radius_head``) to its tail (``radius_tail``),
    the radius interpolated linearly in between. Named after its bone."""

    bone: str
    radius_head: float
    radius_tail: float

    @property
    def name(self) -> str:
        return self.bone


@dataclass(frozen=True, eq=False)
class Sphere:
    """A sphere carried by ``bone``: ``center`` (3,) in that bone's frame."""

    name: str
    bone: str
    center: Array
    radius: float


@dataclass(frozen=True, eq=False)
class MeshPoint:
    """One crude-mesh vertex: ``position`` (3,) in the frame of its closest bone ``bone``."""

    name: str
    bone: str
    position: Array


@dataclass(frozen=True, eq=False)
class CrudeMesh:
    """A crude mesh: the points of its layout, in layout order, and its triangles (T, 3)."""

    name: str
    points: tuple[MeshPoint, ...]
    triangles: NDArray[np.int64]

    def point(self, name: str) -> MeshPoint:
        for p in self.points:
            if p.name == name:
                return p
        raise KeyError(f"crude mesh '{self.name}' has no point '{name}'")


@dataclass(frozen=True)
class MissingPart:
    """A joint or element that calibration could not measure, and why; never invented."""

    name: str
    reason: str


# ------------------------------------------------------------------------------ the skeleton


@dataclass(frozen=True, eq=False)
class Skeleton:
    """The canonical skeleton in its rest pose: world frames (B, 4, 4) and lengths (B,), in the
    order of ``topology.bones``."""

    topology: Topology
    rest_frames: Array
    lengths: Array

    def __post_init__(self) -> None:
        n = len(self.topology.bones)
        frames = np.asarray(self.rest_frames, dtype=np.float64)
        lengths = np.asarray(self.lengths, dtype=np.float64)
        if frames.shape != (n, 4, 4) or lengths.shape != (n,):
            raise ValueError(f"a skeleton of {n} bones needs rest frames ({n}, 4, 4) and lengths "
                             f"({n},), got {frames.shape} and {lengths.shape}")
        if not (np.all(np.isfinite(frames)) and np.all(np.isfinite(lengths))):
            raise ValueError("skeleton rest frames and lengths must be finite")
        bad = ~transforms.is_rotation(frames[:, :3, :3], ORTHONORMAL_TOLERANCE)
        if np.any(bad):
            names = [self.topology.bones[i].name for i in np.flatnonzero(bad)]
            raise ValueError(f"rest frames of {names} are not proper rotations")
        if np.any(lengths <= 0):
            names = [self.topology.bones[i].name for i in np.flatnonzero(lengths <= 0)]
            raise ValueError(f"bones {names} have non-positive length")
        object.__setattr__(self, "rest_frames", frames)
        object.__setattr__(self, "lengths", lengths)

    @classmethod
    def from_joints(cls, topology: Topology, joints: Mapping[str, ArrayLike],
                    x_axes: Mapping[str, ArrayLike]) -> Skeleton:
        """Rest skeleton from world joint positions (3,) and each bone's +X hint (3,).

        Every bone runs from its head joint to its tail joint; ``x_axes`` needs an entry per bone
        (it is made orthogonal to the bone)."""
        missing = [j for j in topology.joint_names if j not in joints]
        if missing:
            raise ValueError(f"joint positions missing for {missing}")
        no_axis = [b.name for b in topology.bones if b.name not in x_axes]
        if no_axis:
            raise ValueError(f"x axes missing for bones {no_axis}")
        heads = np.array([joints[b.head] for b in topology.bones], dtype=np.float64)
        tails = np.array([joints[b.tail] for b in topology.bones], dtype=np.float64)
        hints = np.array([x_axes[b.name] for b in topology.bones], dtype=np.float64)
        rotations = transforms.rotation_from_axes_zx(tails - heads, hints)
        return cls(topology, transforms.rigid_from_rotation_translation(rotations, heads),
                   np.linalg.norm(tails - heads, axis=-1))

    def frame(self, bone: str) -> Array:
        """Rest frame (4, 4) of ``bone``."""
        return self.rest_frames[self.topology.bone_index[bone]]

    def closest_bone(self, point: ArrayLike, candidates: Sequence[str]) -> str:
        """The bone of ``candidates`` whose rest segment (head to tail) passes nearest ``point``
        (3,); the first of equally near ones."""
        if len(candidates) == 1:
            return candidates[0]
        index = [self.topology.bone_index[b] for b in candidates]
        heads = self.rest_frames[index, :3, 3]
        axes = self.rest_frames[index, :3, 2]
        offsets = np.asarray(point, dtype=np.float64) - heads
        t = np.clip(np.sum(offsets * axes, axis=-1), 0.0, self.lengths[index])
        distances = np.linalg.norm(offsets - t[:, None] * axes, axis=-1)
        return candidates[int(np.argmin(distances))]

    def joint_positions(self) -> dict[str, Array]:
        """Rest world position (3,) of every joint."""
        frames, lengths = self.rest_frames, self.lengths
        out: dict[str, Array] = {}
        for joint, (b, is_tail) in self.topology.joint_owner.items():
            out[joint] = frames[b, :3, 3] + (lengths[b] * frames[b, :3, 2] if is_tail else 0.0)
        return out

    @property
    def flex_axes(self) -> dict[str, Array]:
        """World rest flex axis (3,) of every hinge bone: its frame's +X."""
        return {b.name: self.rest_frames[i, :3, 0].copy()
                for i, b in enumerate(self.topology.bones) if b.flexes}


def crude_mesh_from_world(skeleton: Skeleton, name: str, world: Mapping[str, ArrayLike],
                          bones: Sequence[str], inside: ArrayLike) -> CrudeMesh:
    """The crude mesh ``name`` (its layout in :data:`MESH_LAYOUTS`) from the rest world positions
    (3,) of its points: each point kept in the rest frame of its closest bone among ``bones``
    (:meth:`Skeleton.closest_bone`), the triangles wound outward from ``inside`` (3,) or (T, 3)
    (:func:`oriented_outward`)."""
    layout = MESH_LAYOUTS[name]
    positions = np.array([world[p] for p in layout.point_names], dtype=np.float64)
    points = []
    for p, position in zip(layout.point_names, positions, strict=True):
        bone = skeleton.closest_bone(position, bones)
        local = transforms.transform_points(transforms.rigid_inverse(skeleton.frame(bone)),
                                            position)
        points.append(MeshPoint(p, bone, local))
    return CrudeMesh(name, tuple(points), oriented_outward(positions, layout.triangles, inside))


# ------------------------------------------------------------------------------- the model


@dataclass(frozen=True, eq=False)
class BodyModel:
    """A skeleton plus its surface elements; ``missing`` lists what calibration could not
    measure (the solver holds those parts instead of inventing them)."""

    skeleton: Skeleton
    capsules: tuple[Capsule, ...] = ()
    spheres: tuple[Sphere, ...] = ()
    meshes: tuple[CrudeMesh, ...] = ()
    missing: tuple[MissingPart, ...] = field(default=())

    def __post_init__(self) -> None:
        for capsule in self.capsules:
            self._check_bone(capsule.bone, f"capsule '{capsule.name}'")
            for label, r in (("radius_head", capsule.radius_head),
                             ("radius_tail", capsule.radius_tail)):
                if not (np.isfinite(r) and r > 0):
                    raise ValueError(f"capsule '{capsule.name}' {label} must be a positive "
                                     f"finite number of metres, got {r}")
        for sphere in self.spheres:
            self._check_bone(sphere.bone, f"sphere '{sphere.name}'")
            if not (np.isfinite(sphere.radius) and sphere.radius > 0):
                raise ValueError(f"sphere '{sphere.name}' radius must be positive, got "
                                 f"{sphere.radius}")
        for mesh in self.meshes:
            for p in mesh.points:
                self._check_bone(p.bone, f"crude mesh '{mesh.name}' point '{p.name}'")
            t = np.asarray(mesh.triangles)
            if t.ndim != 2 or t.shape[1] != 3 or t.size == 0:
                raise ValueError(f"crude mesh '{mesh.name}' triangles must be (T, 3), got "
                                 f"{t.shape}")
            if t.min() < 0 or t.max() >= len(mesh.points):
                raise ValueError(f"crude mesh '{mesh.name}' triangles index points outside "
                                 f"0..{len(mesh.points) - 1}")
        names = list(self.element_names())
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"surface element names must be unique, repeated: {dupes}")

    def _check_bone(self, bone: str, what: str) -> None:
        if bone not in self.topology.bone_index:
            raise ValueError(f"{what} is attached to '{bone}', which is not a bone of "
                             f"{self.topology.describe()}")

    @property
    def topology(self) -> Topology:
        return self.skeleton.topology

    @property
    def flex_axes(self) -> dict[str, Array]:
        return self.skeleton.flex_axes

    def capsule(self, name: str) -> Capsule:
        return _find(self.capsules, name, "capsule")

    def sphere(self, name: str) -> Sphere:
        return _find(self.spheres, name, "sphere")

    def mesh(self, name: str) -> CrudeMesh:
        return _find(self.meshes, name, "crude mesh")

    def element_names(self) -> tuple[str, ...]:
        """Names of every stored surface element (the floor is implicit)."""
        return (*(c.name for c in self.capsules), *(s.name for s in self.spheres),
                *(m.name for m in self.meshes))


class _Named(Protocol):
    @property
    def name(self) -> str: ...


E = TypeVar("E", bound=_Named)


def _find(items: tuple[E, ...], name: str, what: str) -> E:
    for item in items:
        if item.name == name:
            return item
    raise KeyError(f"the body model has no {what} '{name}'")
