"""Which rig bones the avatar's skin follows and how (bpy-free; ``blender/skin_rig.py`` reads
the rig): the :class:`..core.model.skin_rig.SkinRig` of a rig and each deform bone's palette
columns.

A rig bone keeps to a canonical bone (a follower) when the rig map names it and nothing
drives it, when it is a control rig's mechanism bone whose deform twin the map names
(``control_rigs.deform_twins``), or when nothing drives it and its parent keeps to one. Any
other bone that a deform bone needs (a deform bone itself, a B-bone's handle, a parent or a
constraint target of one of those) is evaluated from its parent and constraints where they are
all of the kinds reproduced; where one is not, it is taken as the follower
``canonical_followers`` gives it (its nearest mapped ancestor), the approximation the skin made
before it knew of constraints, and the calibration's log names it.

A B-bone whose pose and handles all keep to one canonical bone moves rigidly with it, and is
then that bone's column like any plain deform bone.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.geometry.bbones import BBone, segment_blend
from ..core.model.skin_rig import CONSTRAINT_KINDS, RigConstraint, SkinRig

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

logger = logging.getLogger(__name__)

IGNORED = frozenset({"LIMIT_ROTATION", "LIMIT_LOCATION", "LIMIT_SCALE", "LIMIT_DISTANCE",
                     "MAINTAIN_VOLUME", "TRANSFORM_CACHE", "COPY_SCALE", "ADDS_NOTHING"})
"""Constraints that do not move a bone of unit scale at the poses the skin takes (Copy Scale
copies a scale of one; ``ADDS_NOTHING`` is one the rig reader found to add an identity)."""


@dataclass(frozen=True)
class ConstraintInfo:
    """A constraint as the rig has it: Blender's ``kind``, its ``target`` bone (empty for none),
    ``influence``, ``head_tail``, whether its options are ones :class:`SkinRig` reproduces
    (``supported``), Stretch To's ``rest_length``, ``volume`` and ``bulge``, and an Armature
    constraint's ``targets`` and their ``weights``."""

    kind: str
    target: str
    influence: float = 1.0
    head_tail: float = 0.0
    supported: bool = True
    rest_length: float = 0.0
    volume: int = 0
    bulge: float = 1.0
    targets: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()

    @property
    def reads(self) -> tuple[str, ...]:
        """The bones it reads."""
        return self.targets if self.kind == "ARMATURE" else (self.target,)


@dataclass(frozen=True, eq=False)
class RigDescription:
    """An armature as the skin needs it: per bone (R,) its ``names``, ``parents`` (-1 none),
    armature-space ``rest`` (R, 4, 4), ``lengths``, pose ``basis`` (R, 4, 4), active
    ``constraints``, its B-bone settings (``bbones``, None for a plain bone) and B-bone handle
    bones (``handles``, rows or -1); ``armature`` (4, 4) its world matrix."""

    names: tuple[str, ...]
    parents: IntArray
    rest: Array
    lengths: Array
    basis: Array
    constraints: tuple[tuple[ConstraintInfo, ...], ...]
    bbones: tuple[BBone | None, ...]
    handles: tuple[tuple[int, int], ...]
    armature: Array


@dataclass(frozen=True, eq=False)
class SkinColumns:
    """Where each deform bone's motion is in the skin's palette: ``rig`` (None where every
    deform bone keeps to a canonical bone), and per rig bone name either ``("bone", column)``
    or ``("bbone", first column, settings, rest matrix)``."""

    rig: SkinRig | None
    columns: Mapping[str, tuple]

    def influences(self, name: str, weight: float, point: Array, armature_inverse: Array
                   ) -> list[tuple[int, float]]:
        """The (column, weight) pairs by which deform bone ``name`` moves world rest ``point``
        (3,) with ``weight``."""
        entry = self.columns[name]
        if entry[0] == "bone":
            return [(entry[1], weight)]
        _, first, bbone, rest = entry
        local = armature_inverse[:3, :3] @ point + armature_inverse[:3, 3]
        index, blend = segment_blend(bbone, rest, local[None])
        i, t = int(index[0]), float(blend[0])
        return [(first + i, weight * (1.0 - t)), (first + i + 1, weight * t)]


def _driving(constraints: Sequence[ConstraintInfo]) -> list[ConstraintInfo]:
    return [c for c in constraints if c.kind not in IGNORED and c.influence > 1e-6]


SAMPLE_TOLERANCE = 2e-4
"""Metres (and radians over a metre): how far a bone's pose may be from a model over the
sample poses for the model to hold."""


@dataclass(frozen=True, eq=False)
class RigSamples:
    """The rig posed as the retarget poses it (a control rig through its controls), at sample
    canonical ``motions`` (S, B + 1, 4, 4): every bone's armature-space pose (S, R, 4, 4), and
    ``neutral`` (R, 4, 4) at the canonical rest pose."""

    motions: Array
    poses: Array
    neutral: Array


def _misfit(model: Array, poses: Array) -> Array:
    """How far model poses (..., S, 4, 4) are from the sampled ones (S, 4, 4): the largest
    difference of any entry of the top three rows (...,)."""
    return np.abs(model[..., :3, :] - poses[:, :3, :]).max(axis=(-1, -2, -3))


def sampled_followers(rig: RigDescription, samples: RigSamples, follow: IntArray
                      ) -> tuple[IntArray, Array]:
    """Each rig bone's canonical bone by the samples (R,): the one whose rigid motion it keeps
    to best from its neutral pose (its ``follow`` where that one fits within
    ``SAMPLE_TOLERANCE``), and how far it stays from that motion (R,)."""
    a = rig.armature
    moved = np.linalg.inv(a) @ samples.motions @ a  # (S, B + 1, 4, 4)
    out = follow.copy()
    error = np.empty(len(rig.names))
    for r in range(len(rig.names)):
        model = moved @ samples.neutral[r]  # (S, B + 1, 4, 4)
        per = _misfit(np.swapaxes(model, 0, 1), samples.poses[:, r])  # (B + 1,)
        best = int(np.argmin(per))
        keep = per[follow[r]] <= SAMPLE_TOLERANCE
        out[r] = follow[r] if keep else best
        error[r] = per[out[r]]
    return out, error


def skin_columns(rig: RigDescription, follow: IntArray, anchors: set[str],
                 used: Sequence[str], static: int, samples: RigSamples | None = None
                 ) -> SkinColumns:
    """The palette columns of the deform bones ``used`` by the skin. ``follow`` (R,) each rig
    bone's canonical follower (``canonical_followers``), ``anchors`` the bones that keep to
    their follower whatever drives them (mechanism twins of mapped deform bones), ``static``
    the static bone's index B (the canonical motions are columns 0..B). ``samples``: the rig
    posed as the retarget poses it; then a bone keeps to a canonical bone where the samples
    show it does (whatever drives it), and an evaluated bone the samples contradict is taken
    as the follower that fits it best."""
    index = {n: i for i, n in enumerate(rig.names)}
    rigid: dict[int, bool] = {}
    offsets = rig.rest if samples is None else samples.neutral
    if samples is not None:
        follow, error = sampled_followers(rig, samples, follow)
        rigid.update({r: bool(e <= SAMPLE_TOLERANCE) for r, e in enumerate(error)})

    def is_rigid(r: int) -> bool:
        if r not in rigid:
            rigid[r] = True  # (a loop of parents stays rigid)
            driven = bool(_driving(rig.constraints[r]))
            p = int(rig.parents[r])
            rigid[r] = rig.names[r] in anchors or (not driven and (p < 0 or is_rigid(p)))
        return rigid[r]

    model: dict[int, bool] = {}  # r -> evaluated (True) or taken as its follower (False)

    def evaluable(r: int) -> bool:
        if is_rigid(r):
            return False
        if r not in model:
            model[r] = False
            cons = _driving(rig.constraints[r])
            ok = all(c.supported and c.kind in CONSTRAINT_KINDS and c.reads
                     and all(t in index for t in c.reads) for c in cons)
            reads = [int(rig.parents[r])] + [index[t] for c in cons for t in c.reads
                                             if t in index]
            for d in reads:
                if d >= 0:
                    evaluable(d)
            model[r] = ok
        return model[r]

    order: list[int] = []
    placed: set[int] = set()

    def place(r: int) -> None:
        if r in placed:
            return
        placed.add(r)
        if evaluable(r):
            p = int(rig.parents[r])
            if p >= 0:
                place(p)
            for c in _driving(rig.constraints[r]):
                for t in c.reads:
                    place(index[t])
                    if c.kind == "ARMATURE":
                        for h in rig.handles[index[t]]:
                            if h >= 0:
                                place(h)
        order.append(r)

    def moves_with(r: int) -> int:
        """The canonical bone r rigidly keeps to, -1 if it is evaluated."""
        return -1 if evaluable(r) else int(follow[r])

    columns: dict[str, tuple] = {}
    bbone_rows: list[int] = []
    deform_rows: list[int] = []
    used_rows = [index[name] for name in used]
    for name in used:
        r = index[name]
        bbone = rig.bbones[r]
        start, end = rig.handles[r]
        parts = [r] + [h for h in (start, end) if h >= 0]
        if (bbone is not None and len({moves_with(h) for h in parts}) > 1) or \
                (bbone is not None and moves_with(r) < 0):
            for h in parts:
                place(h)
            bbone_rows.append(r)
        elif evaluable(r) or not np.allclose(offsets[r], rig.rest[r], atol=1e-6):
            place(r)
            deform_rows.append(r)
        else:
            columns[name] = ("bone", int(follow[r]))
    approximated = sorted(rig.names[r] for r, ok in model.items()
                          if not ok and not is_rigid(r))
    if approximated:
        logger.info("skin: %d rig bones driven by constraints not reproduced are taken as "
                    "their nearest mapped bone's followers: %s", len(approximated),
                    ", ".join(approximated[:8]) + (" ..." if len(approximated) > 8 else ""))
    if not order:
        return SkinColumns(None, columns)
    if samples is not None:
        order = _checked(rig, samples, order, follow, model, index, bbone_rows)
    row_of = {r: k for k, r in enumerate(order)}
    deform_rows = [r for r in deform_rows if model.get(r, False)
                   or not np.allclose(offsets[r], rig.rest[r], atol=1e-6)]
    for r in set(used_rows) - set(bbone_rows) - set(deform_rows):
        columns[rig.names[r]] = ("bone", int(follow[r]))
    skin_rig = dataclasses.replace(_program(rig, order, follow, model, index, bbone_rows,
                                            offsets),
                                   deform=tuple(row_of[r] for r in deform_rows))
    bbones = skin_rig.bbones
    follow_rows = skin_rig.follow
    first = skin_rig.bbone_columns(static + 1)
    for (row, bbone, _, _), at in zip(skin_rig.bbones, first, strict=True):
        columns[skin_rig.names[row]] = ("bbone", at, bbone, skin_rig.rest[row])
    at = static + 1 + sum(b.segments + 1 for _, b, _, _ in skin_rig.bbones)
    for k, row in enumerate(skin_rig.deform):
        columns[skin_rig.names[row]] = ("bone", at + k)
    logger.info("skin rig: %d bones (%d evaluated), %d B-bones, %d evaluated deform bones",
                len(order), int(np.sum(follow_rows < 0)), len(bbones), len(deform_rows))
    return SkinColumns(skin_rig, columns)


def _checked(rig: RigDescription, samples: RigSamples, order: list[int], follow: IntArray,
             model: dict[int, bool], index: Mapping[str, int], bbone_rows: Sequence[int]
             ) -> list[int]:
    """``order`` with every evaluated bone that the samples contradict (and those that read
    it) taken as its best follower instead (``model`` updated)."""
    for _ in range(len(order)):
        rig_now = _program(rig, order, follow, model, index, bbone_rows, samples.neutral)
        poses = rig_now.poses(samples.motions)
        bad = [r for k, r in enumerate(order) if model.get(r, False)
               and _misfit(poses[None, :, k], samples.poses[:, r])[0] > SAMPLE_TOLERANCE]
        if not bad:
            return order
        first = bad[0]
        logger.info("skin: %s does not follow its constraints as reproduced (%.1f mm over the "
                    "samples); taken as its best follower", rig.names[first],
                    1e3 * float(_misfit(poses[None, :, order.index(first)],
                                        samples.poses[:, first])[0]))
        model[first] = False
    return order


def _program(rig: RigDescription, order: list[int], follow: IntArray,
             model: Mapping[int, bool], index: Mapping[str, int], bbone_rows: Sequence[int],
             offsets: Array) -> SkinRig:
    """The :class:`SkinRig` of the bones ``order`` (evaluated where ``model`` says) with the
    B-bones of rig rows ``bbone_rows``, followers keeping ``offsets`` (R, 4, 4)."""
    row_of = {r: k for k, r in enumerate(order)}
    evaluated = [model.get(r, False) for r in order]
    constraints = []
    for r, ev in zip(order, evaluated, strict=True):
        cons = _driving(rig.constraints[r]) if ev else []
        constraints.append(tuple(_reproduced(rig, r, c, row_of, index) for c in cons))
    return SkinRig(tuple(rig.names[r] for r in order), rig.rest[order].copy(),
                   rig.lengths[order].copy(),
                   np.array([-1 if ev else int(follow[r]) for r, ev in zip(order, evaluated,
                                                                           strict=True)],
                            dtype=np.int64),
                   np.array([row_of.get(int(rig.parents[r]), -1) if ev else -1
                             for r, ev in zip(order, evaluated, strict=True)], dtype=np.int64),
                   rig.basis[order].copy(), tuple(constraints), rig.armature.copy(),
                   tuple((row_of[r], rig.bbones[r], row_of.get(rig.handles[r][0], -1),
                          row_of.get(rig.handles[r][1], -1)) for r in bbone_rows),
                   offset=offsets[order].copy())


def _reproduced(rig: RigDescription, owner: int, c: ConstraintInfo, row_of: Mapping[int, int],
                index: Mapping[str, int]) -> RigConstraint:
    """Constraint ``c`` of rig bone ``owner`` as :class:`SkinRig` evaluates it (rows of
    ``row_of``)."""
    if c.kind != "ARMATURE":
        return RigConstraint(CONSTRAINT_KINDS[c.kind], row_of[index[c.target]], c.influence,
                             c.head_tail, c.rest_length, c.volume, c.bulge)
    head = rig.rest[owner][:3, 3]
    segments, blends = [], []
    for t in c.targets:
        bbone = rig.bbones[index[t]]
        if bbone is None:
            segments.append(-1)
            blends.append(0.0)
            continue
        i, blend = segment_blend(bbone, rig.rest[index[t]], head[None])
        segments.append(int(i[0]))
        blends.append(float(blend[0]))
    rows = tuple(row_of[index[t]] for t in c.targets)
    return RigConstraint(CONSTRAINT_KINDS[c.kind], rows[0], c.influence, targets=rows,
                         weights=tuple(c.weights), segments=tuple(segments),
                         blends=tuple(blends))


__all__ = [
    "SAMPLE_TOLERANCE",
    "ConstraintInfo",
    "RigDescription",
    "RigSamples",
    "SkinColumns",
    "sampled_followers",
    "skin_columns",
]
