"""The avatar's skin as a solid the solver keeps hands and forearms out of (DESIGN section 10).

The solver's own elements (capsules, crude meshes of a dozen points) are a coarse picture of an
avatar's skin: the torso's flat faces cut 5 to 7 cm inside a round waist, so a hand placed on
them sits inside the waist the viewer sees. :class:`SkinSolid` is made once from the avatar
profile's skin: balls inside it (the shrinking-ball fit of ``kernels.skin_solid``, one per
vertex of a grid of ``BALL_CELL``), each carried by its vertex's heaviest bone, grouped by
that bone and by place. At a pose (:meth:`SkinSolid.at`) the union of the balls answers how
deep a point lies inside the body, and which way is out, for a few dozen points a frame: the
hand's own skin samples (a rigid set in the hand's frame), the fingertip targets, and the
forearm's samples once the arm is placed.

A side's hand and forearm are kept out of every region but its own arm, and out of the other
arm only once that arm is placed (:meth:`SkinSolid.groups_for`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..formats.avatar_skin import AvatarSkin
from ..geometry import transforms
from ..kernels import skin_solid as kernels
from ..kernels.arrays import contiguous
from ..model.humanoid import SIDES, Topology
from ..model.skin_regions import ARM_PARTS, REGION_INDEX, arm_regions, regions_mask

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

GROUP_CELL = 0.08
"""Metres: the grid (at rest) that splits one bone's balls into groups, so that a group's
bounding sphere is tight and a point far from it skips its balls."""

BALL_CELL = 0.02
"""Metres: the grid the balls' vertices and the hands' samples are taken on (one vertex per
cell and region): a ball of 3 cm or more between vertices 2 cm apart sags by under 2 mm."""

FOREARM_SAMPLE_CELL = 0.025
"""Metres: the grid the forearms' samples are taken on (a dozen or two a side: they are
tested at every swing tried)."""

LARGEST_BALL = 0.15
"""Metres: the largest ball radius (a flat belly's shrinking ball would grow without end)."""

SMALLEST_BALL = 0.004
"""Metres: balls smaller than this (ears, knuckles, a noisy vertex) are left out."""

SKIN_SINK = 0.002
"""Metres: how deep the hand's and forearm's skin may sink into the body's (skin gives a
little under a touch; a hand kept exactly on the surface would leave air under its palm)."""

PASSES = 4
"""How many times a point (or a hand) is moved out of its deepest ball."""

FARTHEST_HAND_MOVE = 0.3
"""Metres: the most a hand is carried out of the skin in all its passes (a hand decoded on the
torso's crude faces lay 7 cm inside a round waist, and each pass goes out of one ball: at
0.1 m the hands on the hips stayed 4 to 5 cm in)."""

HELD_HAND_MOVE = 0.1
"""Metres: the most the hand of a touching elbow is carried out (further, it takes the elbow
off what it touches: elbow to knee's gap p95 32 to 40 mm at 0.3 m)."""

SWIVEL_TRIES = np.radians([5.0, -5.0, 10.0, -10.0, 15.0, -15.0, 20.0, -20.0, 30.0, -30.0,
                           45.0, -45.0, 60.0, -60.0])
"""The swivels (radians about the shoulder-wrist axis, smallest first) an arm whose forearm
sinks into the body is tried at (:meth:`PosedSolid.forearm_poles`)."""

POLE_REACH = 0.2
"""Metres: the least distance of the swivel's pole from the shoulder-wrist axis, where the
two-bone IK follows its pole wholly (``kernels.ik_limbs.SWIVEL_NEAR`` + 0.1 and more)."""


def vertex_normals(rest: Array, triangles: IntArray) -> Array:
    """Area-weighted unit vertex normals (V, 3) of a mesh wound counter-clockwise seen from
    outside (a vertex of no triangle gets (0, 0, 0))."""
    corners = rest[triangles]
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    out = np.zeros_like(rest)
    for k in range(3):
        np.add.at(out, triangles[:, k], face)
    length = np.linalg.norm(out, axis=1)
    return np.where(length[:, None] > 0, out / np.maximum(length, 1e-300)[:, None], 0.0)


def grid_samples(rest: Array, labels: IntArray, chosen: NDArray[np.bool_],
                 cell: float = BALL_CELL) -> IntArray:
    """The vertices (S,) of ``chosen`` (V,) kept one per (label, grid cell of side ``cell``),
    in vertex order."""
    index = np.flatnonzero(chosen)
    if index.size == 0:
        return index
    keys = np.column_stack([labels[index], np.floor(rest[index] / cell).astype(np.int64)])
    _, first = np.unique(keys, axis=0, return_index=True)
    return index[np.sort(first)]


@dataclass(frozen=True, eq=False)
class SkinSolid:
    """Balls inside the avatar's skin, in rest: ``centres`` (N, 3), ``radii`` (N,), grouped by
    their vertices' heaviest bone and by place (``starts`` (G + 1,) each group's run;
    ``group_regions`` (G,) its body region, ``group_bones`` (G,) the bone that carries it,
    ``group_rest_centre`` (G, 3) and ``group_reach`` (G,) its bounding sphere); per side the
    hand's samples in the hand bone's frame ``hand_local`` (2, S, 3) and the forearm's in
    the forearm's, ``forearm_local`` (2, S', 3) (S and S' padded by repeating a sample), and
    ``sampled`` (2, 2) whether each side's hand and forearm have any."""

    skin: AvatarSkin
    rest_frames: Array
    centres: Array
    radii: Array
    starts: IntArray
    group_regions: IntArray
    group_bones: IntArray
    group_rest_centre: Array
    group_reach: Array
    hand_local: Array
    forearm_local: Array
    sampled: NDArray[np.bool_]

    @classmethod
    def of(cls, skin: AvatarSkin, topology: Topology, rest_frames: Array) -> SkinSolid:
        """The solid of ``skin`` (an avatar profile's) on ``topology`` at rest ``rest_frames``
        (B, 4, 4)."""
        s = skin.skin
        labels = s.labels
        normals = vertex_normals(s.rest, s.triangles)
        samples = grid_samples(s.rest, labels, np.linalg.norm(normals, axis=1) > 0,
                               BALL_CELL)
        radii = np.empty(len(samples))
        kernels.shrinking_radii_kernel(s.rest, contiguous(normals), samples.astype(np.int64),
                                       LARGEST_BALL, radii)
        keep = radii >= SMALLEST_BALL
        samples, radii = samples[keep], radii[keep]
        centres = s.rest[samples] - radii[:, None] * normals[samples]
        # grouped by heaviest bone and, within it, by a coarse grid at rest: tight bounds
        keys = np.column_stack([skin.dominant[samples],
                                np.floor(centres / GROUP_CELL).astype(np.int64)])
        _, group = np.unique(keys, axis=0, return_inverse=True)
        order = np.argsort(group.reshape(-1), kind="stable")
        samples, radii, centres = samples[order], radii[order], centres[order]
        dominant = skin.dominant[samples]
        cut = np.flatnonzero(np.diff(group.reshape(-1)[order])) + 1
        starts = (np.concatenate([[0], cut, [len(samples)]]) if len(samples)
                  else np.zeros(1)).astype(np.int64)
        hands: list[Array] = []
        forearms: list[Array] = []
        for side in SIDES:
            for name, out, cell in ((f"hand_{side}", hands, BALL_CELL),
                                    (f"forearm_{side}", forearms, FOREARM_SAMPLE_CELL)):
                # the region's vertices (a palm's may ride its metacarpals), in its bone's
                # frame
                bone = topology.bone_index[name]
                own = grid_samples(s.rest, labels, labels == REGION_INDEX[name], cell)
                frame = transforms.rigid_inverse(rest_frames[bone])
                out.append(transforms.transform_points(frame, s.rest[own]))
        # each ball rides its vertex's heaviest bone (the balls of a blend zone overlap their
        # neighbours' anyway): a group's bounding sphere moves with it rigidly
        bones = dominant[starts[:-1]].astype(np.int64)
        rest_centre = np.empty((len(bones), 3))
        reach = np.empty(len(bones))
        for g in range(len(bones)):
            c, r = centres[starts[g]:starts[g + 1]], radii[starts[g]:starts[g + 1]]
            rest_centre[g] = c.mean(axis=0)
            reach[g] = (np.linalg.norm(c - rest_centre[g], axis=1) + r).max()
        return cls(skin, np.asarray(rest_frames, dtype=np.float64), contiguous(centres),
                   contiguous(radii), starts, labels[samples[starts[:-1]]].astype(np.int64),
                   bones, rest_centre, reach, _padded(hands), _padded(forearms),
                   np.array([[len(h) > 0, len(a) > 0] for h, a in zip(hands, forearms,
                                                                      strict=True)]))

    @cached_property
    def _rest_inverse(self) -> Array:
        return transforms.rigid_inverse(self.rest_frames)

    @property
    def ball_count(self) -> int:
        return len(self.radii)

    def groups_without(self, excluded: NDArray[np.bool_]) -> IntArray:
        """The groups (K,) whose region ``excluded`` (R,) does not choose."""
        return np.flatnonzero(~excluded[self.group_regions]).astype(np.int64)

    @cached_property
    def _groups(self) -> dict[tuple[str, bool], IntArray]:
        out = {}
        for side in SIDES:
            own = regions_mask(arm_regions(side, ARM_PARTS))
            both = own | regions_mask(arm_regions(SIDES[1 - SIDES.index(side)], ARM_PARTS))
            out[(side, True)] = self.groups_without(own)
            out[(side, False)] = self.groups_without(both)
        return out

    def groups_for(self, side: str, other_arm_placed: bool) -> IntArray:
        """The groups side ``side``'s hand and forearm are kept out of: every region but its
        own arm's, and but the other arm's until that arm is placed."""
        return self._groups[(side, bool(other_arm_placed))]

    def at(self, frames: Array) -> PosedSolid:
        """The solid at canonical world ``frames`` (F, B, 4, 4): the groups' bounds placed,
        the balls as queries come near them."""
        matrices = contiguous(self.skin.bone_matrices(frames, self.rest_frames,
                                                      self._rest_inverse))
        f, g = matrices.shape[0], len(self.starts) - 1
        group_centre, group_radius = np.empty((f, g, 3)), np.empty((f, g))
        kernels.pose_groups_kernel(self.group_rest_centre, self.group_bones, self.group_reach,
                                   matrices, group_centre, group_radius)
        lazy = (self.centres, self.group_bones, matrices, np.zeros((f, g), dtype=np.bool_))
        return PosedSolid(self, np.empty((f, self.ball_count, 3)), group_centre,
                          group_radius, lazy)


def _padded(sets: list[Array]) -> Array:
    """Point sets (S_k, 3) as one array (K, S, 3), each padded by repeating its first point
    (a repeated point changes no deepest point), or (K, 1, 3) zeros where all are empty."""
    width = max([len(p) for p in sets] + [1])
    out = np.zeros((len(sets), width, 3))
    for k, p in enumerate(sets):
        if len(p):
            out[k, :len(p)] = p
            out[k, len(p):] = p[0]
    return out


@dataclass(frozen=True, eq=False)
class PosedSolid:
    """A :class:`SkinSolid` at F poses: each group's bounding sphere, ``group_centre``
    (F, G, 3) and ``group_radius`` (F, G), and the balls' ``centres`` (F, N, 3), placed as
    queries come near their groups from ``lazy`` (``kernels.skin_solid._placed``)."""

    solid: SkinSolid
    centres: Array
    group_centre: Array
    group_radius: Array
    lazy: tuple

    def _balls(self, groups: IntArray) -> tuple:
        s = self.solid
        return (self.centres, s.radii, s.starts, self.group_centre, self.group_radius,
                self.lazy, contiguous(groups))

    def placed_centres(self) -> Array:
        """Every ball's centre (F, N, 3) at the poses (all placed now)."""
        kernels.place_balls_kernel(self.solid.starts, self.centres, self.lazy)
        return self.centres

    def depths(self, points: Array, groups: IntArray) -> tuple[Array, Array]:
        """How deep points (F, P, 3) lie in the balls of ``groups`` (F, P), and the unit
        direction out (F, P, 3)."""
        p = contiguous(points)
        depth, direction = np.empty(p.shape[:-1]), np.empty(p.shape)
        kernels.deepest_kernel(p, *self._balls(groups), depth, direction)
        return depth, direction

    def pushed_out(self, points: Array, allowed: Array, groups: IntArray) -> Array:
        """Points (F, P, 3) moved out of the balls of ``groups`` to at most ``allowed``
        (F, P) deep."""
        p = contiguous(points)
        out = np.empty(p.shape)
        kernels.pushed_out_kernel(p, contiguous(allowed), *self._balls(groups), PASSES, out)
        return out

    def rigid_shift(self, local: Array, rotations: Array, origins: Array, groups: IntArray,
                    farthest: Array, allowed: float = SKIN_SINK) -> Array:
        """The translation (F, 3) carrying the rigid points ``local`` (S, 3), placed by
        ``rotations`` (F, 3, 3) and ``origins`` (F, 3), out of the balls of ``groups`` to at
        most ``allowed`` deep, at most ``farthest`` (F,) long in all."""
        shift = np.empty((len(rotations), 3))
        kernels.rigid_shift_kernel(contiguous(local), contiguous(rotations),
                                   contiguous(origins), float(allowed),
                                   *self._balls(groups), PASSES, contiguous(farthest), shift)
        return shift

    def forearm_poles(self, rot: Array, root: Array, upper: int, lower: int, l1: float,
                      l2: float, side: str, groups: IntArray, held: NDArray[np.bool_]
                      ) -> tuple[Array, NDArray[np.bool_]]:
        """Where the elbow of the arm of ``side`` (bones ``upper``, ``lower`` of lengths
        ``l1``, ``l2``, placed by world rotations ``rot`` (F, B, 3, 3) from ``root`` (F, 3))
        is to swing about the shoulder-wrist axis so that its forearm comes out of the balls
        of ``groups``: the swivel of :data:`SWIVEL_TRIES` that leaves the least depth, not
        where the elbow is ``held`` (F,) by a touch; the pole (F, 3) to solve it through
        again, and the frames (F,) where it is to swing
        (``kernels.skin_solid.forearm_poles_kernel``)."""
        f = len(rot)
        poles, moved = np.empty((f, 3)), np.zeros(f, dtype=bool)
        if not self.solid.sampled[SIDES.index(side), 1]:
            return poles, moved
        kernels.forearm_poles_kernel(
            rot, contiguous(root), int(upper), int(lower), float(l1), float(l2),
            self.solid.forearm_local[SIDES.index(side)], SKIN_SINK, SWIVEL_TRIES,
            POLE_REACH, contiguous(held), *self._balls(groups), poles, moved)
        return poles, moved


__all__ = ["BALL_CELL", "FARTHEST_HAND_MOVE", "FOREARM_SAMPLE_CELL", "GROUP_CELL",
           "HELD_HAND_MOVE",
           "LARGEST_BALL", "PASSES", "POLE_REACH", "SKIN_SINK", "SMALLEST_BALL",
           "SWIVEL_TRIES", "PosedSolid", "SkinSolid", "grid_samples", "vertex_normals"]
