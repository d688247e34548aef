"""The quality report: contact gaps, penetration depth and jitter, for the retargeted avatar and
for the baseline that only copies the performer's bone orientations.

Definitions (all distances in millimetres in the report):

- **source contact**: in a frame, a target within ``CONTACT_DISTANCE`` (1 cm) of a surface
  element of the performer that it does not belong to (the own-limb exclusion of
  ``egocentric``); the floor is not a self-contact and is left out. Each (frame, target) counts
  once, on its nearest such element.
- **contact gap**: for each source contact, how much the contact opened or closed on the
  avatar: | the avatar's distance from the target to the same element point (the same element
  parameters) - the performer's own distance to it |, at the final pose (the baseline's at the
  raw pose). A source contact is anything within 1 cm, so the performer's own distance is up
  to 1 cm of tracking and calibration error; what the retargeting answers for is keeping it.
  The avatar's distance itself is reported too (``contact_distance``).
- **penetration**: per frame, the deepest any target sinks into an avatar element it may touch
  (capsules, the skull sphere, the torso, the floor). The torso's crude mesh is open at the neck
  and the waist: it is closed over those loops for the test (a target is inside where its
  winding number is above one half), and the depth is the distance to the nearest point of the
  closed surface. Palms, soles and the jaw are open one-sided patches, where "behind" is not
  "inside", so they are left out.
- **jitter**: per target and frame, |p[t+1] - 2 p[t] + p[t-1]|, the second difference of its
  position.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..model.pose import BodyPose
from ..model.surface import KIND_CAPSULE, KIND_FLOOR, KIND_SPHERE, ClosestPoints, PosedSurface
from .egocentric import EgocentricMap, Encoding

Array = NDArray[np.float64]

CONTACT_DISTANCE = 0.01
"""Metres: a target this close to an element (either side) is in contact with it."""


@dataclass(frozen=True, eq=False)
class SolveDetail:
    """What a batch solve computed on the way, for quality reports (F frames): the performer's
    pose, its target points (F, P, 3) and encoding, the avatar's raw (baseline) and final
    poses, and the decoded targets (F, P, 3)."""

    user: BodyPose
    user_targets: Array
    encoding: Encoding
    raw: BodyPose
    avatar: BodyPose
    decoded: Array


@dataclass(frozen=True)
class Stats:
    """Summary of a set of values in millimetres; ``count`` values (0: all fields 0)."""

    median: float
    p95: float
    max: float
    count: int

    @classmethod
    def of(cls, values_m: Array) -> Stats:
        v = np.asarray(values_m, dtype=np.float64).ravel() * 1000.0
        v = v[np.isfinite(v)]
        if v.size == 0:
            return cls(0.0, 0.0, 0.0, 0)
        return cls(float(np.median(v)), float(np.percentile(v, 95)), float(v.max()), int(v.size))


@dataclass(frozen=True)
class SideReport:
    """Figures for one pose set (retargeted or baseline): ``contact_gap`` how far each source
    contact moved, |avatar distance - performer distance| to the same element point;
    ``contact_distance`` the avatar's distance itself."""

    contact_gap: Stats
    contact_distance: Stats
    contact_frames: int
    penetration: Stats
    jitter: Stats


@dataclass(frozen=True)
class QualityReport:
    """The retargeted and baseline figures of one solve, and the per-frame arrays behind them:
    ``gap`` and ``baseline_gap`` (F, P) the avatar's distance to each contact's element point,
    ``source_gap`` (F, P) the performer's own, metres (NaN where no contact), ``contact``
    (F, P) the element index of each source contact (-1: none), ``penetration`` and
    ``baseline_penetration`` (F,) metres, ``source_penetration`` (F,) the performer's own."""

    retargeted: SideReport
    baseline: SideReport
    frames: int
    gap: Array
    baseline_gap: Array
    source_gap: Array
    contact: NDArray[np.int64]
    penetration: Array
    baseline_penetration: Array
    source_penetration: Array

    def to_json(self, frames_per_s: float | None = None) -> dict[str, Any]:
        """The report's JSON document (the ``solve --report`` file)."""
        def gap(side: SideReport) -> dict[str, float | int]:
            s = side.contact_gap
            return {"median": s.median, "p95": s.p95, "max": s.max,
                    "frames": side.contact_frames, "samples": s.count}

        def distance(stats: Stats) -> dict[str, float]:
            return {"median": stats.median, "p95": stats.p95, "max": stats.max}

        def pen(side: SideReport) -> dict[str, float]:
            return {"p95": side.penetration.p95, "max": side.penetration.max}

        out: dict[str, Any] = {
            "frames": self.frames,
            "contact_gap_mm": gap(self.retargeted),
            "baseline_contact_gap_mm": gap(self.baseline),
            "contact_distance_mm": distance(self.retargeted.contact_distance),
            "baseline_contact_distance_mm": distance(self.baseline.contact_distance),
            "source_contact_distance_mm": distance(Stats.of(
                self.source_gap[self.contact >= 0])),
            "penetration_mm": pen(self.retargeted),
            "baseline_penetration_mm": pen(self.baseline),
            "source_penetration_mm": {"p95": Stats.of(self.source_penetration).p95,
                                      "max": Stats.of(self.source_penetration).max},
            "jitter_mm": {"median": self.retargeted.jitter.median,
                          "p95": self.retargeted.jitter.p95},
            "baseline_jitter_mm": {"median": self.baseline.jitter.median,
                                   "p95": self.baseline.jitter.p95},
        }
        if frames_per_s is not None:
            out["frames_per_s"] = float(frames_per_s)
        return out


def source_contacts(ego: EgocentricMap, user: BodyPose, user_targets: Array
                    ) -> tuple[NDArray[np.int64], Array, Array]:
    """Element index (F, P) of each target's source contact (-1: none), the element
    parameters (F, P, 4) of the contact point and the performer's own distance (F, P) to it
    (NaN where there is no contact)."""
    res = ego.source_elements.at_pose(user).closest(user_targets)
    dist = np.abs(res.distances)
    eligible = ego.active & (ego.kinds != KIND_FLOOR)
    dist = np.where(eligible, dist, np.inf)
    nearest = np.argmin(dist, axis=-1)
    best = np.take_along_axis(dist, nearest[..., None], axis=-1)[..., 0]
    contact = np.where(best < CONTACT_DISTANCE, nearest, -1)
    params = np.take_along_axis(res.parameters, nearest[..., None, None], axis=-2)[..., 0, :]
    return contact, params, np.where(contact >= 0, best, np.nan)


def contact_gaps(ego: EgocentricMap, avatar: BodyPose, contact: NDArray[np.int64],
                 params: Array) -> Array:
    """Distance (F, P) on ``avatar`` from each target to its contact's element point (NaN where
    there is no contact)."""
    targets = ego.destination_targets.positions(avatar)
    posed = ego.destination_elements.at_pose(avatar)
    e = len(ego.names)
    grid = np.zeros((*params.shape[:-1], e, 4))
    np.put_along_axis(grid, np.maximum(contact, 0)[..., None, None],
                      params[..., None, :], axis=-2)
    points = posed.points_from_parameters(grid)
    point = np.take_along_axis(points, np.maximum(contact, 0)[..., None, None], axis=-2)[..., 0, :]
    gap = np.linalg.norm(targets - point, axis=-1)
    return np.where(contact >= 0, gap, np.nan)


def source_penetration_depths(ego: EgocentricMap, user: BodyPose, targets: Array) -> Array:
    """Deepest penetration (F,) of the performer's own targets into its closed elements: what
    the input itself has (tracking and calibration error), to read the avatar's against."""
    posed = ego.source_elements.at_pose(user)
    return _deepest(ego, posed, targets, posed.closest(targets))


def penetration_depths(ego: EgocentricMap, avatar: BodyPose) -> Array:
    """Deepest penetration (F,) of any target into the avatar's closed elements (metres)."""
    targets = ego.destination_targets.positions(avatar)
    posed = ego.destination_elements.at_pose(avatar)
    return _deepest(ego, posed, targets, posed.closest(targets))


def _deepest(ego: EgocentricMap, posed: PosedSurface, targets: Array, res: ClosestPoints
             ) -> Array:
    """Deepest penetration (F,) of targets (F, P, 3) into the closed elements of ``posed`` (the
    source's or the destination's), from their closest points ``res`` on every element."""
    d = res.distances
    kinds = ego.kinds
    solid = ego.active & ((kinds == KIND_CAPSULE) | (kinds == KIND_SPHERE)
                          | (kinds == KIND_FLOOR))
    depth = np.where(solid, np.maximum(-d, 0.0), 0.0).max(axis=-1)
    shell = posed.elements.torso_shell
    if shell is not None:
        torso = ego.torso_faces
        inside, _ = shell.penetration(posed, targets, d[..., torso], res.points[..., torso, :])
        allowed = ego.active[:, torso].any(axis=-1)
        depth = np.maximum(depth, np.where(allowed, inside, 0.0))
    return depth.max(axis=-1)


def jitter(positions: Array) -> Array:
    """|p[t+1] - 2 p[t] + p[t-1]| (F - 2, P) of positions (F, P, 3)."""
    if len(positions) < 3:
        return np.zeros((0, positions.shape[1]))
    return np.linalg.norm(positions[2:] - 2.0 * positions[1:-1] + positions[:-2], axis=-1)


def quality_report(ego: EgocentricMap, details: Sequence[SolveDetail]) -> QualityReport:
    """The report over the chunks of one solve (in order)."""
    parts: dict[str, list[Array]] = {k: [] for k in ("contact", "source", "gap", "base_gap",
                                                     "pen", "base_pen", "source_pen", "final",
                                                     "raw")}
    for d in details:
        contact, params, source = source_contacts(ego, d.user, d.user_targets)
        parts["contact"].append(contact)
        parts["source"].append(source)
        parts["gap"].append(contact_gaps(ego, d.avatar, contact, params))
        parts["base_gap"].append(contact_gaps(ego, d.raw, contact, params))
        parts["pen"].append(penetration_depths(ego, d.avatar))
        parts["base_pen"].append(penetration_depths(ego, d.raw))
        parts["final"].append(ego.destination_targets.positions(d.avatar))
        parts["raw"].append(ego.destination_targets.positions(d.raw))
        parts["source_pen"].append(source_penetration_depths(ego, d.user, d.user_targets))
    p = len(ego.targets)
    if not details:
        empty = np.zeros((0, p))
        none = np.zeros((0, p), dtype=np.int64)
        side = _side(empty, empty, none, np.zeros(0), np.zeros((0, p, 3)))
        return QualityReport(side, side, 0, empty, empty, empty, none, np.zeros(0),
                             np.zeros(0), np.zeros(0))
    a = {k: np.concatenate(v) for k, v in parts.items()}
    return QualityReport(_side(a["gap"], a["source"], a["contact"], a["pen"], a["final"]),
                         _side(a["base_gap"], a["source"], a["contact"], a["base_pen"],
                               a["raw"]),
                         len(a["contact"]), a["gap"], a["base_gap"], a["source"],
                         a["contact"], a["pen"], a["base_pen"], a["source_pen"])


def _side(gap: Array, source: Array, contact: NDArray[np.int64], pen: Array,
          positions: Array) -> SideReport:
    held = contact >= 0
    return SideReport(Stats.of(np.abs(gap[held] - source[held])), Stats.of(gap[held]),
                      int(np.sum(held.any(axis=-1))), Stats.of(pen), Stats.of(jitter(positions)))
