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
from ..model.humanoid import FINGERS, SIDES, Topology
from ..model.skin_regions import (
    ARM_PARTS,
    REGION_INDEX,
    arm_regions,
    region_limbs,
    regions_mask,
)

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

TOUCH_REACH = 0.15
"""Metres: a held elbow's forearm (its elbow touches something) that sinks into the skin is
swung to where it least sinks or stands off, its gap up to this counted (at 0.05 m a swing
that took the elbow 9 cm off the knee it was on cost no more than one of 5 cm)."""

TOUCH_COST = 1.0
"""Metres of forearm depth a held elbow's swing must save per metre of gap it opens from what
the elbow touches (:data:`TOUCH_END`; at 2 the average woman's forearm sank 60 mm into her
belly with the elbow on the opposite knee, against 35)."""

TOUCH_END = 0.35
"""The share of a held elbow's forearm, from the elbow, whose gap counts: the part that
touches (counted over the whole forearm, a swing that took the elbow off the knee it was on
and laid the forearm on the belly cost nothing: the elbow to the knee's gap p95 84 mm)."""

CARRY_TIME = 0.1
"""Seconds: a hand carried out of the skin starts each frame from the frame before's shift,
shrunk with this time constant, and is pushed out from there (:class:`SkinTrack`). Pushed out
afresh each frame, a hand 6 to 10 cm inside a waist went out of whichever ball its deepest
point lay deepest in, which jumped from front to back from one frame to the next: its shift
changed by 15 cm (p95) a frame with the hands on the hips."""

SWING_RATE = np.radians(360.0)
"""Radians a second: the fastest an elbow's swing out of the skin turns (4 degrees a frame at
90 frames a second; :meth:`PosedSolid.forearm_poles`). On the average woman's contact script
180 left the forearms in longer (penetration p95 53.5 mm, ratio 5.5 %, against 52.7 and
4.7 % at 360) for no steadier a pose (jitter p95 8.8 mm against 8.7); 720 shook more (8.9)."""

SWING_CHANGE_COST = 0.1
"""Metres of forearm depth a swing must save per metre its elbow moves from where the frame
before's swing put it, to be taken: two swings that leave about the same depth do not take
turns."""

RESUME_GAP = 0.25
"""Seconds: a frame this long after the one before starts its hand and swing afresh."""

RESUME_JUMP = 0.1
"""Metres: a fitted hand that moves this far from one frame to the next (tracking resumed
after a hold, a new take) starts its shift and swing afresh."""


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
    the forearm's, ``forearm_local`` (2, S', 3) (S and S' padded by repeating a sample),
    ``sampled`` (2, 2) whether each side's hand and forearm have any, and ``rigid_arms`` (2,)
    whether each side's arm skin moves with the canonical bones alone (:func:`rigid_arms`)."""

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
    rigid_arms: NDArray[np.bool_]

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
                                                                      strict=True)]),
                   rigid_arms(skin, topology))

    @cached_property
    def _rest_inverse(self) -> Array:
        return contiguous(transforms.rigid_inverse(self.rest_frames))

    @cached_property
    def group_limbs(self) -> IntArray:
        """Each group's limb (G,), as the region that stands for it
        (``skin_regions.region_limbs``)."""
        return region_limbs()[self.group_regions]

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
            other = SIDES[1 - SIDES.index(side)]
            both = own | regions_mask(arm_regions(other, ARM_PARTS))
            placed = own if self.rigid_arms[SIDES.index(other)] else both
            out[(side, True)] = self.groups_without(placed)
            out[(side, False)] = self.groups_without(both)
        return out

    def groups_for(self, side: str, other_arm_placed: bool) -> IntArray:
        """The groups side ``side``'s hand and forearm are kept out of: every region but its
        own arm's, and but the other arm's until that arm is placed, or where that arm's balls
        do not follow its skin (:func:`rigid_arms`)."""
        return self._groups[(side, bool(other_arm_placed))]

    def at(self, frames: Array) -> PosedSolid:
        """The solid at canonical world ``frames`` (F, B, 4, 4): the groups' bounds placed,
        the balls as queries come near them."""
        frames = contiguous(np.asarray(frames, dtype=np.float64))
        f, b, g = frames.shape[0], frames.shape[1], len(self.starts) - 1
        matrices = np.empty((f, b + 1, 4, 4))
        group_centre, group_radius = np.empty((f, g, 3)), np.empty((f, g))
        kernels.pose_groups_kernel(self.group_rest_centre, self.group_bones, self.group_reach,
                                   frames, self._rest_inverse, matrices, group_centre,
                                   group_radius)
        lazy = (self.centres, self.group_bones, matrices, np.zeros((f, g), dtype=np.bool_))
        return PosedSolid(self, np.empty((f, self.ball_count, 3)), group_centre,
                          group_radius, lazy)


def rigid_arms(skin: AvatarSkin, topology: Topology) -> NDArray[np.bool_]:
    """Per side (2,): whether the skin of that arm moves with the canonical bones alone (no
    B-bone segment or constraint-driven bone weighs on it), so that the solid's balls, each
    riding its vertex's heaviest canonical bone rigidly, stay where the arm's skin goes. A
    Rigify arm's B-bones and twist bones do not: a hand kept out of its balls was kept off
    its skin (the Bandai bow's clasp onto the Rigify woman: skin gap p95 36.4 mm, against 0.5
    without the keep-out and 0.7 with the other arm left out)."""
    if skin.columns is None or skin.column_weights is None:
        return np.ones(len(SIDES), dtype=bool)
    canonical = len(topology.bones) + 1  # (the palette's first columns)
    beyond = np.any((skin.columns >= canonical) & (skin.column_weights > 0), axis=1)
    labels = skin.skin.labels
    return np.array([not beyond[regions_mask(arm_regions(side, ARM_PARTS))[labels]].any()
                     for side in SIDES])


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

    def pushed_out(self, points: Array, allowed: Array, groups: IntArray,
                   start: Array | None = None, carry: Array | None = None) -> Array:
        """Points (F, P, 3) moved out of the balls of ``groups`` to at most ``allowed``
        (F, P) deep; each frame's from the share ``carry`` (F,) of how far the frame before's
        was moved (``start`` (P, 3) before the first; None: each frame afresh)."""
        p = contiguous(points)
        out = np.empty(p.shape)
        kernels.pushed_out_kernel(p, contiguous(allowed), *self._balls(groups), PASSES,
                                  np.zeros(p.shape[1:]) if start is None else contiguous(start),
                                  np.zeros(len(p)) if carry is None else contiguous(carry), out)
        return out

    def rigid_shift(self, local: Array, rotations: Array, origins: Array, groups: IntArray,
                    farthest: Array, start: Array | None = None, carry: Array | None = None,
                    allowed: float = SKIN_SINK) -> Array:
        """The translation (F, 3) carrying the rigid points ``local`` (S, 3), placed by
        ``rotations`` (F, 3, 3) and ``origins`` (F, 3), out of the balls of ``groups`` to at
        most ``allowed`` deep, at most ``farthest`` (F,) long in all; each frame from the
        share ``carry`` (F,) of the frame before's (``start`` (3,) before the first; None:
        each frame afresh, ``kernels.skin_solid.rigid_shift_kernel``)."""
        f = len(rotations)
        shift = np.empty((f, 3))
        kernels.rigid_shift_kernel(contiguous(local), contiguous(rotations),
                                   contiguous(origins), float(allowed),
                                   *self._balls(groups), PASSES, contiguous(farthest),
                                   np.zeros(3) if start is None else contiguous(start),
                                   np.zeros(f) if carry is None else contiguous(carry), shift)
        return shift

    def forearm_poles(self, rot: Array, root: Array, upper: int, lower: int, l1: float,
                      l2: float, side: str, groups: IntArray, held: NDArray[np.bool_],
                      pinned: NDArray[np.bool_], touched: IntArray, start: float = 0.0,
                      step: Array | None = None
                      ) -> tuple[Array, NDArray[np.bool_], Array]:
        """Where the elbow of the arm of ``side`` (bones ``upper``, ``lower`` of lengths
        ``l1``, ``l2``, placed by world rotations ``rot`` (F, B, 3, 3) from ``root`` (F, 3))
        is to swing about the shoulder-wrist axis so that its forearm comes out of the balls
        of ``groups``: toward the swivel of :data:`SWIVEL_TRIES` (or the frame before's) that
        leaves the least depth, a change costing :data:`SWING_CHANGE_COST`; where the elbow
        is ``held`` (F,) by a touch, its forearm's gap (:data:`TOUCH_END`, down to
        :data:`TOUCH_REACH`) to the limb it touches, ``touched`` (F,) (as the region that
        stands for it, ``skin_regions.region_limbs``; -1: none), costing
        :data:`TOUCH_COST` a metre; none where the arm is ``pinned`` (F,) (its elbow
        touches at a point, or the other hand is on its upper arm); from the frame before's
        swing (``start`` radians before the first) by at most ``step`` (F,) radians a frame
        (None: as far as it likes). The pole (F, 3) to solve it through again, the frames
        (F,) where it is to swing, and the swing (F,)
        (``kernels.skin_solid.forearm_poles_kernel``)."""
        f = len(rot)
        poles, moved, swing = np.empty((f, 3)), np.zeros(f, dtype=bool), np.zeros(f)
        if not self.solid.sampled[SIDES.index(side), 1]:
            return poles, moved, swing
        kernels.forearm_poles_kernel(
            rot, contiguous(root), int(upper), int(lower), float(l1), float(l2),
            self.solid.forearm_local[SIDES.index(side)], SKIN_SINK, SWIVEL_TRIES,
            POLE_REACH, contiguous(held), contiguous(pinned), TOUCH_REACH, TOUCH_END,
            TOUCH_COST, float(start),
            np.full(f, np.inf) if step is None else contiguous(step),
            contiguous(np.asarray(touched, dtype=np.int64)), SWING_CHANGE_COST,
            *self._balls(groups), self.solid.group_limbs, poles, moved, swing)
        return poles, moved, swing


@dataclass(frozen=True)
class SkinState:
    """What the keep-out carries from one frame to the next (:class:`SkinTrack`): the frame's
    ``time`` (seconds) and per side (``SIDES`` order) the hand's fitted origin ``origin``
    (2, 3) before it was carried out, the carry ``shift`` (2, 3), how far each fingertip
    target was pushed out beyond it ``tips`` (2, 5, 3), and the elbow's ``swing`` (2,)
    (radians); ``known`` (2,) which sides have them."""

    time: float
    origin: Array
    shift: Array
    tips: Array
    swing: Array
    known: NDArray[np.bool_]

    @classmethod
    def empty(cls) -> SkinState:
        return cls(np.nan, np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, len(FINGERS), 3)),
                   np.zeros(2), np.zeros(2, dtype=bool))


class SkinTrack:
    """The keep-out's state through one batch of frames at ``times`` (F,), from ``before``
    (the batch before's last frame, a :class:`SkinState`): each side's hand starts from the
    frame before's shift shrunk by :data:`CARRY_TIME` (:meth:`carry`), and its swing from the
    frame before's, turning at most :data:`SWING_RATE` (:meth:`swing_step`), afresh where a
    frame comes :data:`RESUME_GAP` late or its hand jumps :data:`RESUME_JUMP`. Each side's
    last frame is kept (:meth:`keep`) for the next batch (:meth:`state`); a side solved twice
    in one batch starts from ``before`` each time."""

    def __init__(self, times: Array, before: SkinState | None) -> None:
        self.times = contiguous(np.asarray(times, dtype=np.float64))
        self.before = SkinState.empty() if before is None else before
        after = self.before
        self._after = [after.origin.copy(), after.shift.copy(), after.tips.copy(),
                       after.swing.copy(), after.known.copy()]
        self._steps: dict[int, Array] = {}

    def carry(self, side: int, origins: Array) -> tuple[Array, Array, Array]:
        """For side ``side``'s hand fitted at ``origins`` (F, 3): the shift (3,) and its
        fingertip targets' pushes (5, 3) before the first frame, and each frame's share (F,)
        of the frame before's (0: afresh; ``kernels.skin_solid.fresh_starts_kernel``)."""
        b = self.before
        f = len(self.times)
        share, step = np.empty(f), np.empty(f)
        kernels.fresh_starts_kernel(self.times, float(b.time), bool(b.known[side]),
                                    contiguous(origins), b.origin[side], RESUME_GAP,
                                    RESUME_JUMP, CARRY_TIME, SWING_RATE, share, step)
        self._steps[side] = step
        return b.shift[side], b.tips[side], share

    def swing_step(self, side: int) -> tuple[float, Array]:
        """Side ``side``'s swing before the first frame and the most it may turn at each
        (F,), radians (by :meth:`carry`'s fresh starts; without a hand carried, each frame
        as far as it likes)."""
        step = self._steps.get(side)
        if step is None:
            step = np.full(len(self.times), np.inf)
        return float(self.before.swing[side]), step

    def keep(self, side: int, origin: Array, shift: Array, tips: Array | None) -> None:
        """Side ``side``'s last frame's fitted hand ``origin`` (3,), its ``shift`` (3,) and
        its fingertip targets' pushes ``tips`` (5, 3) (None: no fingers)."""
        self._after[0][side] = origin
        self._after[1][side] = shift
        if tips is not None:
            self._after[2][side] = tips
        self._after[4][side] = True

    def keep_swing(self, side: int, swing: float) -> None:
        """Side ``side``'s last frame's ``swing`` (radians)."""
        self._after[3][side] = swing

    def state(self) -> SkinState:
        """What the batch leaves for the next."""
        time = float(self.times[-1]) if len(self.times) else self.before.time
        return SkinState(time, *(a.copy() for a in self._after))


__all__ = ["BALL_CELL", "CARRY_TIME", "FARTHEST_HAND_MOVE", "FOREARM_SAMPLE_CELL",
           "GROUP_CELL", "HELD_HAND_MOVE", "LARGEST_BALL", "PASSES", "POLE_REACH",
           "RESUME_GAP", "RESUME_JUMP", "SKIN_SINK", "SMALLEST_BALL", "SWING_CHANGE_COST",
           "SWING_RATE", "SWIVEL_TRIES", "TOUCH_END", "TOUCH_REACH", "PosedSolid", "SkinSolid",
           "SkinState", "SkinTrack",
           "grid_samples", "rigid_arms", "vertex_normals"]
