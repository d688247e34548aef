"""The commands that look and measure: ``inspect`` a profile or a take, ``bench`` the solver,
``devices-bench`` the device layer, and the ``demo`` from a simulated performer to a contact
sheet."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .common import CommandError

# ------------------------------------------------------------------------------- inspect


def _inspect_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="a profile (.json) or a take (.take)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _run_inspect(args: argparse.Namespace) -> int:
    from ..inspection import summarize_file

    summary = summarize_file(args.file)
    if args.json:
        print(json.dumps(summary.as_json(), indent=1))
    else:
        print(summary.as_text())
    return 0


# ------------------------------------------------------------------------- devices-bench


def _devices_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to send (5)")
    parser.add_argument("--rate", type=float, default=1000.0,
                        help="VMC packets per second (1000)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _run_devices_bench(args: argparse.Namespace) -> int:
    from ..devices.bench import run_vmc_benchmark

    if not (args.seconds > 0 and args.rate > 0):
        raise CommandError(f"--seconds and --rate must be positive, got {args.seconds} and "
                           f"{args.rate}")
    result = run_vmc_benchmark(args.seconds, args.rate, progress=lambda f: print(
        f"  {f * 100:.0f} %", file=sys.stderr, flush=True))
    print(json.dumps(result.as_json(), indent=1) if args.json else result.as_text())
    return 0


# ----------------------------------------------------------------------------------- bench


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

    script = Path(__file__).resolve().parents[2] / "scripts" / "bench.py"
    if not script.is_file():
        raise CommandError(f"the benchmark runs from a source checkout; {script} is missing")
    if args.numpy:
        from ..core import compiled

        compiled.use_kernels(False)
    bench = runpy.run_path(str(script))
    frames = args.frames if args.frames is not None else (100 if args.numpy else 10_000)
    if frames < 1:
        raise CommandError(f"--frames must be at least 1, got {frames}")
    figures = bench["run_benchmark"](frames=frames)
    text = "" if args.json else bench["format_figures"](figures)
    if args.blender:
        try:
            from ..blender.bench import format_blender_figures, run_blender_benchmark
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


# ---------------------------------------------------------------------------------- demo


def _demo_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="the folder to write (default: out/demo)")


def _run_demo(args: argparse.Namespace) -> int:
    try:
        from ..blender.demo import run_demo
    except ImportError as exc:
        raise CommandError(f"the demo needs Blender's Python module bpy (pip install bpy, or "
                           f"run inside Blender): {exc}") from exc
    from ..blender import registration

    registered_before = registration.is_registered()
    try:
        run_demo(args.out, say=lambda line: print(line, flush=True))
    finally:
        # a bpy 4.5 module hangs at exit while the extension is registered
        if not registered_before and registration.is_registered():
            registration.unregister()
    return 0
