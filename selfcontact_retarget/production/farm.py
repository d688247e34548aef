"""The batch past one machine: takes x avatars as a farm job (bpy-free).

``batch --plan DIR`` writes DIR as a job bundle of Open Job Description (the job-template
specification AWS Deadline Cloud runs), with what other farms need beside it:

- ``template.yaml``: one step, ``Retarget``, whose task parameter space is take x avatar; each
  task runs ``{{Param.Executable}}`` on ``scripts/blender_retarget.py`` (Blender as
  ``blender -b --factory-startup --python-exit-code 1 -P SCRIPT -- retarget ...``, or a Python
  with bpy as ``python SCRIPT -- retarget ...``, by the executable the plan was made for). Job
  parameters: ``Executable``, ``PackageRoot`` (the folder holding ``scripts/`` and the package,
  as the workers see it), ``InputDir`` (the folder all inputs lie under) and ``OutputDir``;
- ``parameter_values.yaml`` and ``asset_references.yaml``: this plan's values and its input
  files and output folder, in the layout of a Deadline Cloud job bundle;
- ``commands.txt``: the same tasks, one POSIX shell command a line (OpenCue's ``cuecmd``, GNU
  parallel, ``xargs -P``, any farm that takes a list of commands);
- ``plan.json``: the tasks with their output names and inputs' digests, which
  ``batch --collect DIR`` reads.

Every task is ``retarget ... --if-changed``, run by :func:`run_task`: idempotent and safe to retry
on another worker. Its outputs are written under temporary names and renamed into place, the
.blend first and the report last, the report recording the digest of the task's inputs (the
bytes of the performer's profile, the take and the avatar file, the armature, the key reduction
and the package version; no paths, so a worker that sees the files elsewhere computes the same
digest). A task whose .blend exists and whose report records the same digest is skipped. A task
that fails leaves nothing under its output names, only ``<report>.failed.json`` with the error;
one killed outright leaves at most temporary files, which its next run removes.
:func:`collect` merges the reports into ``summary.json``: each task ok, failed, stale (outputs
from other inputs) or missing.
"""

from __future__ import annotations

import functools
import glob
import hashlib
import json
import logging
import os
import secrets
import shlex
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..version import __version__
from .jobs import (
    PACKAGE_PARENT,
    JobResult,
    avatar_label,
    parse_avatar_spec,
    plan_jobs,
    retarget_arguments,
    write_json_atomic,
    write_summary,
)

__all__ = ["FarmPlan", "FarmTask", "collect", "failure_record", "file_digest", "inputs_digest",
           "job_template", "outputs_current", "plan_farm", "run_task", "task_command", "to_yaml",
           "write_bundle"]

logger = logging.getLogger(__name__)

SPECIFICATION = "jobtemplate-2023-09"
PLAN_FORMAT = "selfcontact_retarget.farm_plan"
STEP = "Retarget"
# Open Job Description 2023-09: a task parameter's list of values holds at most 1024 items.
MAX_RANGE = 1024
BUNDLE_FILES = ("template.yaml", "parameter_values.yaml", "asset_references.yaml",
                "commands.txt", "plan.json")


@dataclass(frozen=True)
class FarmTask:
    """One take onto one avatar: as given here, as named under the input folder (POSIX
    separators), the output base name and the digest of its inputs."""

    take: str
    avatar: str
    take_name: str
    avatar_name: str
    base: str
    digest: str


@dataclass(frozen=True)
class FarmPlan:
    """Everything a bundle says: where the inputs, outputs and package are on this machine,
    the executable, the key reduction, the tasks (take-major order, as ``batch`` runs) and the
    bone map every task applies (its name under the input folder), if any."""

    user_name: str
    input_dir: Path
    out_dir: Path
    package_root: Path
    executable: str
    reduce_degrees: float
    tasks: tuple[FarmTask, ...]
    map_name: str | None = None

    @property
    def runs_blender(self) -> bool:
        """Whether the executable is Blender's binary (else a Python with bpy)."""
        return Path(self.executable).name.lower().startswith("blender")


# ------------------------------------------------------------------------ the task's side


def file_digest(path: Path) -> str:
    """The SHA-256 (hex) of a file's bytes; OSError when it cannot be read."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def inputs_digest(user: Path, take: Path, avatar: str, reduce_degrees: float,
                  digest_of: Callable[[Path], str] = file_digest,
                  bone_map: Path | None = None) -> str:
    """The SHA-256 (hex) of what a task's result depends on: the package version, the bytes of
    the performer's profile, the take, the avatar file and the bone map if one is given (each
    through ``digest_of``), the armature named in ``avatar`` (``FILE[:ARMATURE]``) and the key
    reduction."""
    file, armature = parse_avatar_spec(avatar)
    h = hashlib.sha256(f"selfcontact_retarget {__version__}\n".encode())
    files = [("user", Path(user)), ("take", Path(take)), ("avatar", file)]
    if bone_map is not None:  # absent, the digest is the one of a plan without a map
        files.append(("map", Path(bone_map)))
    for role, path in files:
        h.update(f"{role} {digest_of(path)}\n".encode())
    h.update(f"armature {armature or ''}\nreduce {float(reduce_degrees)!r}\n".encode())
    return h.hexdigest()


def failure_record(report: Path) -> Path:
    """Where a failed task says why: ``<report stem>.failed.json`` beside the report."""
    return report.with_name(f"{report.stem}.failed.json")


def _read_json(path: Path) -> dict | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def outputs_current(out_blend: Path, report: Path, digest: str) -> bool:
    """Whether ``out_blend`` exists and ``report`` records ``digest`` as its inputs'."""
    doc = _read_json(report)
    return doc is not None and doc.get("inputs_digest") == digest and out_blend.is_file()


def _remove_partials(*outputs: Path) -> None:
    """Remove the temporary files earlier runs of a task left (a run killed outright): every
    temporary name of an output starts ``.<name>.``."""
    for out in outputs:
        for stale in out.parent.glob(f".{glob.escape(out.name)}.*"):
            stale.unlink(missing_ok=True)


def run_task(user: Path, avatar: str, take: Path, out_blend: Path, report: Path,
             reduce_degrees: float, work: Callable[[Path], dict],
             say: Callable[[str], None] = lambda line: None,
             bone_map: Path | None = None) -> bool:
    """Run one task idempotently: skip it (False) when its outputs are current, else call
    ``work(temporary .blend path)`` for the report document, rename the .blend into place and
    write the report with ``inputs_digest`` (True). When ``work`` raises, nothing is left under
    the output names and the failure record holds the error (an interrupt leaves no record);
    the exception goes on."""
    failure = failure_record(report)
    try:
        digest = inputs_digest(user, take, avatar, reduce_degrees, bone_map=bone_map)
    except OSError as exc:
        _record_failure(failure, user, avatar, take, None, exc)
        raise
    if outputs_current(out_blend, report, digest):
        say(f"{out_blend.name}: up to date (inputs digest {digest[:12]}); skipped")
        return False
    out_blend.parent.mkdir(parents=True, exist_ok=True)
    report.parent.mkdir(parents=True, exist_ok=True)
    _remove_partials(out_blend, report)
    tmp = out_blend.with_name(f".{out_blend.name}.{os.getpid()}-{secrets.token_hex(4)}"
                              ".part.blend")
    try:
        doc = dict(work(tmp))
        if not tmp.is_file():
            raise RuntimeError(f"the retargeting wrote no {tmp.name}")
        doc.update(out=str(out_blend), inputs_digest=digest)
        os.replace(tmp, out_blend)
        write_json_atomic(report, doc)
        failure.unlink(missing_ok=True)
        say(f"{out_blend.name}: in place (inputs digest {digest[:12]})")
    except BaseException as exc:
        for partial in (tmp, tmp.with_name(tmp.name + "@")):  # Blender saves via "<file>@"
            partial.unlink(missing_ok=True)
        if isinstance(exc, Exception):
            _record_failure(failure, user, avatar, take, digest, exc)
        raise
    return True


def _record_failure(path: Path, user: Path, avatar: str, take: Path, digest: str | None,
                    exc: Exception) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"ok": False, "error": str(exc) or type(exc).__name__,
                             "inputs_digest": digest, "user": str(user), "avatar": avatar,
                             "take": str(take)})


# ----------------------------------------------------------------------------- the plan


def plan_farm(user: Path, avatars: Sequence[str], takes: Sequence[Path], out_dir: Path,
              executable: str = "blender", reduce_degrees: float = 0.0,
              package_root: Path = PACKAGE_PARENT, bone_map: Path | None = None) -> FarmPlan:
    """Every take onto every avatar as farm tasks, each applying ``bone_map`` if given;
    ValueError when an input is missing, two tasks would write the same files or a list is
    longer than a task parameter may be."""
    if not avatars or not takes:
        raise ValueError("expected at least one avatar and one take")
    files = [Path(user), *map(Path, takes), *(parse_avatar_spec(a)[0] for a in avatars)]
    if bone_map is not None:
        files.append(Path(bone_map))
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ValueError(f"expected input files; not found: {', '.join(missing)}")
    for what, items in (("takes", takes), ("avatars", avatars)):
        if len(items) > MAX_RANGE:
            raise ValueError(f"{len(items)} {what}: a farm job's task parameter holds at most "
                             f"{MAX_RANGE}; split the batch")
    jobs = plan_jobs(takes, avatars, out_dir)  # refuses two tasks writing the same files
    input_dir = Path(os.path.commonpath([os.path.abspath(f.parent) for f in files]))
    if input_dir == Path(input_dir.anchor):
        logger.warning("the inputs share no folder but %s; on a farm, keep them under one "
                       "project folder (InputDir) that the workers see or that is attached",
                       input_dir)
    if os.sep in executable or (os.altsep or os.sep) in executable:
        executable = os.path.abspath(executable)  # not resolved: a venv's python stays its own

    def name(path: Path) -> str:
        return Path(os.path.abspath(path)).relative_to(input_dir).as_posix()

    def avatar_name(spec: str) -> str:
        file, armature = parse_avatar_spec(spec)
        return name(file) + (f":{armature}" if armature else "")

    digest_once = functools.cache(file_digest)  # each file read once, however many tasks
    tasks = tuple(
        FarmTask(str(job.take), job.avatar, name(job.take), avatar_name(job.avatar),
                 job.out_blend.stem,
                 inputs_digest(Path(user), job.take, job.avatar, reduce_degrees, digest_once,
                               bone_map))
        for job in jobs)
    return FarmPlan(name(Path(user)), input_dir, Path(os.path.abspath(out_dir)),
                    Path(os.path.abspath(package_root)), executable, float(reduce_degrees),
                    tasks, None if bone_map is None else name(Path(bone_map)))


def _command(plan: FarmPlan, executable: str, package_root: str, input_dir: str,
             output_dir: str, take: str, avatar: str, base: str) -> list[str]:
    """A task's command line from its parts (paths or OpenJD format strings alike)."""
    def join(folder: str, name: str) -> str:
        return f"{folder.rstrip('/')}/{name}"

    script = join(package_root, "scripts/blender_retarget.py")
    launch = (["-b", "--factory-startup", "--python-exit-code", "1", "-P", script, "--"]
              if plan.runs_blender else [script, "--"])
    return [executable, *launch,
            *retarget_arguments(join(input_dir, plan.user_name), join(input_dir, avatar),
                                join(input_dir, take), join(output_dir, f"{base}.blend"),
                                join(output_dir, f"{base}.json"), plan.reduce_degrees,
                                None if plan.map_name is None
                                else join(input_dir, plan.map_name)),
            "--if-changed"]


def task_command(plan: FarmPlan, task: FarmTask) -> list[str]:
    """One task's command line on this machine (a line of ``commands.txt``)."""
    return _command(plan, plan.executable, plan.package_root.as_posix(),
                    plan.input_dir.as_posix(), plan.out_dir.as_posix(), task.take_name,
                    task.avatar_name, task.base)


def _unique(items: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(items))


def job_template(plan: FarmPlan) -> dict:
    """The OpenJD job template (2023-09) of ``plan`` as a document."""
    takes = _unique([t.take_name for t in plan.tasks])
    avatars = _unique([t.avatar_name for t in plan.tasks])
    labels = {t.avatar_name: avatar_label(t.avatar) for t in plan.tasks}
    command = _command(plan, "{{Param.Executable}}", "{{Param.PackageRoot}}",
                       "{{Param.InputDir}}", "{{Param.OutputDir}}", "{{Task.Param.Take}}",
                       "{{Task.Param.Avatar}}", "{{Task.Param.TakeStem}}__"
                       "{{Task.Param.AvatarLabel}}")
    form = ("Blender's binary (run as blender -b --factory-startup --python-exit-code 1 -P "
            "SCRIPT -- ...)" if plan.runs_blender else
            "a Python with bpy and the package's dependencies (run as python SCRIPT -- ...)")
    return {
        "specificationVersion": SPECIFICATION,
        "name": f"selfcontact_retarget: {len(takes)} takes x {len(avatars)} avatars",
        "description": "Retarget every take onto every avatar (made by selfcontact_retarget "
                       "batch --plan; merge the results with batch --collect).",
        "parameterDefinitions": [
            {"name": "Executable", "type": "STRING", "minLength": 1, "default": plan.executable,
             "description": f"What runs each task: {form}."},
            {"name": "PackageRoot", "type": "PATH", "objectType": "DIRECTORY",
             "dataFlow": "NONE", "description": "The folder holding scripts/blender_retarget.py "
             "and the selfcontact_retarget package, as the workers see it."},
            {"name": "InputDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "NONE",
             "description": "The folder the performer's profile, the takes and the avatars "
             "lie under (asset_references.yaml lists the files)."},
            {"name": "OutputDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "OUT",
             "description": "Where each task writes <take>__<avatar>.blend and .json."},
        ],
        "steps": [{
            "name": STEP,
            "parameterSpace": {
                "taskParameterDefinitions": [
                    {"name": "Take", "type": "STRING", "range": takes},
                    {"name": "TakeStem", "type": "STRING",
                     "range": [Path(t).stem for t in takes]},
                    {"name": "Avatar", "type": "STRING", "range": avatars},
                    {"name": "AvatarLabel", "type": "STRING",
                     "range": [labels[a] for a in avatars]},
                ],
                "combination": "(Take, TakeStem) * (Avatar, AvatarLabel)",
            },
            "script": {"actions": {"onRun": {"command": command[0], "args": command[1:]}}},
        }],
    }


# ---------------------------------------------------------------------------- the files


def _scalar(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if value is None:
        return "null"
    if value == [] or value == {}:
        return json.dumps(value)
    return json.dumps(str(value))  # a JSON string is a YAML double-quoted scalar


def to_yaml(value: object, indent: int = 0) -> list[str]:
    """Block-style YAML lines of a document of dicts, lists and scalars (strings quoted)."""
    pad = " " * indent
    nested = (dict, list)
    lines: list[str] = []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, nested) and item:
                lines += [f"{pad}{key}:", *to_yaml(item, indent + 2)]
            else:
                lines.append(f"{pad}{key}: {_scalar(item)}")
    elif isinstance(value, list):
        for item in value:
            if isinstance(item, nested) and item:
                sub = to_yaml(item, indent + 2)
                lines += [f"{pad}- {sub[0].lstrip()}", *sub[1:]]
            else:
                lines.append(f"{pad}- {_scalar(item)}")
    else:
        lines.append(pad + _scalar(value))
    return lines


def write_bundle(plan: FarmPlan, bundle: Path) -> list[Path]:
    """Write the job bundle of ``plan`` into the folder ``bundle`` (made if missing; a folder
    already holding a bundle is refused); returns the files written."""
    bundle = Path(bundle)
    held = [name for name in BUNDLE_FILES if (bundle / name).exists()]
    if held:
        raise ValueError(f"--plan {bundle}: already holds a job bundle ({', '.join(held)}); "
                         "expected a new or empty folder")
    bundle.mkdir(parents=True, exist_ok=True)
    values = {"Executable": plan.executable, "PackageRoot": str(plan.package_root),
              "InputDir": str(plan.input_dir), "OutputDir": str(plan.out_dir)}
    inputs = [plan.input_dir / plan.user_name, *(plan.input_dir / t for t in
              _unique([t.take_name for t in plan.tasks]))]
    if plan.map_name is not None:
        inputs.append(plan.input_dir / plan.map_name)
    inputs += [plan.input_dir / parse_avatar_spec(a)[0] for a in
               _unique([t.avatar_name for t in plan.tasks])]
    documents = {
        "template.yaml": to_yaml(job_template(plan)),
        "parameter_values.yaml": to_yaml({"parameterValues": [
            {"name": k, "value": v} for k, v in values.items()]}),
        "asset_references.yaml": to_yaml({"assetReferences": {
            "inputs": {"directories": [], "filenames": sorted(_unique(map(str, inputs)))},
            "outputs": {"directories": [str(plan.out_dir)]}, "referencedPaths": []}}),
        "commands.txt": [shlex.join(task_command(plan, t)) for t in plan.tasks],
    }
    written = []
    for name, lines in documents.items():
        (bundle / name).write_text("\n".join(lines) + "\n", encoding="utf-8")
        written.append(bundle / name)
    write_json_atomic(bundle / "plan.json", {
        "format": PLAN_FORMAT, "version": 1, "output_dir": str(plan.out_dir),
        "tasks": [{"take": t.take, "avatar": t.avatar, "base": t.base, "digest": t.digest}
                  for t in plan.tasks]})
    return [*written, bundle / "plan.json"]


def _task_result(task: dict, out_dir: Path) -> JobResult:
    blend, report = out_dir / f"{task['base']}.blend", out_dir / f"{task['base']}.json"
    take, avatar = task["take"], task["avatar"]
    doc = _read_json(report)
    if doc is not None and doc.get("inputs_digest") == task["digest"] and blend.is_file():
        try:
            return JobResult(take, avatar, True, float(doc.get("seconds", 0.0)), "",
                             doc["contact_gap_mm"]["median"],
                             doc["baseline_contact_gap_mm"]["median"], str(blend))
        except (KeyError, TypeError, ValueError):
            return JobResult(take, avatar, False, 0.0, f"{report}: not a task report",
                             state="failed")
    failed = _read_json(failure_record(report))
    if failed is not None:
        return JobResult(take, avatar, False, 0.0, str(failed.get("error", "failed")),
                         state="failed")
    if doc is not None or blend.exists():
        return JobResult(take, avatar, False, 0.0, "its outputs come from other inputs",
                         state="stale")
    return JobResult(take, avatar, False, 0.0, "no result", state="missing")


def collect(bundle: Path, out_dir: Path | None = None) -> tuple[list[JobResult], Path]:
    """Merge the tasks' reports of the bundle's plan (outputs in ``out_dir``, default the
    planned one) into ``summary.json`` there; returns the results in task order and its
    path."""
    plan = _read_json(Path(bundle) / "plan.json")
    if plan is None or plan.get("format") != PLAN_FORMAT:
        raise ValueError(f"--collect {bundle}: expected a folder written by batch --plan "
                         "(with its plan.json)")
    if plan.get("version") != 1:
        raise ValueError(f"--collect {bundle}: plan version {plan.get('version')!r} is not "
                         "supported (this version reads 1)")
    out = Path(out_dir) if out_dir is not None else Path(plan["output_dir"])
    if not out.is_dir():
        raise ValueError(f"--collect: the output folder {out} does not exist")
    results = [_task_result(task, out) for task in plan["tasks"]]
    write_summary(out / "summary.json", results)
    return results, out / "summary.json"
