"""The commands that retarget a take or a mocap clip: ``solve`` (poses and a report, no
Blender), ``retarget`` (onto an avatar file, a .blend with the baked action; a farm task with
``--if-changed``), ``batch`` (many onto many in parallel, or planned and collected as a farm
job); and the options they share (what to retarget, the frame rate, the outputs)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .common import CommandError, _force_argument, _map_argument, _output

if TYPE_CHECKING:
    from ..blender.clip_sources import SceneClip

# --------------------------------------------------------------------------------- solve


def _source_arguments(parser: argparse.ArgumentParser, many: bool = False,
                      required: bool = True) -> None:
    """What to retarget: a take (with the performer's ``--user`` profile) or a mocap clip."""
    what = parser.add_mutually_exclusive_group(required=required)
    if many:
        what.add_argument("--takes", nargs="+", type=Path, metavar="TAKE",
                          help="the takes to retarget onto every avatar")
        what.add_argument("--sources", nargs="+", metavar="CLIP",
                          help="the mocap clips (.bvh, .amc; .blend, .fbx, .glb, .gltf with "
                          "FILE:ACTION) to retarget onto every avatar")
    else:
        what.add_argument("--take", type=Path, help="the take to retarget (.take)")
        what.add_argument("--source", metavar="CLIP[:ACTION]",
                          help="a mocap clip to retarget directly: .bvh, or .amc beside its "
                          ".asf (or SKELETON.asf:MOTION.amc), or an armature's action in a "
                          ".blend, .fbx, .glb or .gltf (FILE:ACTION, default its active one)")
    parser.add_argument("--user", type=Path, help="the performer's profile (.json), for a take")
    parser.add_argument("--source-profile", type=Path, metavar="P",
                        help="a clip's body as a user profile (default: the parametric body "
                        "fitted to the clip's skeleton)")
    parser.add_argument("--range", metavar="A:B",
                        help="a clip's source frames A up to B (not included), from 0")


def _source_file(args: argparse.Namespace) -> Path | None:
    """The clip file of ``--source`` (None for a take), an input never to be written over."""
    if getattr(args, "source", None) is None:
        return None
    from ..production.clips import parse_source_spec

    return parse_source_spec(args.source)[0]


def _check_source(args: argparse.Namespace) -> None:
    take = getattr(args, "take", None) or getattr(args, "takes", None)
    if take and args.user is None:
        raise CommandError("--take needs the performer's profile: --user USER.json")
    if not take and args.user is not None:
        raise CommandError("--user is the performer of a take; a clip's body is fitted to its "
                           "skeleton, or given with --source-profile")
    if take and (args.source_profile is not None or args.range is not None
                 or getattr(args, "fps", None) not in (None, "scene")):
        raise CommandError("--source-profile, --range and --fps are for a clip (--source)")


def _scene_clip(spec: str) -> SceneClip | None:
    """The clip of a ``--source`` that Blender reads (.blend, .fbx, .glb, .gltf), read
    through Blender's importers; None for a .bvh or an .amc (no bpy needed for those)."""
    from ..production.clips import is_scene_clip, parse_source_spec

    if not is_scene_clip(parse_source_spec(spec)[0]):
        return None
    try:
        from ..blender import registration
        from ..blender.clip_sources import read_source_clip
    except ImportError as exc:
        raise CommandError(f"a {spec} source is read by Blender's importers, which need "
                           f"Blender's Python module bpy (pip install bpy): {exc}") from exc
    with registration.extension_registered():  # a skinned character is calibrated
        return read_source_clip(spec)[1]


def _solve_arguments(parser: argparse.ArgumentParser) -> None:
    _source_arguments(parser)
    parser.add_argument("--avatar", type=Path, required=True, help="the avatar's profile (.json)")
    parser.add_argument("--out", type=Path, required=True, help="where to write the poses (.npz)")
    parser.add_argument("--report", type=Path, help="also write the quality report (.json)")
    parser.add_argument("--fps", metavar="source|N",
                        help="a clip's poses at its own rate (source, the default) or N frames "
                        "a second")
    _skin_argument(parser)
    _force_argument(parser)


def _skin_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--skin-keep-out", action="store_true",
                        help="the hands and forearms also kept out of the avatar profile's "
                        "skin (opt-in: deeper contacts come out, at about 1.3 times the live "
                        "step's cost; not for a Rigify rig, whose skin four-bone skinning does "
                        "not follow)")


def _check_outputs(args: argparse.Namespace, inputs: Sequence[object]) -> None:
    """--out and, if given, --report may be written, and are not the same file."""
    from ..core.formats.files import same_file

    _output(args, "out", inputs)
    if args.report is not None:
        _output(args, "report", inputs)
        if same_file(args.out, args.report):
            raise CommandError(f"--out and --report both name {args.out}; give two files")


def _run_solve(args: argparse.Namespace) -> int:
    from ..core.retarget.take_files import solve_take_files

    _check_source(args)
    _check_outputs(args, [args.user, args.avatar, args.take, _source_file(args)])

    def progress(done: int, total: int) -> None:
        print(f"\rsolved {done}/{total} frames", end="" if done < total else "\n",
              file=sys.stderr, flush=True)

    report = None if args.report is None else str(args.report)
    if args.source is not None:
        from ..production.clips import parse_fps, parse_range, solve_clip_files

        fps = parse_fps(args.fps)
        if fps == "scene":
            raise CommandError("--fps scene needs a scene: use retarget, or source or N here")
        frame_range = parse_range(args.range)
        doc = solve_clip_files(args.source, str(args.avatar), str(args.out), report,
                               None if args.source_profile is None else str(args.source_profile),
                               fps, frame_range, progress, _scene_clip(args.source),
                               skin=args.skin_keep_out)
    else:
        doc = solve_take_files(str(args.user), str(args.avatar), str(args.take), str(args.out),
                               report, progress, skin=args.skin_keep_out)
    print(json.dumps(doc, indent=1))
    return 0


# ----------------------------------------------------------------------- retarget, batch


def _fps_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fps", metavar="scene|source|N",
                        help="a clip's poses at the avatar scene's rate (scene, the default), "
                        "the clip's own (source) or N frames a second")


def _retarget_arguments(parser: argparse.ArgumentParser) -> None:
    _source_arguments(parser)
    parser.add_argument("--avatar", required=True, metavar="FILE[:ARMATURE]",
                        help="the avatar: .blend, .glb/.gltf, .fbx or .vrm, optionally naming "
                        "its armature; calibrated on the fly if it has no stored profile")
    _fps_argument(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="OUT.blend",
                        help="the .blend to write, with the baked action on an NLA strip")
    parser.add_argument("--report", type=Path, metavar="REPORT.json",
                        help="also write the quality report")
    parser.add_argument("--reduce", type=float, default=0.0, metavar="DEGREES",
                        help="drop keys where interpolation stays within DEGREES (default: 0, "
                        "a key on every frame)")
    _skin_argument(parser)
    parser.add_argument("--if-changed", action="store_true",
                        help="as a farm task: skip when OUT exists and REPORT records the same "
                        "inputs' digest, else (re)write both atomically; a failure leaves no "
                        "output, only <REPORT stem>.failed.json")
    parser.add_argument("--source-rate", action="store_true",
                        help="key the take's own samples (sub-frames where its rate is not the "
                        "scene's); default: the scene's whole frames")
    _force_argument(parser)
    _map_argument(parser)


def _run_retarget(args: argparse.Namespace) -> int:
    from ..production.jobs import parse_avatar_spec

    _check_source(args)
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731

    def retarget(out_blend: Path, report: Path | None) -> dict:
        try:
            from ..blender.batch import retarget_clip_file, retarget_file
        except ImportError as exc:
            raise CommandError(f"retarget needs Blender's Python module bpy (pip install bpy, "
                               "or use blender -b -P scripts/blender_retarget.py -- ...): "
                               f"{exc}") from exc
        from ..core.formats.take import TakeError

        try:
            if args.source is not None:
                from ..production.clips import parse_fps, parse_range

                return retarget_clip_file(args.source, args.avatar, out_blend, report,
                                          args.reduce, say, args.source_profile,
                                          parse_fps(args.fps or "scene"),
                                          parse_range(args.range), skin=args.skin_keep_out)
            return retarget_file(args.user, args.avatar, args.take, out_blend, report,
                                 args.reduce, say=say, bone_map=args.bone_map,
                                 resample=not args.source_rate, skin=args.skin_keep_out)
        except TakeError as exc:
            raise CommandError(str(exc)) from exc

    inputs = [args.user, parse_avatar_spec(args.avatar)[0], args.take, _source_file(args),
              *([args.bone_map] if args.bone_map is not None else [])]
    if not args.if_changed:
        _check_outputs(args, inputs)
        retarget(args.out, args.report)
        return 0
    if args.source is not None:
        raise CommandError("--if-changed runs a planned farm task, which retargets a take "
                           "(--take); a clip (--source) is retargeted without it")
    if args.skin_keep_out:
        raise CommandError("--if-changed runs a planned farm task, which keeps to the surface "
                           "elements; --skin-keep-out goes without it")
    if args.report is None:
        raise CommandError("--if-changed needs --report: the report records the inputs' digest")
    # --if-changed replaces the task's own outputs when its inputs changed; an input is still
    # never an output
    _check_outputs(argparse.Namespace(**{**vars(args), "force": True}), inputs)
    from ..production.farm import run_task

    # A farm cancels a task with SIGTERM: end it as Ctrl-C does, partial files removed.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    run_task(args.user, args.avatar, args.take, args.out, args.report, args.reduce,
             lambda tmp: retarget(tmp, None), say=lambda line: print(line, file=sys.stderr),
             bone_map=args.bone_map)
    return 0


def _batch_arguments(parser: argparse.ArgumentParser) -> None:
    _source_arguments(parser, many=True, required=False)
    parser.add_argument("--avatars", nargs="+", metavar="FILE[:ARMATURE]",
                        help="the avatars (.blend, .glb/.gltf, .fbx, .vrm)")
    _fps_argument(parser)
    parser.add_argument("--skin-keep-out", action="store_true",
                        help="clips' (--sources) hands and forearms also kept out of each "
                        "avatar's skin (retarget --skin-keep-out in every job)")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="the folder for <take>__<avatar>.blend/.json/.log and summary.json")
    parser.add_argument("--workers", type=int, default=None,
                        help="jobs at once (default: the number of CPUs)")
    parser.add_argument("--reduce", type=float, default=0.0, metavar="DEGREES",
                        help="key reduction threshold in degrees (default: 0, off)")
    farm = parser.add_mutually_exclusive_group()
    farm.add_argument("--plan", type=Path, metavar="BUNDLE",
                      help="write the batch as a farm job instead of running it: an Open Job "
                      "Description job bundle (template.yaml, parameter_values.yaml, "
                      "asset_references.yaml) and commands.txt, one shell command a task")
    farm.add_argument("--collect", type=Path, metavar="BUNDLE",
                      help="merge the reports of a planned job's tasks into summary.json "
                      "(in --out, default the planned folder), listing failed and missing ones")
    parser.add_argument("--executable", metavar="PROGRAM",
                        help="with --plan: what runs each task, Blender's binary or a Python "
                        "with bpy (default: blender)")
    _force_argument(parser)
    _map_argument(parser)


def _run_batch(args: argparse.Namespace) -> int:
    from ..production.jobs import BatchInterruptedError, run_batch, summary_table

    if args.collect is not None:
        from ..production.farm import collect

        results, summary = collect(args.collect, args.out)
        print(summary_table(results), flush=True)
        bad = sum(1 for r in results if not r.ok)
        print(f"collect: {len(results) - bad} ok, {bad} not ok; wrote {summary}")
        return 1 if bad else 0
    absent = [flag for flag, value in (("--avatars", args.avatars),
                                       ("--takes or --sources", args.takes or args.sources),
                                       ("--out", args.out))
              if value is None]
    if absent:
        raise CommandError(f"batch needs {', '.join(absent)} (or --collect BUNDLE)")
    _check_source(args)
    if args.executable is not None and args.plan is None:
        raise CommandError("--executable names what runs a planned job's tasks; it goes with "
                           "--plan BUNDLE")
    if args.skin_keep_out and not args.sources:
        raise CommandError("batch --skin-keep-out goes with clips (--sources); a take's "
                           "keep-out runs with retarget or solve --take --skin-keep-out")
    if args.plan is not None and args.sources:
        raise CommandError("--plan plans takes (--takes) as farm tasks; clips (--sources) run "
                           "with batch itself")
    if args.plan is not None:
        from ..production.farm import plan_farm, write_bundle

        plan = plan_farm(args.user, args.avatars, args.takes, args.out,
                         args.executable or "blender", args.reduce, bone_map=args.bone_map)
        write_bundle(plan, args.plan)
        print(f"planned {len(plan.tasks)} tasks in {args.plan} (template.yaml, commands.txt); "
              f"outputs go to {plan.out_dir}; then: batch --collect {args.plan}")
        return 0
    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers must be at least 1, got {args.workers}")
    clip_options: list[str] = []
    if args.sources:
        from ..production.clips import parse_fps, parse_range

        parse_fps(args.fps)
        parse_range(args.range)
        for flag, value in (("--source-profile", args.source_profile), ("--fps", args.fps),
                            ("--range", args.range)):
            if value is not None:
                clip_options += [flag, str(value)]
        if args.skin_keep_out:
            clip_options.append("--skin-keep-out")
    try:
        results = run_batch(args.user, args.avatars,
                            args.takes or [Path(s) for s in args.sources], args.out,
                            args.workers, say=lambda line: print(line, flush=True),
                            reduce_degrees=args.reduce, bone_map=args.bone_map,
                            clips=bool(args.sources), clip_options=clip_options,
                            force=args.force)
    except BatchInterruptedError as exc:
        print(exc, flush=True)
        return 128 + exc.signum
    return 1 if any(not r.ok for r in results) else 0
