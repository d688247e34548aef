"""A mocap clip retargeted directly: its bone frames are the source poses.

``load_clip_source`` reads the clip (``core.formats``), gives it a body (the parametric body
fitted to its skeleton, ``simulation.source_body``, or a given user profile) and drives that
body with the clip (``simulation.bvh.clip_motion``): the source's BodyPose at every frame, no
trackers, no noise, no reconstruction. Fingers come from the clip's finger joints where it has
them; where it has none they rest relaxed. ``solve_clip`` runs the solver's stages from the
egocentric encoding on (``RetargetSolver.solve_poses``); ``clip_report`` is the quality
report of that solve with the source's contacts listed and the figures at the source-contact
frames beside the baseline's (the rotation copy with the root scaled by leg length, the
solver's raw pose, on the same frames). Those figures are measured on the avatar's skin (the
take path's measure, ``core.retarget.skin_metrics``) where its profile has one; the figures on
the solver's surface elements stay beside them under ``proxy``.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ..core.formats.clip import ClipError, SkeletonClip
from ..core.formats.clip_files import read_clip
from ..core.formats.profiles import AvatarProfile, UserProfile, load_user_profile
from ..core.model.pose import BodyPose
from ..core.retarget import metrics
from ..core.retarget.skin_metrics import CONTACT_STRIDE, STRIDE, SkinSide
from ..core.retarget.solver import AvatarFrames, RetargetSolver
from ..simulation.bvh import clip_joints, clip_motion, resample_motion
from ..simulation.kinematics import Rig
from ..simulation.session import true_profiles
from ..simulation.source_body import fit_source_body, own_body_profile
from ..simulation.wearables import draw_wearables
from .solving import build_solver

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

CLIP_SUFFIXES = (".bvh", ".amc")
"""Clips read here; other files (:data:`SCENE_CLIP_SUFFIXES`) go through Blender's
importers (``blender.clip_sources``)."""

SCENE_CLIP_SUFFIXES = (".blend", ".fbx", ".glb", ".gltf")
"""Clip files that hold an armature's action, read through Blender."""


def is_scene_clip(file: Path) -> bool:
    """Whether the clip ``file`` (a source spec's file, :func:`parse_source_spec`) is one that
    Blender reads (:data:`SCENE_CLIP_SUFFIXES`)."""
    return file.suffix.lower() in SCENE_CLIP_SUFFIXES

NEW_PENETRATION = 0.01
"""Metres: penetration deeper than the source's own by this much, at a frame where the source
has no contact, is a new one (the issue's limit)."""


class SceneClipLike(Protocol):
    """A clip read through Blender (``blender.clip_sources.SceneClip``)."""

    clip: SkeletonClip
    character: AvatarProfile | None
    not_calibrated: str


@dataclass(frozen=True, eq=False)
class ClipSource:
    """F source poses of a clip: ``pose`` the source body's bone frames, ``times`` (F,)
    seconds from the first, ``profile`` the source body as a user profile, ``rate`` the
    frames a second of ``times``, ``source_rate`` the file's, ``first`` the first source
    frame used, and ``body`` what the report says of the body."""

    name: str
    path: str
    profile: UserProfile
    pose: BodyPose
    times: Array
    rate: float
    source_rate: float
    first: int
    body: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.times)


def parse_source_spec(spec: str) -> tuple[Path, str | None]:
    """``CLIP[:ACTION]`` -> (file, action or None); a path that exists is taken whole."""
    if Path(spec).exists() or ":" not in spec or ".asf:" in spec.lower():
        return Path(spec), None
    file, action = spec.rsplit(":", 1)
    return Path(file), (action or None)


def parse_range(text: str | None) -> tuple[int, int | None] | None:
    """``A:B`` -> (A, B): source frames A up to B (not included), counted from 0; either
    may be left out (``:300``, ``120:``)."""
    if text is None:
        return None
    first, sep, last = text.partition(":")
    try:
        a = int(first) if first.strip() else 0
        b = int(last) if last.strip() else None
    except ValueError:
        a, b, sep = -1, None, ""
    if not sep or a < 0 or (b is not None and b <= a):
        raise ClipError(f"range '{text}': expected A:B, source frames A up to B (0 <= A < B)")
    return a, b


def parse_fps(text: str | None) -> float | str | None:
    """``source`` (None), ``scene`` or a number of frames a second."""
    if text is None or text == "source":
        return None
    if text == "scene":
        return "scene"
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and 1.0 <= value <= 1000.0):
        raise ClipError(f"--fps '{text}': expected scene, source or 1 to 1000 frames a second")
    return value


def load_clip_source(spec: str | os.PathLike[str], source_profile: str | os.PathLike[str]
                     | None = None, fps: float | None = None,
                     frame_range: tuple[int, int | None] | None = None,
                     unit: str | None = None, source_rate: float | None = None) -> ClipSource:
    """The clip's source poses (see the module docstring): ``fps`` resamples them (None: the
    clip's own rate), ``frame_range`` picks source frames (:func:`parse_range`), ``unit`` and
    ``source_rate`` override the file's (``core.formats.clip.read_clip``)."""
    path, action = parse_source_spec(os.fspath(spec))
    if action is not None:
        raise ClipError(f"{path}: a {path.suffix or 'clip'} file has one motion; an action "
                        f"('{action}') is named only for .blend, .fbx and glTF sources")
    if path.suffix.lower() not in CLIP_SUFFIXES and ".asf:" not in os.fspath(spec).lower():
        raise ClipError(f"{path}: expected a .bvh or an .amc clip here (.fbx, .glb, .gltf "
                        "and .blend sources are read through Blender)")
    clip = read_clip(os.fspath(spec), unit, source_rate)
    return clip_source(clip, path.stem, str(path), source_profile, fps, frame_range)


def clip_source(clip: SkeletonClip, name: str, path: str,
                source_profile: str | os.PathLike[str] | None = None, fps: float | None = None,
                frame_range: tuple[int, int | None] | None = None,
                character: AvatarProfile | None = None, not_calibrated: str = ""
                ) -> ClipSource:
    """The source poses of a clip already read (a file's, or an armature's action read in
    Blender); see :func:`load_clip_source`. The source's body: ``source_profile`` where given,
    else ``character`` (the skinned character that plays the clip, calibrated as an avatar),
    else the parametric body fitted to the clip's skeleton (``not_calibrated``: why a skinned
    character was not used, for the report)."""
    joints = clip_joints(clip)
    if source_profile is not None:
        profile = load_user_profile(source_profile)
        body = {"body": "user profile", "profile": str(source_profile), "name": profile.name}
    elif character is not None:
        profile = own_body_profile(character)
        body = {"body": "the clip character's own calibration (its skin)",
                "armature": character.rig.armature, "rig": character.rig.preset,
                "skin_vertices": 0 if character.skin is None else len(character.skin.skin
                                                                       .rest)}
    else:
        fit = fit_source_body(clip, joints, name)
        wearables = draw_wearables(fit.performer, np.random.default_rng(0))
        profile = true_profiles(fit.performer, wearables)[0]
        body = fit.as_json()
        if not_calibrated:
            body["not_calibrated"] = not_calibrated
    skeleton = profile.body.skeleton
    rig = Rig(skeleton)
    local, root = clip_motion(skeleton, rig, clip, joints)
    first, last = (0, None) if frame_range is None else frame_range
    if first >= len(clip):
        raise ClipError(f"{path}: range starts at frame {first}; the clip has {len(clip)}")
    local, root = local[first:last], root[first:last]
    times = np.arange(len(root)) * clip.frame_time
    rate = clip.rate
    if fps is not None and abs(fps - clip.rate) > 1e-6 * clip.rate and len(root) > 1:
        local, root = resample_motion(local, root, times, fps)
        times, rate = np.arange(len(root)) / fps, float(fps)
    pose = rig.pose(local, root)
    log.info("%s: %d source frames at %.4g frames/s (from frame %d of %d at %.4g)", path,
             len(root), rate, first, len(clip), clip.rate)
    return ClipSource(name, path, profile, pose, times, float(rate), clip.rate, first, body)


def solve_clip(source: ClipSource, avatar: AvatarProfile,
               progress: Callable[[int, int], None] | None = None, detail: bool = True,
               skin: bool = False
               ) -> tuple[RetargetSolver, AvatarFrames, list[metrics.SolveDetail], float]:
    """The clip's avatar poses: (solver, frames, per-chunk details, frames a second);
    ``skin`` keeps the hands and forearms out of the avatar's skin too (the opt-in stage of
    ``RetargetSolver``, not for a Rigify rig)."""
    solver = build_solver(source.profile, avatar, skin=skin)
    t0 = time.perf_counter()
    frames, details = solver.solve_poses(source.pose, source.times, progress, detail)
    elapsed = time.perf_counter() - t0
    return solver, frames, details, len(source) / elapsed if elapsed > 0 else float("inf")


def source_contact_list(report: metrics.QualityReport, solver: RetargetSolver, source: ClipSource
                        ) -> list[dict[str, Any]]:
    """Each run of frames where a target touches one element of the source body: the pair,
    its frames (first and last, as the clip file numbers them from 0) and the source's own gap
    (median and largest, mm)."""
    def clip_frame(k: int) -> int:
        return int(source.first + round(source.times[k] * source.source_rate))

    targets = [t.name for t in solver.ego.targets]
    names = solver.ego.names
    out = []
    contact = report.contact
    for p in range(contact.shape[1]):
        column = contact[:, p]
        edges = np.flatnonzero(np.diff(np.concatenate([[-1], column, [-1]])) != 0)
        for a, b in pairwise(edges):
            if column[a] < 0:
                continue
            gap = report.source_gap[a:b, p] * 1000.0
            out.append({"target": targets[p], "element": names[column[a]],
                        "frames": [clip_frame(a), clip_frame(b - 1)],
                        "source_gap_mm": {"median": float(np.median(gap)),
                                          "max": float(gap.max())}})
    return sorted(out, key=lambda c: (c["frames"][0], c["target"]))


def contact_frame_figures(report: metrics.QualityReport) -> dict[str, Any]:
    """The figures the issue judges by: at frames where the source has a contact (gap under
    1 cm on the source body), the avatar's skin gap at each contact and its skin penetration
    at those frames, retargeted and baseline; where the source has none, skin penetration
    deeper than the source's own by :data:`NEW_PENETRATION` (the source body's skin is its
    surface elements). The proxy figures (on the avatar's surface elements, every frame) stay
    under ``proxy``; without the avatar's skin they are the main ones, with a note saying so."""
    held = report.contact >= 0
    frames = held.any(axis=-1)
    out: dict[str, Any] = {"contact_frames": int(frames.sum()), "frames": len(frames),
                           "contact_distance_m": metrics.CONTACT_DISTANCE}
    if report.skin is not None and report.baseline_skin is not None:
        out.update({"measured_on": "skin",
                    "retargeted": _skin_at(report.skin, frames),
                    "baseline": _skin_at(report.baseline_skin, frames),
                    "new_penetration": _new(report.skin.penetration, report, frames),
                    "baseline_new_penetration": _new(report.baseline_skin.penetration,
                                                     report, frames)})
    proxy = _proxy_at(report, held, frames)
    if report.skin is None:
        out.update({"measured_on": "proxy", "note": NO_SKIN, **proxy})
    out["proxy"] = proxy
    return out


NO_SKIN = ("the avatar profile has no skin, so these are the proxy figures (the solver's "
           "surface elements); recalibrate the avatar (calibrate-avatar) to measure its skin")


def _skin_at(side: SkinSide, frames: NDArray[np.bool_]) -> dict[str, Any]:
    """A skin side's figures over the source-contact ``frames`` (F,) that were measured."""
    at = SkinSide(side.gap[frames], side.penetration[frames], side.inside[frames])
    return at.to_json()


def _new(pen: Array, report: metrics.QualityReport, frames: NDArray[np.bool_]
         ) -> dict[str, Any]:
    """Penetration ``pen`` (F,) (NaN where not measured) deeper than the source's own at the
    frames without a source contact."""
    rows = ~frames & np.isfinite(pen)
    extra = np.maximum(pen[rows] - report.source_penetration[rows], 0.0)
    return {"max_mm": float(extra.max() * 1000.0) if extra.size else 0.0,
            "frames_over_10_mm": int(np.sum(extra > NEW_PENETRATION)),
            "frames_measured": int(rows.sum())}


def _proxy_at(report: metrics.QualityReport, held: NDArray[np.bool_],
              frames: NDArray[np.bool_]) -> dict[str, Any]:
    """The same figures on the solver's surface elements (every frame)."""
    def side(gap: Array, pen: Array) -> dict[str, Any]:
        g = metrics.Stats.of(gap[held])
        p = metrics.Stats.of(pen[frames])
        return {"contact_gap_mm": {"median": g.median, "p95": g.p95, "max": g.max,
                                   "samples": g.count},
                "penetration_mm": {"p95": p.p95, "max": p.max}}

    return {"retargeted": side(report.gap, report.penetration),
            "baseline": side(report.baseline_gap, report.baseline_penetration),
            "new_penetration": _new(report.penetration, report, frames),
            "baseline_new_penetration": _new(report.baseline_penetration, report, frames)}


def clip_quality(solver: RetargetSolver, details: list[metrics.SolveDetail],
                 avatar: AvatarProfile, strides: tuple[int, int] = (CONTACT_STRIDE, STRIDE)
                 ) -> metrics.QualityReport:
    """The quality report of a clip's solve, measured on ``avatar``'s skin where its profile
    has one (as a take's, ``metrics.quality_report``): frames with a source contact one in
    ``strides[0]``, the others one in ``strides[1]``."""
    if avatar.skin is None:
        log.warning("%s: %s", avatar.name, NO_SKIN)
    return metrics.quality_report(solver.ego, details, avatar, strides[1], strides[0])


def clip_report(solver: RetargetSolver, report: metrics.QualityReport, source: ClipSource,
                frames_per_s: float, held: int,
                strides: tuple[int, int] = (CONTACT_STRIDE, STRIDE)) -> dict[str, Any]:
    """The report document of a clip's solve (the ``solve --report`` fields and more), from
    its quality report (:func:`clip_quality`, measured with ``strides``)."""
    doc = report.to_json(frames_per_s)
    skin = report.skin is not None
    doc.update({
        "held_frames": held,
        "source": {"file": source.path, "frames": len(source), "rate": source.rate,
                   "source_rate": source.source_rate, "first_frame": source.first},
        "source_body": source.body,
        "at_source_contacts": contact_frame_figures(report),
        "source_contacts": source_contact_list(report, solver, source),
        "skin_keep_out": solver.skin_kept_out,
        "measure": ("the avatar's skin (the profile's skinned mesh, frames with a source "
                    f"contact one in {strides[0]}, the others one in {strides[1]}); the "
                    "source's contacts on its surface elements; proxy: the avatar's surface "
                    "elements (capsules, sphere, crude meshes)") if skin else NO_SKIN,
    })
    return doc


def solve_clip_files(source_spec: str, avatar_path: str, out_path: str,
                     report_path: str | None = None, source_profile: str | None = None,
                     fps: float | None = None, frame_range: tuple[int, int | None] | None = None,
                     progress: Callable[[int, int], None] | None = None,
                     clip: SceneClipLike | None = None, skin: bool = False
                     ) -> dict[str, Any]:
    """``solve --source``: the clip onto an avatar profile, the poses written as
    ``RetargetSolver``'s ``solve --take`` writes them, the report if asked. ``clip``: the
    source already read through Blender (``blender.clip_sources.SceneClip``: its clip and
    character), else the clip file is read here; ``skin`` the opt-in skin keep-out
    (:func:`solve_clip`)."""
    from ..core.formats.profiles import load_avatar_profile
    from ..core.retarget.take_files import write_json, write_poses

    avatar = load_avatar_profile(avatar_path)
    if clip is None:
        source = load_clip_source(source_spec, source_profile, fps, frame_range)
    else:
        path = parse_source_spec(source_spec)[0]
        source = clip_source(clip.clip, path.stem, str(path), source_profile, fps,
                             frame_range, clip.character, clip.not_calibrated)
    solver, frames, details, fps_solved = solve_clip(source, avatar, progress,
                                                     detail=report_path is not None, skin=skin)
    write_poses(out_path, frames, avatar)
    doc: dict[str, Any] = {"frames": len(frames.times), "frames_per_s": fps_solved,
                           "held_frames": int(frames.held.sum()), "source_body": source.body}
    if report_path is not None:
        doc = clip_report(solver, clip_quality(solver, details, avatar), source, fps_solved,
                          int(frames.held.sum()))
        doc["avatar"] = avatar.name
        write_json(report_path, doc)
    return doc
