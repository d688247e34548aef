"""Headless retargeting of one take onto one avatar file: the ``retarget`` command's job.

:func:`retarget_file` loads the avatar (.blend, .glb/.gltf, .fbx, .vrm), uses the avatar
profile stored on its armature or calibrates it on the fly, retargets the take, bakes it into a
new action on an NLA strip named after the take, saves the scene as a .blend and, if asked,
writes the report (the solver's quality fields plus what was done and how long it took).
The ``batch`` command runs many of these in a pool of processes (``production/jobs.py``).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import bpy
import numpy as np

from ..core.formats.files import write_text_atomically
from ..core.formats.profiles import UserProfile, load_user_profile
from ..core.formats.take import Take, read_take
from ..production.jobs import parse_avatar_spec

__all__ = ["parse_avatar_spec", "retarget_file"]

logger = logging.getLogger(__name__)


def retarget_file(user_path: Path, avatar_spec: str, take_path: Path, out_blend: Path,
                  report_path: Path | None = None, reduce_degrees: float = 0.0,
                  say: Callable[[str], None] = lambda line: None,
                  bone_map: Path | None = None, resample: bool = True,
                  skin: bool = False) -> dict:
    """Retarget ``take_path`` onto the avatar of ``avatar_spec`` and save ``out_blend``;
    returns the report document (also written to ``report_path``). With ``bone_map``, a bone
    map file, the avatar is mapped as that file says and calibrated afresh. ``resample`` keys
    the scene's whole frames (else the take's own samples, see ``bake.bake_frames``); ``skin``
    the opt-in skin keep-out (``RetargetSolver``'s)."""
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
                                report_path, reduce_degrees, say, start, bone_map, resample,
                                skin)


def _retarget_loaded(user: UserProfile, take: Take, take_path: Path, file: Path,
                     armature_name: str | None, out_blend: Path, report_path: Path | None,
                     reduce_degrees: float, say: Callable[[str], None], start: float,
                     bone_map: Path | None = None, resample: bool = True,
                     skin: bool = False) -> dict:
    from ..core.compiled import kernels_cached, running_compiled
    from ..core.retarget.metrics import quality_report, skin_inputs
    from ..production.solving import build_solver
    from .avatar_ops import (
        calibrate_armature,
        open_avatar_file,
        pick_armature,
        stored_avatar_profile,
    )
    from .bake import bake_frames
    from .skin_check import measure_shown

    open_avatar_file(file)
    armature = pick_armature(armature_name)
    profile = stored_avatar_profile(armature)
    if bone_map is not None:
        from .rig_mapping import apply_bone_map_file

        apply_bone_map_file(armature, bone_map, require_complete=True)
        say(f"{armature.name}: mapped with {bone_map}; calibrating it")
        profile = None
    calibrated_now = profile is None
    if profile is None:
        if bone_map is None:
            say(f"{armature.name}: no avatar profile stored; calibrating it")
        profile = calibrate_armature(armature)[0].profile
    from .control_rig import check_keys_move_the_mesh

    check_keys_move_the_mesh(armature, profile.rig.bone_map)  # before the solve, not after
    say(f"retargeting {len(take)} frames of {take_path.name} onto {armature.name}")
    if running_compiled() and not kernels_cached():
        say("compiling the solver's kernels first (once per machine and version: about a "
            "minute; later runs load them in a second or two)")
    solver = build_solver(user, profile, skin=skin)
    t0 = time.perf_counter()
    last = [-1.0]

    def progress(done: int, total: int) -> None:
        if done == total or done / total - last[0] >= 0.25:
            last[0] = done / total
            say(f"  solved {done}/{total} frames")

    solved, details = solver.solve_with_detail(take, progress)
    solve_s = time.perf_counter() - t0
    report = quality_report(solver.ego, details, profile)
    doc = report.to_json(len(take) / max(solve_s, 1e-9))
    bake = bake_frames(armature, profile, solved, take_path.stem,
                       reduce_degrees=reduce_degrees, resample=resample)
    if profile.skin is not None:
        _, target_bones, element_bones = skin_inputs(solver.ego, profile)
        fps = float(bpy.context.scene.render.fps) / float(bpy.context.scene.render.fps_base)
        doc["shown"] = measure_shown(armature, profile, solved.times,
                                     np.concatenate([d.avatar.frames for d in details]),
                                     report.contact, element_bones, target_bones,
                                     bake.frame_start, fps)
    if bake.pushed_down:
        say(f"{armature.name}: its action {bake.pushed_down!r} now waits on a muted NLA track")
    out_blend.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(out_blend.resolve()), check_existing=False)
    doc.update({
        "take": str(take_path), "avatar": str(file), "armature": armature.name,
        "user": user.name, "calibrated_avatar": calibrated_now, "action": bake.action,
        "nla_strip": bake.strip, "pushed_down_action": bake.pushed_down,
        "frame_start": bake.frame_start, "frame_end": bake.frame_end,
        "keys": bake.keys, "held_frames": int(solved.held.sum()), "solve_s": solve_s,
        "bake_s": bake.seconds, "seconds": time.perf_counter() - start, "out": str(out_blend),
        "skin_keep_out": solver.skin_kept_out,
    })
    _write_report(report_path, doc)
    say(f"wrote {out_blend} (action {bake.action!r}, {doc['measured_on']} contact gap median "
        f"{doc['contact_gap_mm']['median']:.1f} mm, baseline "
        f"{doc['baseline_contact_gap_mm']['median']:.1f} mm)")
    return doc


def _write_report(report_path: Path | None, doc: dict) -> None:
    if report_path is not None:
        report_path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomically(report_path, json.dumps(doc, indent=1))


def retarget_clip_file(source_spec: str, avatar_spec: str, out_blend: Path,
                       report_path: Path | None = None, reduce_degrees: float = 0.0,
                       say: Callable[[str], None] = lambda line: None,
                       source_profile: Path | None = None, fps: float | str | None = "scene",
                       frame_range: tuple[int, int | None] | None = None,
                       skin: bool = False) -> dict:
    """Retarget a mocap clip (``CLIP``, see ``production.clips``) onto the avatar of
    ``avatar_spec`` and save ``out_blend``; ``fps`` is ``"scene"`` (the avatar file's scene
    rate, so every solved pose lands on a scene frame), None (the clip's own) or a number;
    ``skin`` the opt-in skin keep-out. After the bake the evaluated mesh is measured at the
    contact frames (``shown``, as for a take). Returns the report document (also written to
    ``report_path``)."""
    from ..core.retarget.metrics import skin_inputs
    from ..production.clips import (
        clip_quality,
        clip_report,
        clip_source,
        load_clip_source,
        solve_clip,
    )
    from . import registration
    from .avatar_ops import (
        calibrate_armature,
        open_avatar_file,
        pick_armature,
        stored_avatar_profile,
    )
    from .bake import bake_frames, scene_fps
    from .clip_sources import read_source_clip
    from .skin_check import measure_shown

    start = time.perf_counter()
    if out_blend.suffix.lower() != ".blend":
        raise ValueError(f"--out {out_blend}: expected a .blend file to write")
    file, armature_name = parse_avatar_spec(avatar_spec)
    with registration.extension_registered():
        # a clip that Blender reads is read first: opening the avatar replaces its file
        clip_file, scene_clip = read_source_clip(source_spec)
        open_avatar_file(file)
        armature = pick_armature(armature_name)
        profile = stored_avatar_profile(armature)
        calibrated_now = profile is None
        if profile is None:
            say(f"{armature.name}: no avatar profile stored; calibrating it")
            profile = calibrate_armature(armature)[0].profile
        rate = float(scene_fps(bpy.context.scene)) if fps == "scene" else fps
        if scene_clip is None:
            source = load_clip_source(source_spec, source_profile, rate, frame_range)
        else:
            source = clip_source(scene_clip.clip, clip_file.stem, str(clip_file),
                                 source_profile, rate, frame_range, scene_clip.character,
                                 scene_clip.not_calibrated)
        say(f"retargeting {len(source)} frames of {source.name} ({source.rate:.4g} frames/s) "
            f"onto {armature.name}; source body: {source.body['body']}")
        t0 = time.perf_counter()
        solver, solved, details, solve_fps = solve_clip(
            source, profile, lambda done, total: None, skin=skin)
        solve_s = time.perf_counter() - t0
        report = clip_quality(solver, details, profile)
        doc = clip_report(solver, report, source, solve_fps, int(solved.held.sum()))
        bake = bake_frames(armature, profile, solved, source.name,
                           reduce_degrees=reduce_degrees, resample=fps == "scene")
        if profile.skin is not None:
            _, target_bones, element_bones = skin_inputs(solver.ego, profile)
            doc["shown"] = measure_shown(armature, profile, solved.times,
                                         np.concatenate([d.avatar.frames for d in details]),
                                         report.contact, element_bones, target_bones,
                                         bake.frame_start, float(scene_fps(bpy.context.scene)))
        out_blend.parent.mkdir(parents=True, exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=str(out_blend.resolve()), check_existing=False)
        doc.update({
            "armature": armature.name, "action": bake.action, "nla_strip": bake.strip,
            "pushed_down_action": bake.pushed_down, "frame_start": bake.frame_start,
            "frame_end": bake.frame_end, "keys": bake.keys,
            "held_frames": int(solved.held.sum()), "solve_s": solve_s, "bake_s": bake.seconds,
            "seconds": time.perf_counter() - start, "out": str(out_blend),
            "calibrated_avatar": calibrated_now, "avatar": str(file),
        })
        doc["source"] = doc.get("source", {}) | {"spec": str(source_spec)}
        _write_report(report_path, doc)
        say(f"wrote {out_blend} (action {bake.action!r})")
        return doc
