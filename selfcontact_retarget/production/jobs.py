"""The batch: every take onto every avatar, one process per job, a few at a time (bpy-free).

Each job is its own process (``python -m selfcontact_retarget retarget ...``, or Blender's
``blender -b -P scripts/blender_retarget.py -- retarget ...`` when the batch runs inside
Blender), so a job that fails, even one that crashes its interpreter, never stops the others,
and every job starts from an empty Blender scene. A progress line is printed as each job ends, a
summary table at the end, and ``summary.json`` is written beside the results.

Ctrl-C or SIGTERM stops the batch: no further job starts, the running ones are ended (each job
runs in its own session, so a terminal's Ctrl-C reaches the batch alone and the batch ends them),
the interrupted job leaves no output of its own, and ``summary.json`` marks every job ``ok``,
``failed``, ``interrupted`` or ``not started``; :class:`BatchInterruptedError` says how it
ended.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

from ..core.formats.files import write_text_atomically

__all__ = ["BatchInterruptedError", "BatchJob", "JobResult", "avatar_label", "default_command",
           "output_base", "parse_avatar_spec", "plan_jobs", "retarget_arguments", "run_batch",
           "summary_table", "write_json_atomic", "write_summary"]

PACKAGE_PARENT = Path(__file__).resolve().parents[2]
# How long an ended job's process has, after SIGTERM, before it is killed.
TERMINATE_GRACE_S = 5.0


@dataclass(frozen=True)
class BatchJob:
    """One take onto one avatar, and where its results go."""

    take: Path
    avatar: str
    out_blend: Path
    report: Path
    log: Path


@dataclass(frozen=True)
class JobResult:
    """How a job ended: ``ok``, the seconds it took, the error line when it failed, and the
    contact gaps (median, mm) of its report when it succeeded."""

    take: str
    avatar: str
    ok: bool
    seconds: float
    error: str = ""
    contact_gap_mm: float | None = None
    baseline_contact_gap_mm: float | None = None
    out: str = ""
    state: str = "ok"  # ok, failed, interrupted, not started (batch); missing, stale (collect)


class BatchInterruptedError(Exception):
    """The batch was stopped by a signal; ``summary.json`` is written, ``results`` in job
    order."""

    def __init__(self, signum: int, results: list[JobResult], summary: Path) -> None:
        self.signum = signum
        self.results = results
        self.summary = summary
        counts = _state_counts(results)
        super().__init__(f"batch interrupted by {signal.Signals(signum).name}: "
                         + ", ".join(f"{n} {state}" for state, n in counts.items())
                         + f"; summary in {summary}")


def parse_avatar_spec(spec: str) -> tuple[Path, str | None]:
    """``FILE[:ARMATURE]`` -> (file, armature name or None); a spec naming an existing file is
    that file (so ``C:\\x.blend`` or a name with a colon stays whole)."""
    if Path(spec).exists() or ":" not in spec:
        return Path(spec), None
    file, armature = spec.rsplit(":", 1)
    return Path(file), (armature or None)


def avatar_label(avatar: str) -> str:
    """An avatar's part of the output names: ``<file stem>[-<armature>]``."""
    file, armature = parse_avatar_spec(avatar)
    return f"{file.stem}-{armature}" if armature else file.stem


def output_base(take: Path | str, avatar: str) -> str:
    """The name a (take, avatar) job writes under: ``<take>[-<action>]__<avatar>[-<armature>]``
    (a clip's action named as ``FILE:ACTION``)."""
    from .clips import parse_source_spec

    file, action = parse_source_spec(str(take))
    return f"{file.stem}{f'-{action}' if action else ''}__{avatar_label(avatar)}"


def retarget_arguments(user: str | None, avatar: str, take: str, out_blend: str, report: str,
                       reduce_degrees: float = 0.0, bone_map: str | None = None,
                       clip_options: Sequence[str] | None = None,
                       force: bool = False) -> list[str]:
    """The ``retarget`` command line of one job (after the program that runs it): a take with
    ``user``'s profile, or with ``clip_options`` a mocap clip (``--source``); ``force``
    replaces the job's existing outputs."""
    what = ["--user", str(user), "--avatar", avatar, "--take", take] if clip_options is None \
        else ["--source", take, *clip_options, "--avatar", avatar]
    args = ["retarget", *what, "--out", out_blend, "--report", report]
    if reduce_degrees > 0:
        args += ["--reduce", str(reduce_degrees)]
    if bone_map is not None:
        args += ["--map", bone_map]
    if force:
        args.append("--force")
    return args


def plan_jobs(takes: Sequence[Path], avatars: Sequence[str], out_dir: Path) -> list[BatchJob]:
    """Every (take, avatar) pair with its output names ``<take>__<avatar>.blend/.json/.log``;
    ValueError when two pairs would write the same file."""
    jobs = []
    seen: dict[str, tuple[Path, str]] = {}
    for take in takes:
        for avatar in avatars:
            base = output_base(take, avatar)
            if base in seen:
                raise ValueError(f"{take} onto {avatar} would write the same files as "
                                 f"{seen[base][0]} onto {seen[base][1]} ({base}.blend); rename "
                                 "one of them")
            seen[base] = (Path(take), avatar)
            jobs.append(BatchJob(Path(take), avatar, out_dir / f"{base}.blend",
                                 out_dir / f"{base}.json", out_dir / f"{base}.log"))
    return jobs


def default_command() -> list[str]:
    """How a job process is started: this interpreter with the package, or Blender's binary
    with ``scripts/blender_retarget.py`` when running inside Blender."""
    binary = ""
    if "bpy" in sys.modules:
        binary = getattr(getattr(sys.modules["bpy"], "app", None), "binary_path", "") or ""
    if binary and Path(binary).name.lower().startswith("blender"):
        script = PACKAGE_PARENT / "scripts" / "blender_retarget.py"
        return [binary, "-b", "--factory-startup", "-P", str(script), "--"]
    return [sys.executable, "-m", "selfcontact_retarget"]


def _last_error(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for line in reversed(lines):
        if line.startswith(("ERROR", "Error", "Traceback")) or "Error:" in line:
            return line
    return lines[-1] if lines else "no output"


class _Launcher:
    """Starts the jobs' processes until told to stop, then ends the running ones."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stopping = False
        self._running: set[subprocess.Popen] = set()

    @property
    def stopping(self) -> bool:
        return self._stopping

    def run(self, args: Sequence[str], env: dict[str, str]) -> tuple[int, str] | None:
        """Run ``args`` to its end: (exit status, output), or None when stopping already."""
        with self._lock:
            if self._stopping:
                return None
            # A session of its own: a terminal's Ctrl-C reaches the batch, which ends the job.
            proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, text=True, env=env,
                                    start_new_session=os.name == "posix")
            self._running.add(proc)
        try:
            output, _ = proc.communicate()
        finally:
            with self._lock:
                self._running.discard(proc)
        return proc.returncode, output

    def stop(self) -> None:
        """Start no more processes; SIGTERM the running ones, SIGKILL them after a grace."""
        with self._lock:
            self._stopping = True
            running = list(self._running)
        for proc in running:
            proc.terminate()
        deadline = time.monotonic() + TERMINATE_GRACE_S
        for proc in running:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()


def _written_since(path: Path, since: float) -> bool:
    """Whether ``path`` exists and was written at ``since`` (a ``time.time()``) or later."""
    try:
        return path.stat().st_mtime >= since
    except FileNotFoundError:
        return False


def _discard_outputs(job: BatchJob, since: float) -> None:
    """Remove what an interrupted job wrote: its report and .blend (and Blender's ``.blend@``
    temporary) when written after ``since`` (an earlier run's are kept)."""
    job.out_blend.with_name(job.out_blend.name + "@").unlink(missing_ok=True)
    for output in (job.report, job.out_blend):
        if _written_since(output, since):
            output.unlink(missing_ok=True)


def _run_job(job: BatchJob, user: Path | None, command: Sequence[str], reduce_degrees: float,
             launcher: _Launcher, bone_map: Path | None = None,
             clip_options: Sequence[str] | None = None, force: bool = False) -> JobResult:
    start = time.perf_counter()
    args = [*command, *retarget_arguments(None if user is None else str(user), job.avatar,
                                          str(job.take), str(job.out_blend), str(job.report),
                                          reduce_degrees,
                                          None if bone_map is None else str(bone_map),
                                          clip_options, force)]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PACKAGE_PARENT),
                                                    env.get("PYTHONPATH", "")) if p)
    started_at = time.time() - 1.0  # file times may be coarser than the clock
    ran = launcher.run(args, env)
    if ran is None:
        return JobResult(str(job.take), job.avatar, False, 0.0, "not started",
                         state="not started")
    returncode, output = ran
    job.log.write_text(output, encoding="utf-8")
    seconds = time.perf_counter() - start
    if launcher.stopping and returncode != 0:
        _discard_outputs(job, started_at)
        return JobResult(str(job.take), job.avatar, False, seconds, "interrupted",
                         state="interrupted")
    if returncode != 0 or not _written_since(job.report, started_at):
        return JobResult(str(job.take), job.avatar, False, seconds,
                         f"exit {returncode}: {_last_error(output)}", state="failed")
    doc = json.loads(job.report.read_text(encoding="utf-8"))
    return JobResult(str(job.take), job.avatar, True, seconds, "",
                     doc["contact_gap_mm"]["median"], doc["baseline_contact_gap_mm"]["median"],
                     str(job.out_blend))


def summary_table(results: Sequence[JobResult]) -> str:
    """The end-of-batch table: one row per job."""
    rows = [("take", "avatar", "result", "gap mm", "baseline mm", "s")]
    for r in results:
        rows.append((Path(r.take).name, Path(r.avatar).name, "ok" if r.ok else "FAILED",
                     "" if r.contact_gap_mm is None else f"{r.contact_gap_mm:.1f}",
                     "" if r.baseline_contact_gap_mm is None else
                     f"{r.baseline_contact_gap_mm:.1f}", f"{r.seconds:.1f}"))
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for r in results:
        if not r.ok:
            lines.append(f"FAILED {Path(r.take).name} onto {r.avatar}: {r.error}")
    return "\n".join(lines)


def _state_counts(results: Sequence[JobResult]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in results:
        counts[r.state] = counts.get(r.state, 0) + 1
    return counts


def write_summary(path: Path, results: Sequence[JobResult], **extra: object) -> None:
    """``summary.json``: every job in order, ``failed`` (how many did not succeed), the count
    of each state, and the jobs that did not succeed by state (``"failed": ["<take> onto
    <avatar>: <error>"]``, ``"missing": [...]``, ...), atomically."""
    not_ok: dict[str, list[str]] = {}
    for r in results:
        if not r.ok:
            not_ok.setdefault(r.state, []).append(
                f"{Path(r.take).name} onto {r.avatar}" + (f": {r.error}" if r.error else ""))
    doc = {"jobs": [asdict(r) for r in results], "failed": sum(1 for r in results if not r.ok),
           "states": _state_counts(results), "not_ok": not_ok, **extra}
    write_json_atomic(path, doc)


def write_json_atomic(path: Path, doc: object) -> None:
    """Write ``doc`` as JSON atomically (a reader sees the old file or the whole new one)."""
    write_text_atomically(path, json.dumps(doc, indent=1))


@contextmanager
def _signals_raise() -> Iterator[list[int]]:
    """Within: the first SIGINT or SIGTERM raises KeyboardInterrupt (later ones are ignored);
    yields the list that receives the signal's number. Signal handlers can only be set from
    the main thread; elsewhere nothing changes."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return

    def handler(signum: int, frame: object) -> None:
        if not caught:
            caught.append(signum)
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield caught
    finally:
        for s, h in previous.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)


def _result_after_stop(job: BatchJob, future: Future | None) -> JobResult:
    """A job's result once the pool has stopped: what it returned, or "not started"."""
    if future is not None and future.done() and not future.cancelled():
        try:
            return future.result()
        except Exception as exc:
            return JobResult(str(job.take), job.avatar, False, 0.0, str(exc), state="failed")
    return JobResult(str(job.take), job.avatar, False, 0.0, "not started", state="not started")


def _check_results_absent(jobs: Sequence[BatchJob], out_dir: Path, force: bool) -> None:
    """ValueError naming the jobs' results already in ``out_dir``, unless ``force``."""
    held = [p.name for job in jobs for p in (job.out_blend, job.report) if p.exists()]
    if held and not force:
        shown = ", ".join(held[:3]) + (f" and {len(held) - 3} more" if len(held) > 3 else "")
        raise ValueError(f"--out {out_dir}: {len(held)} results of this batch are already "
                         f"there ({shown}); expected a new folder, or --force to replace them")


def run_batch(user: Path | None, avatars: Sequence[str], takes: Sequence[Path], out_dir: Path,
              workers: int | None = None, say: Callable[[str], None] = print,
              command: Sequence[str] | None = None, reduce_degrees: float = 0.0,
              bone_map: Path | None = None, clips: bool = False,
              clip_options: Sequence[str] = (), force: bool = False) -> list[JobResult]:
    """Run every take onto every avatar with ``workers`` processes at once (default: the CPU
    count, at most the number of jobs); returns the results in job order. ``bone_map``, a bone
    map file, maps every avatar. With ``clips``, ``takes`` are mocap clips (``retarget
    --source``, with ``clip_options``) and ``user`` is not used. A job's results already in
    ``out_dir`` are a ValueError before any job runs, unless ``force`` replaces them. Raises
    :class:`BatchInterruptedError` (after writing ``summary.json``) on SIGINT or SIGTERM."""
    if not avatars or not takes:
        raise ValueError("expected at least one avatar and one take or clip")
    if not clips and (user is None or not Path(user).is_file()):
        raise ValueError(f"--user {user}: no such file")
    if bone_map is not None:
        from ..core.formats.bone_map_file import load_bone_map

        load_bone_map(bone_map)  # a bad map fails once here, not in every job
        bone_map = Path(bone_map).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(takes, avatars, out_dir)
    _check_results_absent(jobs, out_dir, force)
    n = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    cmd = list(command) if command is not None else default_command()
    say(f"batch: {len(jobs)} jobs ({len(takes)} takes x {len(avatars)} avatars) on {n} "
        "workers")
    results: dict[int, JobResult] = {}
    start = time.perf_counter()
    launcher = _Launcher()
    pool = ThreadPoolExecutor(max_workers=n)
    futures: dict[Future, int] = {}
    with _signals_raise() as caught:
        try:
            futures = {pool.submit(_run_job, job, user, cmd, reduce_degrees, launcher,
                                   bone_map, list(clip_options) if clips else None, force): k
                       for k, job in enumerate(jobs)}
            for future in as_completed(futures):
                k = futures[future]
                try:
                    result = future.result()
                except Exception as exc:  # a job that could not even start
                    result = JobResult(str(jobs[k].take), jobs[k].avatar, False, 0.0, str(exc),
                                       state="failed")
                results[k] = result
                mark = "ok" if result.ok else "FAILED"
                say(f"[{len(results)}/{len(jobs)}] {mark} {Path(result.take).name} onto "
                    f"{result.avatar} ({result.seconds:.1f} s)"
                    + ("" if result.ok else f": {result.error}"))
        except KeyboardInterrupt:
            launcher.stop()
            pool.shutdown(wait=True, cancel_futures=True)
            for k, job in enumerate(jobs):
                if k not in results:
                    results[k] = _result_after_stop(job, next(
                        (f for f, i in futures.items() if i == k), None))
            ordered = [results[k] for k in range(len(jobs))]
            write_summary(out_dir / "summary.json", ordered, interrupted=True)
            raise BatchInterruptedError(caught[0] if caught else signal.SIGINT, ordered,
                                   out_dir / "summary.json") from None
        finally:
            pool.shutdown(wait=True)
    ordered = [results[k] for k in range(len(jobs))]
    say(summary_table(ordered))
    failed = sum(1 for r in ordered if not r.ok)
    say(f"batch: {len(jobs) - failed} ok, {failed} failed in "
        f"{time.perf_counter() - start:.1f} s")
    write_summary(out_dir / "summary.json", ordered)
    return ordered
