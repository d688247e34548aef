"""The command line: ``python -m selfcontact_retarget <command> ...``.

Each command is a :class:`Command`: a name, a one-line help, a function that adds its arguments
and a function that runs it and returns the exit status. The heavy lifting lives in the package
that owns the work; the functions here only parse, call and report. Commands import their
modules lazily so ``--help`` stays fast and bpy is only loaded by commands that need Blender.

Exit status: 0 success, 1 the work failed (a bad input file, a failed job), 2 usage errors.
Outputs are checked before any work (``common._output``): an existing file is replaced only with
``--force`` (and then atomically), an input is never an output.

The commands live by what they do: ``calibrate`` (simulate, calibrate-user, -guided, -avatar),
``retarget`` (solve, retarget, batch), ``tools`` (inspect, bench, devices-bench, demo); what they
share is in ``common``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from ..version import __version__
from .calibrate import (
    _calibrate_avatar_arguments,
    _calibrate_guided_arguments,
    _calibrate_user_arguments,
    _run_calibrate_avatar,
    _run_calibrate_guided,
    _run_calibrate_user,
    _run_simulate,
    _simulate_arguments,
)
from .common import Command, CommandError, log
from .retarget import (
    _batch_arguments,
    _retarget_arguments,
    _run_batch,
    _run_retarget,
    _run_solve,
    _solve_arguments,
)
from .tools import (
    _bench_arguments,
    _demo_arguments,
    _devices_bench_arguments,
    _inspect_arguments,
    _run_bench,
    _run_demo,
    _run_devices_bench,
    _run_inspect,
)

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
