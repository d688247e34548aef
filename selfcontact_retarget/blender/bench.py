"""The Blender half of the benchmark (``bench --blender``): our bake against Blender's own path,
and a live tick with its pose write, measured in one run on the same take and avatar.

- ``bake_s``: :func:`~.bake.bake_frames` of the solved take (f-curves written with
  ``foreach_set``; the solve itself is not included);
- ``nla_bake_s``: what a Blender user would do otherwise: a source armature driven by the same
  poses, Copy Rotation (and Copy Location on the root) constraints on the target's mapped bones,
  then ``bpy.ops.nla.bake`` with visual keying over the same frames;
- ``bake_speedup``: their ratio (of the medians: five of ours and three of Blender's, taken
  in turn so that both see the same load on a shared machine). Blender's bake keys location,
  rotation and scale of every mapped bone (``nla_fcurves``, ``nla_keys``), ours the bones'
  rotations and location only where a bone moves off its parent (``blender.fcurves``,
  ``blender.keys``): the ratio is of the two ways to the same playback, not of equal work;
- ``reduce_s``: the same bake with key reduction at ``reduce_degrees`` (0.5), one after each
  of Blender's runs; ``reduce_ratio`` its median over ``bake_s``'s (the target: at most 2);
- ``live_tick_ms``: :meth:`LiveSession.tick` on the take's frames (solve, one ``foreach_set``
  of every bone's basis and one view-layer update), median and p99; ``live_write_ms`` the write
  part alone.

The avatar is the bundled average woman (.blend), the performer the virtual one with its exact
profile, the take its contact script at 90 Hz (the scene runs at 90 frames per second so both
bakes key the same frames).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ..core.formats.take import Take
from .bake import bake_frames

__all__ = ["REDUCE", "format_blender_figures", "run_blender_benchmark"]

REDUCE = 0.5
"""Degrees: the key reduction the benchmark times (as ``retarget --reduce 0.5``)."""

logger = logging.getLogger(__name__)

AVATAR = Path(__file__).resolve().parents[2] / "assets" / "avatars" / \
    "mpfb_female_average_game_engine.blend"


def _slice_take(take: Take, n: int) -> Take:
    s = slice(0, min(n, len(take)))
    return Take(take.header, take.times[s], take.poses[s], take.pose_valid[s], take.markers[s],
                take.marker_valid[s], take.curls[s], take.splays[s], take.buttons[s])


def _ms(samples: list[float]) -> dict[str, float]:
    a = np.array(samples) * 1000.0
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "samples": len(a)}


@contextlib.contextmanager
def c_output_to_stderr() -> Iterator[None]:
    """Send what Blender's C code prints to standard output ("Read blend: ...", region
    warnings) to standard error while the block runs, so that standard output carries only
    what Python prints after it (``bench --json``)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _curves_and_keys(action: bpy.types.Action) -> tuple[int, int]:
    """F-curves and keys of a layered action, all its channel bags together."""
    curves = [fc for layer in action.layers for strip in layer.strips
              for bag in strip.channelbags for fc in bag.fcurves]
    return len(curves), sum(len(fc.keyframe_points) for fc in curves)


def _nla_bake(armature: bpy.types.Object, source: bpy.types.Object, bones: list[str],
              roots: set[str], frame_start: int, frame_end: int) -> float:
    for name in bones:
        pb = armature.pose.bones[name]
        c = pb.constraints.new("COPY_ROTATION")
        c.target, c.subtarget = source, name
        if name in roots:
            c = pb.constraints.new("COPY_LOCATION")
            c.target, c.subtarget = source, name
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj == armature)
    bpy.context.view_layer.objects.active = armature
    bpy.ops.object.mode_set(mode="POSE")
    for pb in armature.pose.bones:
        bone_select = getattr(pb, "select", None)
        if bone_select is not None:
            pb.select = pb.name in bones
        else:
            pb.bone.select = pb.name in bones
    t0 = time.perf_counter()
    bpy.ops.nla.bake(frame_start=frame_start, frame_end=frame_end, only_selected=True,
                     visual_keying=True, clear_constraints=True, use_current_action=False,
                     bake_types={"POSE"})
    seconds = time.perf_counter() - t0
    bpy.ops.object.mode_set(mode="OBJECT")
    return seconds


def _drop_last_take(source: bpy.types.Object, bake: Any) -> None:
    """Remove a timed bake's action and track, and play the first bake again (the constraint
    source of Blender's path)."""
    bpy.data.actions.remove(bpy.data.actions[bake.action])
    tracks = source.animation_data.nla_tracks
    tracks.remove(tracks[-1])
    tracks[-1].mute = False


def run_blender_benchmark(frames: int = 900, live_ticks: int = 400) -> dict[str, Any]:
    """Every Blender figure, measured now (seconds and milliseconds)."""
    with c_output_to_stderr():
        return _measure(frames, live_ticks)


def _measure(frames: int, live_ticks: int) -> dict[str, Any]:
    from ..production.live import LiveSession
    from ..production.solving import build_solver
    from ..simulation.session import RATE, simulate
    from . import registration
    from .avatar_ops import calibrate_armature, open_avatar_file
    from .bake import rig_pose_map
    from .live_ops import ArmaturePoseWriter

    with registration.extension_registered():
        session = simulate("default", seed=0, script="contacts", noise="realistic",
                           calibration=False)
        rec = session.performance
        assert rec is not None
        s = rec.streams
        from ..core.formats.take import TakeHeader

        header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                            splays=s.splay_names, rate=RATE)
        full = Take(header, rec.times, s.poses, s.pose_valid, s.markers, s.marker_valid,
                    s.curls, s.splays, np.zeros(len(rec.times), dtype=np.uint64))
        take = _slice_take(full, frames)
        open_avatar_file(AVATAR)
        armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
        profile = calibrate_armature(armature)[0].profile
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = round(RATE), 1.0
        scene.frame_start = 1
        solver = build_solver(session.profile, profile)
        solved = solver.solve(take)

        # ours, onto a copy that plays it back as the constraint source afterwards
        source = armature.copy()
        source.data = armature.data.copy()
        source.animation_data_clear()
        source.name = "Bench Source"
        scene.collection.objects.link(source)
        # Both paths timed warm, taken in turn (ours, Blender's, ours, ...) so that both see
        # the same load: the first of our bakes stays as the constraint source, each later one
        # (a new action and track) is removed before Blender's next run.
        bake = bake_frames(source, profile, solved, "bench")
        bake_runs = [bake.seconds]
        pm = rig_pose_map(armature, profile)
        bones = list(pm.mapped_names)
        mapped = set(pm.mapped.tolist())
        roots = set()
        for r in pm.mapped:
            p = pm.parents[r]
            while p >= 0 and p not in mapped:
                p = pm.parents[p]
            if p < 0:
                roots.add(pm.rig_bones[r])
        nla_runs: list[float] = []
        reduce_runs: list[float] = []
        for _ in range(2):
            nla_runs.append(_nla_bake(armature, source, bones, roots, 1, len(take)))
            baked = armature.animation_data.action
            nla_fcurves, nla_keys = _curves_and_keys(baked)
            armature.animation_data.action = None
            bpy.data.actions.remove(baked)
            for _ in range(2):
                extra = bake_frames(source, profile, solved, "bench")
                bake_runs.append(extra.seconds)
                _drop_last_take(source, extra)
            reduced = bake_frames(source, profile, solved, "bench", reduce_degrees=REDUCE)
            reduce_runs.append(reduced.seconds)
            _drop_last_take(source, reduced)
        nla_runs.append(_nla_bake(armature, source, bones, roots, 1, len(take)))
        baked = armature.animation_data.action
        armature.animation_data.action = None
        bpy.data.actions.remove(baked)
        bake_s = float(np.median(bake_runs))
        reduce_s = float(np.median(reduce_runs))
        nla_bake_s = float(np.median(nla_runs))

        # live: a fresh armature state, the take's frames handed to tick() one by one
        armature.animation_data_clear()
        writer = ArmaturePoseWriter(armature, pm)
        live = LiveSession(build_solver(session.profile, profile), None, writer)
        live.start()
        ticks, writes = [], []
        frames_list = [full.frame(k) for k in range(min(live_ticks + 20, len(full)))]
        for k, frame in enumerate(frames_list):
            t0 = time.perf_counter()
            live.tick(frame)
            elapsed = time.perf_counter() - t0
            if k >= 20:  # warm-up ticks left out
                ticks.append(elapsed)
        q, root = solver.step(frames_list[-1])
        for _ in range(200):
            t0 = time.perf_counter()
            writer(q, root)
            writes.append(time.perf_counter() - t0)
        live.stop()
        return {
            "blender": {"version": bpy.app.version_string, "avatar": AVATAR.name,
                        "frames": len(take), "bones_keyed": len(bones),
                        "fcurves": bake.fcurves, "keys": bake.keys},
            "bake_s": bake_s, "bake_runs_s": bake_runs,
            "nla_bake_s": nla_bake_s, "nla_bake_runs_s": nla_runs,
            "nla_fcurves": nla_fcurves, "nla_keys": nla_keys,
            "bake_speedup": nla_bake_s / bake_s,
            "reduce_degrees": REDUCE, "reduce_s": reduce_s, "reduce_runs_s": reduce_runs,
            "reduce_keys": reduced.keys, "reduce_ratio": reduce_s / bake_s,
            "live_tick_ms": _ms(ticks), "live_write_ms": _ms(writes),
        }


def format_blender_figures(f: dict[str, Any]) -> str:
    b = f["blender"]
    return "\n".join([
        f"blender {b['version']}: {b['frames']} frames onto {b['avatar']} ({b['bones_keyed']} "
        f"bones)",
        f"bake: {f['bake_s']:.3f} s ({b['fcurves']} f-curves, {b['keys']} keys); "
        f"bpy.ops.nla.bake with constraints: {f['nla_bake_s']:.3f} s ({f['nla_fcurves']} "
        f"f-curves, {f['nla_keys']} keys) (x{f['bake_speedup']:.1f})",
        f"bake with key reduction ({f['reduce_degrees']} degrees): {f['reduce_s']:.3f} s, "
        f"{f['reduce_keys']} keys (x{f['reduce_ratio']:.2f} the bake)",
        f"live tick (solve + pose write): median {f['live_tick_ms']['median']:.2f} ms, p99 "
        f"{f['live_tick_ms']['p99']:.2f} ms; pose write alone: median "
        f"{f['live_write_ms']['median']:.2f} ms",
    ])
