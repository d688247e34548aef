"""The command line: ``python -m selfcontact_retarget <command> ...``.

Each command is a :class:`Command`: a name, a one-line help, a function that adds its arguments
and a function that runs it and returns the exit status. The heavy lifting lives in the package
that owns the work; the functions here only parse, call and report. Commands import their
modules lazily so ``--help`` stays fast and bpy is only loaded by commands that need Blender.

Exit status: 0 success, 1 the work failed (a bad input file, a failed job), 2 usage errors.
Outputs are checked before any work (:func:`_output`): an existing file is replaced only with
``--force`` (and then atomically), an input is never an output.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .version import __version__

log = logging.getLogger("selfcontact_retarget")


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class CommandError(Exception):
    """A failure to report on one line (the input is bad, the work could not be done)."""


def _force_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true",
                        help="replace outputs that exist (atomically); without it the command "
                        "refuses to overwrite anything")


def _output(args: argparse.Namespace, option: str, inputs: Sequence[object] = ()) -> Path:
    """The path of output ``option`` ("out", "report") once it may be written; checked
    before the work starts (see core/formats/files.py's check_output)."""
    from .core.formats.files import check_output

    return check_output(getattr(args, option), force=args.force,
                        inputs=[Path(str(i)) for i in inputs if i is not None],
                        option=f"--{option}")


# ------------------------------------------------------------------------------- inspect


def _inspect_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="a profile (.json) or a take (.take)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _run_inspect(args: argparse.Namespace) -> int:
    from .inspection import summarize_file

    summary = summarize_file(args.file)
    if args.json:
        print(json.dumps(summary.as_json(), indent=1))
    else:
        print(summary.as_text())
    return 0


# ------------------------------------------------------------------------ calibrate-user


def _calibrate_user_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", type=Path, metavar="SESSION_DIR",
                        help="a session folder with calibration/<step>.take captures")
    parser.add_argument("--out", type=Path, required=True, help="the user profile to write")
    parser.add_argument("--truth", type=Path, metavar="TRUTH_PROFILE",
                        help="a true user profile to measure the errors against")
    parser.add_argument("--json", action="store_true",
                        help="print the report as one JSON object on stdout")
    parser.add_argument("--name", default="performer", help="the performer's name")
    _force_argument(parser)


def _run_calibrate_user(args: argparse.Namespace) -> int:
    from .calibration.user import calibrate_session, compare_profiles, report_json, report_text
    from .core.formats.profiles import load_user_profile, save_profile

    out = _output(args, "out", [args.truth])
    truth = load_user_profile(args.truth) if args.truth else None
    calibration = calibrate_session(args.session, args.name)
    errors = compare_profiles(calibration.profile, truth) if truth is not None else None
    if not calibration.failures:
        save_profile(calibration.profile, out)
    if args.json:
        print(json.dumps(report_json(calibration, errors), indent=1))
    else:
        print(report_text(calibration, errors))
    if calibration.failures:
        # A failed run leaves --out as it was: a good profile is not replaced by a worse one.
        log.error("%s not written: %d step(s) failed; redo them and run again", out,
                  len(calibration.failures))
        return 1
    if not args.json:
        print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------- calibrate-guided


def _calibrate_guided_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", type=Path, metavar="SESSION_DIR",
                        help="the folder the captures go to (an existing one resumes)")
    parser.add_argument("--source", required=True, metavar="SPEC",
                        help="tracking source: sim://default?script=guided, vmc://..., ...")
    parser.add_argument("--out", type=Path, required=True, help="the user profile to write")
    parser.add_argument("--countdown", type=float, default=0.0,
                        help="seconds between a trigger and the first recorded frame (0)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="computations (and rounds of redoing refused steps) at most (3)")
    parser.add_argument("--name", default="performer", help="the performer's name")
    _force_argument(parser)


def _run_calibrate_guided(args: argparse.Namespace) -> int:
    from .calibration.session import CaptureSession
    from .calibration.session_state import SessionSettings
    from .calibration.terminal_guide import guide_in_terminal
    from .devices import SourceError

    if args.rounds < 1:
        raise CommandError(f"--rounds must be at least 1, got {args.rounds}")
    _output(args, "out")
    try:
        settings = SessionSettings(countdown=args.countdown)
        session = CaptureSession(args.session, args.source, settings=settings,
                                 performer=args.name)
        result = guide_in_terminal(session, args.out, sys.stdin,
                                   lambda line: print(line, flush=True), rounds=args.rounds)
    except (SourceError, ValueError) as exc:
        raise CommandError(str(exc)) from exc
    if result is None:
        print("quit before a profile was computed; the captures are in "
              f"{args.session}/calibration")
        return 1
    return 1 if result.failures else 0


# ------------------------------------------------------------------------- devices-bench


def _devices_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to send (5)")
    parser.add_argument("--rate", type=float, default=1000.0,
                        help="VMC packets per second (1000)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _run_devices_bench(args: argparse.Namespace) -> int:
    from .devices.bench import run_vmc_benchmark

    if not (args.seconds > 0 and args.rate > 0):
        raise CommandError(f"--seconds and --rate must be positive, got {args.seconds} and "
                           f"{args.rate}")
    result = run_vmc_benchmark(args.seconds, args.rate, progress=lambda f: print(
        f"  {f * 100:.0f} %", file=sys.stderr, flush=True))
    print(json.dumps(result.as_json(), indent=1) if args.json else result.as_text())
    return 0


# ---------------------------------------------------------------------- calibrate-avatar


def _calibrate_avatar_arguments(parser: argparse.ArgumentParser) -> None:
    from .core.model.rig_presets import PRESET_NAMES

    parser.add_argument("file", type=Path, metavar="FILE",
                        help="the avatar: .blend, .glb/.gltf, .fbx or .vrm (with the VRM add-on)")
    parser.add_argument("--out", type=Path, required=True, metavar="AVATAR.json",
                        help="the avatar profile to write")
    parser.add_argument("--armature", metavar="NAME",
                        help="the armature object (default: the one that deforms a mesh)")
    parser.add_argument("--rig", choices=("auto", *PRESET_NAMES, "structure"), default="auto",
                        help="bone-name preset of the rig, or 'structure' to map from the "
                        "hierarchy and rest pose (default: detect it; names that leave bones "
                        "unmapped fall back to the structure)")
    _force_argument(parser)
    _map_argument(parser)


def _map_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", type=Path, metavar="FILE", dest="bone_map",
                        help="a bone map file (JSON, saved from the panel's Save Preset) to map "
                        "the avatar with instead of detecting its rig")


def _run_calibrate_avatar(args: argparse.Namespace) -> int:
    _output(args, "out", [args.file])
    try:
        from .blender.avatar_cli import run_calibrate_avatar_command
    except ImportError as exc:
        raise CommandError(f"calibrate-avatar needs Blender's Python module bpy (pip install "
                           f"bpy, or run inside Blender): {exc}") from exc
    return run_calibrate_avatar_command(args.file, args.out, args.armature, args.rig, print,
                                        args.bone_map)


# --------------------------------------------------------------------------------- solve


def _source_arguments(parser: argparse.ArgumentParser, many: bool = False,
                      required: bool = True) -> None:
    """What to retarget: a take (with the performer's ``--user`` profile) or a mocap clip."""
    what = parser.add_mutually_exclusive_group(required=required)
    if many:
        what.add_argument("--takes", nargs="+", type=Path, metavar="TAKE",
                          help="the takes to retarget onto every avatar")
        what.add_argument("--sources", nargs="+", metavar="CLIP",
                          help="the mocap clips (.bvh, .amc) to retarget onto every avatar")
    else:
        what.add_argument("--take", type=Path, help="the take to retarget (.take)")
        what.add_argument("--source", metavar="CLIP[:ACTION]",
                          help="a mocap clip to retarget directly: .bvh, or .amc beside its "
                          ".asf (or SKELETON.asf:MOTION.amc)")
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
    from .production.clips import parse_source_spec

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


def _solve_arguments(parser: argparse.ArgumentParser) -> None:
    _source_arguments(parser)
    parser.add_argument("--avatar", type=Path, required=True, help="the avatar's profile (.json)")
    parser.add_argument("--out", type=Path, required=True, help="where to write the poses (.npz)")
    parser.add_argument("--report", type=Path, help="also write the quality report (.json)")
    parser.add_argument("--fps", metavar="source|N",
                        help="a clip's poses at its own rate (source, the default) or N frames "
                        "a second")
    _force_argument(parser)


def _check_outputs(args: argparse.Namespace, inputs: Sequence[object]) -> None:
    """--out and, if given, --report may be written, and are not the same file."""
    from .core.formats.files import same_file

    _output(args, "out", inputs)
    if args.report is not None:
        _output(args, "report", inputs)
        if same_file(args.out, args.report):
            raise CommandError(f"--out and --report both name {args.out}; give two files")


def _run_solve(args: argparse.Namespace) -> int:
    from .core.retarget.take_files import solve_take_files

    _check_source(args)
    _check_outputs(args, [args.user, args.avatar, args.take, _source_file(args)])

    def progress(done: int, total: int) -> None:
        print(f"\rsolved {done}/{total} frames", end="" if done < total else "\n",
              file=sys.stderr, flush=True)

    report = None if args.report is None else str(args.report)
    if args.source is not None:
        from .production.clips import parse_fps, parse_range, solve_clip_files

        fps = parse_fps(args.fps)
        if fps == "scene":
            raise CommandError("--fps scene needs a scene: use retarget, or source or N here")
        doc = solve_clip_files(args.source, str(args.avatar), str(args.out), report,
                               None if args.source_profile is None else str(args.source_profile),
                               fps, parse_range(args.range), progress)
    else:
        doc = solve_take_files(str(args.user), str(args.avatar), str(args.take), str(args.out),
                               report, progress)
    print(json.dumps(doc, indent=1))
    return 0


def _bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--frames", type=int, default=None,
                        help="frames of the batch take (default 10000; 100 with --numpy)")
    parser.add_argument("--blender", action="store_true",
                        help="also measure in Blender (bpy): our bake against bpy.ops.nla.bake "
                        "on the same take, and a live tick with its pose write")
    parser.add_argument("--numpy", "--uncompiled", dest="numpy", action="store_true",
                        help="run the kernels uncompiled, as plain Python, as where numba is "
                        "not installed (the same results, far slower: a short take)")


def _run_bench(args: argparse.Namespace) -> int:
    import runpy

    script = Path(__file__).resolve().parents[1] / "scripts" / "bench.py"
    if not script.is_file():
        raise CommandError(f"the benchmark runs from a source checkout; {script} is missing")
    if args.numpy:
        from .core import compiled

        compiled.use_kernels(False)
    bench = runpy.run_path(str(script))
    frames = args.frames if args.frames is not None else (100 if args.numpy else 10_000)
    figures = bench["run_benchmark"](frames=frames)
    text = "" if args.json else bench["format_figures"](figures)
    if args.blender:
        try:
            from .blender.bench import format_blender_figures, run_blender_benchmark
        except ImportError as exc:
            raise CommandError(f"bench --blender needs Blender's Python module bpy: {exc}") \
                from exc
        blender = run_blender_benchmark()
        figures.update(blender)
        text += "\n" + format_blender_figures(blender)
    print(json.dumps(figures, indent=1) if args.json else text)
    if args.blender:
        # Blender 4.5 reports leaked memory blocks on standard output as the process exits:
        # from here on standard output goes to standard error, so the figures stay parseable.
        sys.stdout.flush()
        os.dup2(2, 1)
    return 0


# ------------------------------------------------------------------------------ simulate


def _simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="the session folder to write")
    parser.add_argument("--body", default="default", choices=("default", "child", "heavy",
                                                              "tall"),
                        help="the performer's body (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--script", default="all",
                        help="calibration, contacts, free, all or bvh:PATH (default: all)")
    parser.add_argument("--noise", default="realistic", choices=("realistic", "none"),
                        help="device noise (default: %(default)s)")


def _run_simulate(args: argparse.Namespace) -> int:
    from .simulation.session import simulate_session

    paths = simulate_session(args.out, body=args.body, seed=args.seed, script=args.script,
                             noise=args.noise, progress=lambda line: log.info("%s", line))
    print(f"wrote {len(paths.calibration)} calibration takes to {paths.root / 'calibration'}")
    for path in paths.all()[len(paths.calibration):]:
        print(f"wrote {path}")
    return 0


# ---------------------------------------------------------------------------------- demo


def _demo_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="the folder to write (default: out/demo)")


def _run_demo(args: argparse.Namespace) -> int:
    try:
        from .blender.demo import run_demo
    except ImportError as exc:
        raise CommandError(f"the demo needs Blender's Python module bpy (pip install bpy, or "
                           f"run inside Blender): {exc}") from exc
    from .blender import registration

    registered_before = registration.is_registered()
    try:
        run_demo(args.out, say=lambda line: print(line, flush=True))
    finally:
        # a bpy 4.5 module hangs at exit while the extension is registered
        if not registered_before and registration.is_registered():
            registration.unregister()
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
    from .production.jobs import parse_avatar_spec

    _check_source(args)
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731

    def retarget(out_blend: Path, report: Path | None) -> dict:
        try:
            from .blender.batch import retarget_clip_file, retarget_file
        except ImportError as exc:
            raise CommandError(f"retarget needs Blender's Python module bpy (pip install bpy, "
                               "or use blender -b -P scripts/blender_retarget.py -- ...): "
                               f"{exc}") from exc
        from .core.formats.take import TakeError

        try:
            if args.source is not None:
                from .production.clips import parse_fps, parse_range

                return retarget_clip_file(args.source, args.avatar, out_blend, report,
                                          args.reduce, say, args.source_profile,
                                          parse_fps(args.fps or "scene"),
                                          parse_range(args.range))
            return retarget_file(args.user, args.avatar, args.take, out_blend, report,
                                 args.reduce, say=say, bone_map=args.bone_map,
                                 resample=not args.source_rate)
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
    if args.report is None:
        raise CommandError("--if-changed needs --report: the report records the inputs' digest")
    # --if-changed replaces the task's own outputs when its inputs changed; an input is still
    # never an output
    _check_outputs(argparse.Namespace(**{**vars(args), "force": True}), inputs)
    from .production.farm import run_task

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
    from .production.jobs import BatchInterruptedError, run_batch, summary_table

    if args.collect is not None:
        from .production.farm import collect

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
    if args.plan is not None and args.sources:
        raise CommandError("--plan plans takes (--takes) as farm tasks; clips (--sources) run "
                           "with batch itself")
    if args.plan is not None:
        from .production.farm import plan_farm, write_bundle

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
        from .production.clips import parse_fps, parse_range

        parse_fps(args.fps)
        parse_range(args.range)
        for flag, value in (("--source-profile", args.source_profile), ("--fps", args.fps),
                            ("--range", args.range)):
            if value is not None:
                clip_options += [flag, str(value)]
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


COMMANDS: tuple[Command, ...] = (
    Command("inspect", "print a readable summary of a profile or a take", _inspect_arguments,
            _run_inspect),
    Command("simulate", "simulate a performer's calibration and performance, with ground truth",
            _simulate_arguments, _run_simulate),
    Command("calibrate-user", "compute a performer's profile from a session's self-touch "
            "captures", _calibrate_user_arguments, _run_calibrate_user),
    Command("calibrate-guided", "guide a performer's calibration live from a tracking source "
            "(Enter or a glove button captures)", _calibrate_guided_arguments,
            _run_calibrate_guided),
    Command("calibrate-avatar", "calibrate a rigged avatar file into an avatar profile (runs "
            "Blender's bpy in-process)", _calibrate_avatar_arguments, _run_calibrate_avatar),
    Command("devices-bench", "measure the device layer: VMC packets over loopback, loss and "
            "poll() cost", _devices_bench_arguments, _run_devices_bench),
    Command("solve", "retarget a take or a mocap clip onto an avatar (poses .npz, optional "
            "quality report)",
            _solve_arguments, _run_solve),
    Command("bench", "benchmark the retargeting solver (live step and batch throughput)",
            _bench_arguments, _run_bench),
    Command("retarget", "retarget a take or a mocap clip onto an avatar file and save a .blend "
            "with the baked action (runs bpy in-process)", _retarget_arguments, _run_retarget),
    Command("batch", "retarget many takes or clips onto many avatar files in parallel, with a "
            "summary",
            _batch_arguments, _run_batch),
    Command("demo", "simulate a performer, calibrate, retarget the contact script onto the "
            "bundled avatars, bake, render a contact sheet", _demo_arguments, _run_demo),
)


# ---------------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m selfcontact_retarget",
        description="Self-contact preserving retargeting of tracked performers onto avatars.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(p)
        p.set_defaults(_run=command.run)
    return parser


def configure_logging(verbose: bool) -> None:
    """One handler on standard error: the package's INFO and up (DEBUG with ``-v``), other
    libraries' warnings and errors only (Blender's importers keep their own INFO lines on
    their own handlers, so those were printed twice)."""
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, "_selfcontact", False)]:
        root.removeHandler(old)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    handler._selfcontact = True  # type: ignore[attr-defined]

    def wanted(record: logging.LogRecord) -> bool:
        return (verbose or record.levelno >= logging.WARNING
                or record.name.split(".")[0] == "selfcontact_retarget")

    handler.addFilter(wanted)
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        log.error("interrupted")
        return 130
    except (CommandError, ValueError, OSError) as exc:
        # Bad input files and failed work end in one readable line, not a traceback.
        log.error("%s", exc)
        return 1
