"""Headless retargeting of one take or clip onto one avatar file: the ``retarget`` command's job.

:func:`retarget_file` (a take) and :func:`retarget_clip_file` (a mocap clip) load the avatar
(.blend, .glb/.gltf, .fbx, .vrm), use the avatar profile stored on its armature or calibrate it
on the fly, retarget, bake the result into a new action on an NLA strip named after the take
or clip, save the scene as a .blend and, if asked, write the report (the solver's quality
fields plus what was done and how long it took). The ``batch`` command runs many of these in a
pool of processes (``production/jobs.py``).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import bpy

from ..core.formats.files import write_text_atomically
from ..core.formats.profiles import UserProfile, load_user_profile
from ..core.formats.take import Take, read_take

__all__ = ["parse_avatar_spec", "retarget_clip_file", "retarget_file"]

logger = logging.getLogger(__name__)


def parse_avatar_spec(spec: str) -> tuple[Path, str | None]:
    """``FILE[:ARMATURE]`` -> (file, armature name or None)."""
    if Path(spec).exists() or ":" not in spec:
        return Path(spec), None
    file, armature = spec.rsplit(":", 1)
    return Path(file), (armature or None)


def retarget_file(user_path: Path, avatar_spec: str, take_path: Path, out_blend: Path,
                  report_path: Path | None = None, reduce_degrees: float = 0.0,
                  say: Callable[[str], None] = lambda line: None) -> dict:
    """Retarget ``take_path`` onto the avatar of ``avatar_spec`` and save ``out_blend``;
    returns the report document (also written to ``report_path``)."""
    from . import registration

    start = time.perf_counter()
    if out_blend.suffix.lower() != ".blend":
        raise ValueError(f"--out {out_blend}: expected a .blend file to write")
    user = load_user_profile(user_path)
    take = read_take(take_path)
    if len(take) == 0:
        raise ValueError(f"{take_path}: the take has no frames to retarget")
    for problem in take.problems:
        logger.warning("%s: %s", take_path, problem)
    file, armature_name = parse_avatar_spec(avatar_spec)
    # The extension's properties hold the stored profile.
    with registration.extension_registered():
        return _retarget_loaded(user, take, take_path, file, armature_name, out_blend,
                                report_path, reduce_degrees, say, start)


def retarget_clip_file(source_spec: str, avatar_spec: str, out_blend: Path,
                       report_path: Path | None = None, reduce_degrees: float = 0.0,
                       say: Callable[[str], None] = lambda line: None,
                       source_profile: Path | None = None, fps: float | str | None = "scene",
                       frame_range: tuple[int, int | None] | None = None) -> dict:
    """Retarget a mocap clip (``CLIP``, see ``production.clips``) onto the avatar of
    ``avatar_spec`` and save ``out_blend``; ``fps`` is ``"scene"`` (the avatar file's scene
    rate, so every solved pose lands on a scene frame), None (the clip's own) or a number.
    Returns the report document (also written to ``report_path``)."""
    from ..production.clips import load_clip_source
    from . import registration

    start = time.perf_counter()
    if out_blend.suffix.lower() != ".blend":
        raise ValueError(f"--out {out_blend}: expected a .blend file to write")
    file, armature_name = parse_avatar_spec(avatar_spec)
    with registration.extension_registered():
        armature, profile, calibrated_now = _avatar_of(file, armature_name, say)
        rate = _scene_rate() if fps == "scene" else fps
        source = load_clip_source(source_spec, source_profile, rate, frame_range)
        say(f"retargeting {len(source)} frames of {source.name} ({source.rate:.4g} frames/s) "
            f"onto {armature.name}; source body: {source.body['body']}")

        def solve(progress: Callable[[int, int], None]) -> tuple:
            from ..production.clips import clip_report, solve_clip

            solver, solved, details, solve_fps = solve_clip(source, profile, progress)
            return solved, clip_report(solver, details, source, solve_fps,
                                       int(solved.held.sum()))

        doc = _solve_bake_save(armature, profile, source.name, solve, out_blend, report_path,
                               reduce_degrees, say, start)
        doc.update({"source": doc["source"] | {"spec": str(source_spec)},
                    "calibrated_avatar": calibrated_now, "avatar": str(file)})
        _write_report(report_path, doc)
        return doc


def _scene_rate() -> float:
    from .bake import scene_fps

    return float(scene_fps(bpy.context.scene))


def _avatar_of(file: Path, armature_name: str | None, say: Callable[[str], None]
               ) -> tuple[bpy.types.Object, object, bool]:
    """The avatar file opened: its armature, its profile (calibrated now when none is stored)
    and whether it was calibrated now."""
    from .avatar_ops import (
        calibrate_armature,
        open_avatar_file,
        pick_armature,
        stored_avatar_profile,
    )

    open_avatar_file(file)
    armature = pick_armature(armature_name)
    profile = stored_avatar_profile(armature)
    if profile is None:
        say(f"{armature.name}: no avatar profile stored; calibrating it")
        return armature, calibrate_armature(armature)[0].profile, True
    return armature, profile, False


def _retarget_loaded(user: UserProfile, take: Take, take_path: Path, file: Path,
                     armature_name: str | None, out_blend: Path, report_path: Path | None,
                     reduce_degrees: float, say: Callable[[str], None], start: float) -> dict:
    from ..core.retarget.metrics import quality_report
    from ..production.solving import build_solver

    armature, profile, calibrated_now = _avatar_of(file, armature_name, say)
    say(f"retargeting {len(take)} frames of {take_path.name} onto {armature.name}")
    solver = build_solver(user, profile)

    def solve(progress: Callable[[int, int], None]) -> tuple:
        t0 = time.perf_counter()
        solved, details = solver.solve_with_detail(take, progress)
        solve_s = time.perf_counter() - t0
        return solved, quality_report(solver.ego, details).to_json(
            len(take) / max(solve_s, 1e-9))

    doc = _solve_bake_save(armature, profile, take_path.stem, solve, out_blend, report_path,
                           reduce_degrees, say, start)
    doc.update({"take": str(take_path), "avatar": str(file), "user": user.name,
                "calibrated_avatar": calibrated_now})
    _write_report(report_path, doc)
    return doc


def _solve_bake_save(armature: bpy.types.Object, profile, name: str,
                     solve: Callable[[Callable[[int, int], None]], tuple], out_blend: Path,
                     report_path: Path | None, reduce_degrees: float,
                     say: Callable[[str], None], start: float) -> dict:
    """Solve (``solve(progress)`` -> (frames, report document)), bake the frames into a new
    action on an NLA strip named ``name`` (their times at the scene's rate) and save
    ``out_blend``; the report document with what was done."""
    from .bake import bake_frames

    t0 = time.perf_counter()
    last = [-1.0]

    def progress(done: int, total: int) -> None:
        if done == total or done / total - last[0] >= 0.25:
            last[0] = done / total
            say(f"  solved {done}/{total} frames")

    solved, doc = solve(progress)
    solve_s = time.perf_counter() - t0
    bake = bake_frames(armature, profile, solved, name, reduce_degrees=reduce_degrees)
    out_blend.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(out_blend.resolve()), check_existing=False)
    doc.update({
        "armature": armature.name, "action": bake.action, "nla_strip": bake.strip,
        "frame_start": bake.frame_start, "frame_end": bake.frame_end, "keys": bake.keys,
        "held_frames": int(solved.held.sum()), "solve_s": solve_s, "bake_s": bake.seconds,
        "seconds": time.perf_counter() - start, "out": str(out_blend),
    })
    say(f"wrote {out_blend} (action {bake.action!r}, contact gap median "
        f"{doc['contact_gap_mm']['median']:.1f} mm, baseline "
        f"{doc['baseline_contact_gap_mm']['median']:.1f} mm)")
    return doc


def _write_report(report_path: Path | None, doc: dict) -> None:
    if report_path is not None:
        report_path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomically(report_path, json.dumps(doc, indent=1))
