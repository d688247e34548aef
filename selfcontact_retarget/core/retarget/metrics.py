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

Those are the solver's own figures, on its elements (the *proxy* figures). Where the avatar
profile has its skin, the report's main figures are measured on the skin instead
(:mod:`.skin_metrics`), and the proxy figures stay under ``proxy``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..formats.profiles import AvatarProfile
from ..model.pose import BodyPose
from ..model.surface import KIND_CAPSULE, KIND_FLOOR, KIND_SPHERE, ClosestPoints, PosedSurface
from .egocentric import EgocentricMap, Encoding
from .skin_metrics import (
    CONTACT_STRIDE,
    STRIDE,
    SkinMeter,
    SkinSide,
    measure_skin,
    scripted_contact_figures,
    toucher_bone,
)
from .stats import Stats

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
    skin: SkinSide | None = None
    baseline_skin: SkinSide | None = None

    def to_json(self, frames_per_s: float | None = None) -> dict[str, Any]:
        """The report's JSON document (the ``solve --report`` file): the skin figures where
        the avatar has its skin (``measured_on`` says which), the proxy ones under
        ``proxy``."""
        proxy = self._proxy_json()
        out: dict[str, Any] = {"frames": self.frames}
        if self.skin is not None and self.baseline_skin is not None:
            ours, base = self.skin.to_json(), self.baseline_skin.to_json()
            out.update({"measured_on": "skin",
                        "contact_gap_mm": ours["contact_gap_mm"],
                        "baseline_contact_gap_mm": base["contact_gap_mm"],
                        "penetration_mm": ours["penetration_mm"],
                        "baseline_penetration_mm": base["penetration_mm"],
                        "penetration_ratio": ours["penetration_ratio"],
                        "baseline_penetration_ratio": base["penetration_ratio"]})
        else:
            out.update({"measured_on": "proxy",
                        **{k: v for k, v in proxy.items() if k != "frames"}})
        out["jitter_mm"] = proxy["jitter_mm"]
        out["baseline_jitter_mm"] = proxy["baseline_jitter_mm"]
        out["proxy"] = proxy
        if frames_per_s is not None:
            out["frames_per_s"] = float(frames_per_s)
        return out

    def _proxy_json(self) -> dict[str, Any]:
        """The figures on the solver's elements."""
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


def quality_report(ego: EgocentricMap, details: Sequence[SolveDetail],
                   avatar: AvatarProfile | None = None, stride: int = STRIDE,
                   contact_stride: int = CONTACT_STRIDE) -> QualityReport:
    """The report over the chunks of one solve (in order); with ``avatar``'s skin, measured on
    it too (frames without a source contact one in ``stride``, those with one in
    ``contact_stride``)."""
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
    skin = baseline_skin = None
    if avatar is not None and avatar.skin is not None:
        skin, baseline_skin = skin_sides(ego, avatar, details, parts["contact"], stride,
                                         contact_stride)
    return QualityReport(_side(a["gap"], a["source"], a["contact"], a["pen"], a["final"]),
                         _side(a["base_gap"], a["source"], a["contact"], a["base_pen"],
                               a["raw"]),
                         len(a["contact"]), a["gap"], a["base_gap"], a["source"],
                         a["contact"], a["pen"], a["base_pen"], a["source_pen"], skin,
                         baseline_skin)


def skin_sides(ego: EgocentricMap, avatar: AvatarProfile, details: Sequence[SolveDetail],
               contacts: Sequence[NDArray[np.int64]], stride: int = STRIDE,
               contact_stride: int = CONTACT_STRIDE) -> tuple[SkinSide, SkinSide]:
    """The skin figures of the retargeted poses and of the baseline's, for the source
    contacts of each chunk (``contacts``, (F, P) each)."""
    meter, target_bones, element_bones = skin_inputs(ego, avatar)
    sides = []
    for pose in ("avatar", "raw"):
        parts = [measure_skin(meter, getattr(d, pose).frames, c, element_bones, target_bones,
                              stride, contact_stride)
                 for d, c in zip(details, contacts, strict=True)]
        sides.append(SkinSide(*(np.concatenate([getattr(p, k) for p in parts])
                                for k in ("gap", "penetration", "inside"))))
    return sides[0], sides[1]


def _side(gap: Array, source: Array, contact: NDArray[np.int64], pen: Array,
          positions: Array) -> SideReport:
    held = contact >= 0
    return SideReport(Stats.of(np.abs(gap[held] - source[held])), Stats.of(gap[held]),
                      int(np.sum(held.any(axis=-1))), Stats.of(pen), Stats.of(jitter(positions)))


def skin_inputs(ego: EgocentricMap, avatar: AvatarProfile
                ) -> tuple[SkinMeter, NDArray[np.int64], NDArray[np.int64]]:
    """The skin meter of ``avatar`` and, for :func:`.skin_metrics.measure_skin`, the bone of
    each target (P,) and of each element (E,) on it (-1 for the floor)."""
    if avatar.skin is None:
        raise ValueError(f"the avatar profile of {avatar.name!r} has no skin; recalibrate it")
    topo = avatar.body.topology
    meter = SkinMeter(avatar.skin, topo, avatar.body.skeleton.rest_frames)
    target_bones = np.array([topo.bone_index[t.bone] for t in ego.targets], dtype=np.int64)
    element_bones = np.where(ego.kinds == KIND_FLOOR, -1, ego.destination_elements.bones)
    return meter, target_bones, element_bones


def scripted_contacts(ego: EgocentricMap, avatar: AvatarProfile,
                      details: Sequence[SolveDetail], times: Array,
                      contacts: Sequence[dict[str, Any]], stride: int = 6
                      ) -> list[dict[str, Any]]:
    """Per scripted contact (``name``, ``toucher``, ``element``, ``start_time``, ``end_time``,
    as the virtual performer's ``contacts.json`` lists them): over its hold (one frame in
    ``stride``), the skin gap from the toucher to the touched element's region and the
    deepest skin penetration, millimetres, for the retargeted poses and the baseline's."""
    meter, _, element_bones = skin_inputs(ego, avatar)
    topo = avatar.body.topology
    poses = {side: np.concatenate([getattr(d, side).frames for d in details])
             for side in ("avatar", "raw")}
    out = []
    for c in contacts:
        element = ego.names.index(c["element"]) if c["element"] in ego.names else -1
        if element < 0 or element_bones[element] < 0:
            continue
        rows = np.flatnonzero((times >= c["start_time"]) & (times <= c["end_time"]))[::stride]
        entry: dict[str, Any] = {"name": c["name"]}
        for side, key in (("avatar", "ours"), ("raw", "baseline")):
            gap, depth = scripted_contact_figures(
                meter, poses[side], toucher_bone(topo, c["toucher"]),
                int(meter.regions[element_bones[element]]), rows)
            g, d = Stats.of(gap), Stats.of(depth)
            entry[key] = {"gap_mm": {"median": g.median, "p95": g.p95},
                          "penetration_mm": {"p95": d.p95, "max": d.max}}
        out.append(entry)
    return out
