"""The batch: every take onto every avatar, one process per job, a few at a time (bpy-free).

Each job is its own process (``python -m selfcontact_retarget retarget ...``, or Blender's
``blender -b -P scripts/blender_retarget.py -- retarget ...`` when the batch runs inside
Blender), so a job that fails, even one that crashes its interpreter, never stops the others,
and every job starts from an empty Blender scene. A progress line is printed as each job ends, a
summary table at the end, and ``summary.json`` is written beside the results.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["BatchJob", "JobResult", "default_command", "plan_jobs", "run_batch",
           "summary_table"]

PACKAGE_PARENT = Path(__file__).resolve().parents[2]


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


def _stem(avatar: str) -> str:
    file, _, armature = avatar.partition(":") if not Path(avatar).exists() else (avatar, "", "")
    name = Path(file).stem
    return f"{name}-{armature}" if armature else name


def plan_jobs(takes: Sequence[Path], avatars: Sequence[str], out_dir: Path) -> list[BatchJob]:
    """Every (take, avatar) pair with its output names ``<take>__<avatar>.blend/.json/.log``;
    ValueError when two pairs would write the same file."""
    jobs = []
    seen: dict[str, tuple[Path, str]] = {}
    for take in takes:
        for avatar in avatars:
            base = f"{Path(take).stem}__{_stem(avatar)}"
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


def _run_job(job: BatchJob, user: Path | None, command: Sequence[str], reduce_degrees: float,
             clip_options: Sequence[str] | None = None) -> JobResult:
    start = time.perf_counter()
    what = ["--user", str(user), "--take", str(job.take)] if clip_options is None else \
        ["--source", str(job.take), *clip_options]
    args = [*command, "retarget", *what, "--avatar", job.avatar, "--out", str(job.out_blend),
            "--report", str(job.report)]
    if reduce_degrees > 0:
        args += ["--reduce", str(reduce_degrees)]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PACKAGE_PARENT),
                                                    env.get("PYTHONPATH", "")) if p)
    job.report.unlink(missing_ok=True)
    proc = subprocess.run(args, capture_output=True, text=True, env=env, check=False)
    job.log.write_text(proc.stdout + proc.stderr, encoding="utf-8")
    seconds = time.perf_counter() - start
    if proc.returncode != 0 or not job.report.is_file():
        why = _last_error(proc.stderr or proc.stdout)
        return JobResult(str(job.take), job.avatar, False, seconds,
                         f"exit {proc.returncode}: {why}")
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


def run_batch(user: Path | None, avatars: Sequence[str], takes: Sequence[Path], out_dir: Path,
              workers: int | None = None, say: Callable[[str], None] = print,
              command: Sequence[str] | None = None, reduce_degrees: float = 0.0,
              clips: bool = False, clip_options: Sequence[str] = ()) -> list[JobResult]:
    """Run every take onto every avatar with ``workers`` processes at once (default: the CPU
    count, at most the number of jobs); returns the results in job order. With ``clips``,
    ``takes`` are mocap clips (``retarget --source``, with ``clip_options``) and ``user`` is
    not used."""
    if not avatars or not takes:
        raise ValueError("expected at least one avatar and one take or clip")
    if not clips and (user is None or not Path(user).is_file()):
        raise ValueError(f"--user {user}: no such file")
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(takes, avatars, out_dir)
    n = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    cmd = list(command) if command is not None else default_command()
    say(f"batch: {len(jobs)} jobs ({len(takes)} takes x {len(avatars)} avatars) on {n} "
        "workers")
    results: dict[int, JobResult] = {}
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=n) as pool:
        futures = {pool.submit(_run_job, job, user, cmd, reduce_degrees,
                               list(clip_options) if clips else None): k
                   for k, job in enumerate(jobs)}
        for future in as_completed(futures):
            k = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # a job that could not even start
                result = JobResult(str(jobs[k].take), jobs[k].avatar, False, 0.0, str(exc))
            results[k] = result
            mark = "ok" if result.ok else "FAILED"
            say(f"[{len(results)}/{len(jobs)}] {mark} {Path(result.take).name} onto "
                f"{result.avatar} ({result.seconds:.1f} s)"
                + ("" if result.ok else f": {result.error}"))
    ordered = [results[k] for k in range(len(jobs))]
    say(summary_table(ordered))
    failed = sum(1 for r in ordered if not r.ok)
    say(f"batch: {len(jobs) - failed} ok, {failed} failed in "
        f"{time.perf_counter() - start:.1f} s")
    (out_dir / "summary.json").write_text(
        json.dumps({"jobs": [asdict(r) for r in ordered], "failed": failed}, indent=1),
        encoding="utf-8")
    return ordered
