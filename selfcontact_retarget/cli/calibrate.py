"""The commands that make profiles: simulate a performer's session, calibrate a performer from
its captures or guided live from a tracking source, calibrate a rigged avatar file."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import CommandError, _force_argument, _map_argument, _output, log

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
    from ..simulation.session import simulate_session

    paths = simulate_session(args.out, body=args.body, seed=args.seed, script=args.script,
                             noise=args.noise, progress=lambda line: log.info("%s", line))
    print(f"wrote {len(paths.calibration)} calibration takes to {paths.root / 'calibration'}")
    for path in paths.all()[len(paths.calibration):]:
        print(f"wrote {path}")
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
    from ..calibration.user import calibrate_session, compare_profiles, report_json, report_text
    from ..core.formats.profiles import load_user_profile, save_profile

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
    from ..calibration.session import CaptureSession
    from ..calibration.session_state import SessionSettings
    from ..calibration.terminal_guide import guide_in_terminal
    from ..devices import SourceError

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


# ---------------------------------------------------------------------- calibrate-avatar


def _calibrate_avatar_arguments(parser: argparse.ArgumentParser) -> None:
    from ..core.model.rig_presets import PRESET_NAMES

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


def _run_calibrate_avatar(args: argparse.Namespace) -> int:
    _output(args, "out", [args.file])
    try:
        from ..blender.avatar_cli import run_calibrate_avatar_command
    except ImportError as exc:
        raise CommandError(f"calibrate-avatar needs Blender's Python module bpy (pip install "
                           f"bpy, or run inside Blender): {exc}") from exc
    return run_calibrate_avatar_command(args.file, args.out, args.armature, args.rig, print,
                                        args.bone_map)
