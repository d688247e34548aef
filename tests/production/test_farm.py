"""The farm job of ``batch --plan`` without Blender: the bundle's template passes openjd-model's
validation and expands to the take x avatar tasks whose command lines are commands.txt's; the
bundle files have Deadline Cloud's layout; a task (``run_task``, with a stand-in for the
retargeting) is skipped when its outputs are current, runs again when an input changed, leaves
nothing under its output names when it fails or is interrupted, and ``collect`` names each
task's state."""

from __future__ import annotations

import json
import shlex
import shutil
from pathlib import Path

import pytest

from selfcontact_retarget.production.farm import (
    collect,
    failure_record,
    inputs_digest,
    plan_farm,
    run_task,
    to_yaml,
    write_bundle,
)

yaml = pytest.importorskip("yaml")  # PyYAML comes with openjd-model (dev dependencies)
openjd_model = pytest.importorskip("openjd.model")


def _inputs(root: Path) -> tuple[Path, list[str], list[Path]]:
    """A performer, two avatars (one naming its armature) and two takes under ``root``; the
    plan only reads their bytes."""
    (root / "takes").mkdir(parents=True)
    (root / "avatars").mkdir()
    user = root / "performer.json"
    user.write_text('{"name": "performer"}')
    takes = [root / "takes" / "clap.take", root / "takes" / "chin touch.take"]
    for k, take in enumerate(takes):
        take.write_bytes(b"take %d" % k)
    (root / "avatars" / "hero.glb").write_bytes(b"glb")
    (root / "avatars" / "ogre.blend").write_bytes(b"blend")
    avatars = [str(root / "avatars" / "hero.glb"), str(root / "avatars" / "ogre.blend") + ":Rig"]
    return user, avatars, takes


@pytest.fixture
def bundle(tmp_path):
    user, avatars, takes = _inputs(tmp_path / "project")
    plan = plan_farm(user, avatars, takes, tmp_path / "results", executable="blender",
                     reduce_degrees=0.5, package_root=tmp_path / "pipeline")
    write_bundle(plan, tmp_path / "job")
    return plan, tmp_path / "job"


def _job(bundle_dir: Path):
    from openjd.model import create_job, decode_job_template, preprocess_job_parameters

    template = decode_job_template(
        template=yaml.safe_load((bundle_dir / "template.yaml").read_text()))
    values = {d["name"]: d["value"] for d in yaml.safe_load(
        (bundle_dir / "parameter_values.yaml").read_text())["parameterValues"]}
    params = preprocess_job_parameters(job_template=template, job_parameter_values=values,
                                       job_template_dir=bundle_dir.resolve(),
                                       current_working_dir=bundle_dir.resolve())
    return create_job(job_template=template, job_parameter_values=params), params


def test_template_validates_and_expands_to_the_commands_list(bundle):
    from openjd.model import StepParameterSpaceIterator, SymbolTable

    plan, bundle_dir = bundle
    job, params = _job(bundle_dir)
    (step,) = job.steps
    tasks = list(StepParameterSpaceIterator(space=step.parameterSpace))
    assert len(tasks) == 4
    commands = []
    for task in tasks:
        symbols = SymbolTable()
        for name, value in params.items():
            symbols[f"Param.{name}"] = value.value
        for name, value in task.items():
            symbols[f"Task.Param.{name}"] = value.value
        run = step.script.actions.onRun
        commands.append([run.command.resolve(symtab=symbols),
                         *(arg.resolve(symtab=symbols) for arg in run.args)])
    lines = (bundle_dir / "commands.txt").read_text().splitlines()
    assert sorted(map(shlex.split, lines)) == sorted(commands)
    first = shlex.split(lines[0])
    project = plan.input_dir
    assert first[:8] == ["blender", "-b", "--factory-startup", "--python-exit-code", "1", "-P",
                         f"{plan.package_root}/scripts/blender_retarget.py", "--"]
    assert first[8:] == [
        "retarget", "--user", f"{project}/performer.json", "--avatar",
        f"{project}/avatars/hero.glb", "--take", f"{project}/takes/clap.take", "--out",
        f"{plan.out_dir}/clap__hero.blend", "--report", f"{plan.out_dir}/clap__hero.json",
        "--reduce", "0.5", "--if-changed"]
    # the armature named on an avatar travels with it and names its outputs
    assert any(f"{project}/avatars/ogre.blend:Rig" in c and
               f"{plan.out_dir}/chin touch__ogre-Rig.blend" in c for c in commands)


def test_bundle_files_have_deadline_clouds_layout(bundle):
    plan, bundle_dir = bundle
    values = yaml.safe_load((bundle_dir / "parameter_values.yaml").read_text())
    assert values == {"parameterValues": [
        {"name": "Executable", "value": "blender"},
        {"name": "PackageRoot", "value": str(plan.package_root)},
        {"name": "InputDir", "value": str(plan.input_dir)},
        {"name": "OutputDir", "value": str(plan.out_dir)}]}
    refs = yaml.safe_load((bundle_dir / "asset_references.yaml").read_text())["assetReferences"]
    project = plan.input_dir
    assert sorted(refs["inputs"]["filenames"]) == sorted(str(project / p) for p in (
        "performer.json", "takes/clap.take", "takes/chin touch.take", "avatars/hero.glb",
        "avatars/ogre.blend"))
    assert refs["outputs"]["directories"] == [str(plan.out_dir)]
    template = yaml.safe_load((bundle_dir / "template.yaml").read_text())
    dataflow = {p["name"]: p.get("dataFlow") for p in template["parameterDefinitions"]}
    assert dataflow == {"Executable": None, "PackageRoot": "NONE", "InputDir": "NONE",
                        "OutputDir": "OUT"}


def test_a_python_with_bpy_runs_the_script_itself(tmp_path):
    user, avatars, takes = _inputs(tmp_path / "project")
    python = tmp_path / "venv" / "bin" / "python3"
    plan = plan_farm(user, avatars[:1], takes[:1], tmp_path / "out", executable=str(python))
    write_bundle(plan, tmp_path / "job")
    (line,) = (tmp_path / "job" / "commands.txt").read_text().splitlines()
    args = shlex.split(line)
    assert args[:4] == [str(python), f"{plan.package_root}/scripts/blender_retarget.py", "--",
                        "retarget"]
    _job(tmp_path / "job")  # validates


def test_the_plan_refuses_what_it_cannot_run(tmp_path, bundle):
    user, avatars, takes = _inputs(tmp_path / "other")
    with pytest.raises(ValueError, match=r"not found: .*nowhere\.take"):
        plan_farm(user, avatars, [*takes, tmp_path / "nowhere.take"], tmp_path / "out")
    (tmp_path / "other" / "again").mkdir()
    shutil.copy(takes[0], tmp_path / "other" / "again" / "clap.take")
    with pytest.raises(ValueError, match="same files"):
        plan_farm(user, avatars, [takes[0], tmp_path / "other" / "again" / "clap.take"],
                  tmp_path / "out")
    plan, bundle_dir = bundle
    before = (bundle_dir / "template.yaml").read_bytes()
    with pytest.raises(ValueError, match="already holds a job bundle"):
        write_bundle(plan, bundle_dir)
    assert (bundle_dir / "template.yaml").read_bytes() == before


def test_yaml_writer_round_trips_awkward_strings():
    doc = {"a": ["plain", "colon: here", "# hash", "{{Param.X}}/y", "quote \" and 'single'",
                 "ünï", "", "- dash", "true", "1.5", "null"],
           "nested": [{"k": 1, "f": 0.25, "b": True, "n": None, "e": [], "d": {}}],
           "lists": [[1, 2], ["x"]]}
    assert yaml.safe_load("\n".join(to_yaml(doc))) == doc


# ------------------------------------------------------------------------ the task's side


def _fake_retarget(calls: list[Path], gap: float = 4.0):
    def work(tmp_blend: Path) -> dict:
        calls.append(tmp_blend)
        tmp_blend.write_bytes(b"BLENDER %d" % len(calls))
        return {"contact_gap_mm": {"median": gap}, "baseline_contact_gap_mm": {"median": 9.0},
                "seconds": 1.5, "out": str(tmp_blend)}
    return work


def test_a_task_is_skipped_when_current_and_rerun_when_an_input_changes(tmp_path):
    user, avatars, takes = _inputs(tmp_path / "project")
    out, report = tmp_path / "out" / "t.blend", tmp_path / "out" / "t.json"
    calls: list[Path] = []
    assert run_task(user, avatars[1], takes[0], out, report, 0.0, _fake_retarget(calls))
    assert out.read_bytes() == b"BLENDER 1"
    doc = json.loads(report.read_text())
    assert doc["out"] == str(out)
    assert doc["inputs_digest"] == inputs_digest(user, takes[0], avatars[1], 0.0)
    assert sorted(p.name for p in out.parent.iterdir()) == ["t.blend", "t.json"]
    said: list[str] = []
    assert not run_task(user, avatars[1], takes[0], out, report, 0.0, _fake_retarget(calls),
                        said.append)
    assert len(calls) == 1 and "up to date" in said[0]
    # another reduction, another armature or other take bytes: the task runs again
    assert run_task(user, avatars[1], takes[0], out, report, 0.5, _fake_retarget(calls))
    assert run_task(user, avatars[1][:-4] + ":Other", takes[0], out, report, 0.5,
                    _fake_retarget(calls))
    takes[0].write_bytes(b"edited take")
    assert run_task(user, avatars[1][:-4] + ":Other", takes[0], out, report, 0.5,
                    _fake_retarget(calls))
    assert len(calls) == 4 and out.read_bytes() == b"BLENDER 4"
    # a lost .blend is made again even though the report is current
    out.unlink()
    assert run_task(user, avatars[1][:-4] + ":Other", takes[0], out, report, 0.5,
                    _fake_retarget(calls))


def test_the_digest_reads_bytes_not_paths(tmp_path):
    user, avatars, takes = _inputs(tmp_path / "here")
    shutil.copytree(tmp_path / "here", tmp_path / "worker" / "mnt")
    moved = tmp_path / "worker" / "mnt"
    assert inputs_digest(user, takes[0], avatars[1], 0.0) == inputs_digest(
        moved / "performer.json", moved / "takes" / "clap.take",
        str(moved / "avatars" / "ogre.blend") + ":Rig", 0.0)


@pytest.mark.parametrize("error", [ValueError("the take has no frames"), KeyboardInterrupt()])
def test_a_failed_or_interrupted_task_leaves_no_output(tmp_path, error):
    user, avatars, takes = _inputs(tmp_path / "project")
    out, report = tmp_path / "out" / "t.blend", tmp_path / "out" / "t.json"
    (tmp_path / "out").mkdir()
    stale = tmp_path / "out" / ".t.blend.999-dead.part.blend"  # left by a run killed outright
    stale.write_bytes(b"half")

    def work(tmp_blend: Path) -> dict:
        assert not stale.exists()
        tmp_blend.write_bytes(b"half a file")
        tmp_blend.with_name(tmp_blend.name + "@").write_bytes(b"half")
        raise error

    with pytest.raises(type(error)):
        run_task(user, avatars[0], takes[0], out, report, 0.0, work)
    left = sorted(p.name for p in out.parent.iterdir())
    if isinstance(error, KeyboardInterrupt):
        assert left == []
    else:
        assert left == ["t.failed.json"]
        record = json.loads(failure_record(report).read_text())
        assert record["error"] == "the take has no frames" and record["ok"] is False
        # the retry that succeeds removes the record
        assert run_task(user, avatars[0], takes[0], out, report, 0.0, _fake_retarget([]))
        assert sorted(p.name for p in out.parent.iterdir()) == ["t.blend", "t.json"]


def test_collect_names_every_tasks_state(bundle):
    plan, bundle_dir = bundle
    out = plan.out_dir
    ok, failed, stale, missing = plan.tasks
    # the stale task runs on a take edited after the plan was made
    (plan.input_dir / stale.take_name).write_bytes(b"edited after the plan")
    for task in (ok, stale):
        take = plan.input_dir / task.take_name
        run_task(plan.input_dir / plan.user_name, str(plan.input_dir / task.avatar_name), take,
                 out / f"{task.base}.blend", out / f"{task.base}.json", plan.reduce_degrees,
                 _fake_retarget([]))

    def broken(tmp_blend: Path) -> dict:
        raise ValueError("corrupt avatar")

    with pytest.raises(ValueError):
        run_task(plan.input_dir / plan.user_name, str(plan.input_dir / failed.avatar_name),
                 plan.input_dir / failed.take_name, out / f"{failed.base}.blend",
                 out / f"{failed.base}.json", plan.reduce_degrees, broken)
    results, summary = collect(bundle_dir)
    assert [r.state for r in results] == ["ok", "failed", "stale", "missing"]
    assert results[0].ok and results[0].contact_gap_mm == 4.0
    assert results[0].out == str(out / f"{ok.base}.blend")
    assert results[1].error == "corrupt avatar"
    doc = json.loads(summary.read_text())
    assert doc["failed"] == 3 and doc["states"] == {"ok": 1, "failed": 1, "stale": 1,
                                                    "missing": 1}
    assert doc["not_ok"]["missing"] == [f"{Path(missing.take).name} onto {missing.avatar}: "
                                        "no result"]
    with pytest.raises(ValueError, match="written by batch --plan"):
        collect(out)


def test_the_command_line_plans_and_collects(tmp_path, capsys, caplog):
    from selfcontact_retarget.cli import main

    user, avatars, takes = _inputs(tmp_path / "project")
    inputs = ["--user", str(user), "--avatars", *avatars, "--takes", *map(str, takes)]
    assert main(["batch", *inputs, "--out", str(tmp_path / "out"), "--plan",
                 str(tmp_path / "job")]) == 0
    assert "planned 4 tasks" in capsys.readouterr().out
    assert main(["batch", *inputs, "--out", str(tmp_path / "out"), "--plan",
                 str(tmp_path / "job")]) == 1  # an existing bundle is never overwritten
    (tmp_path / "out").mkdir()
    assert main(["batch", "--collect", str(tmp_path / "job")]) == 1
    assert "collect: 0 ok, 4 not ok" in capsys.readouterr().out
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert doc["states"] == {"missing": 4}
    caplog.clear()
    assert main(["batch", "--user", str(user), "--out", str(tmp_path / "o")]) == 1
    assert main(["batch", *inputs, "--out", str(tmp_path / "o"), "--executable", "blender"]) == 1
    assert [r.getMessage() for r in caplog.records] == [
        "batch needs --avatars, --takes or --sources (or --collect BUNDLE)",
        "--executable names what runs a planned job's tasks; it goes with --plan BUNDLE"]


def test_a_planned_job_carries_the_bone_map_into_every_task_and_its_digest(tmp_path):
    from selfcontact_retarget.cli import main

    user, avatars, takes = _inputs(tmp_path / "project")
    bone_map = tmp_path / "project" / "maps" / "rig_map.json"
    bone_map.parent.mkdir()
    bone_map.write_text('{"format": "selfcontact_retarget.bone_map"}')
    assert main(["batch", "--user", str(user), "--avatars", *avatars, "--takes",
                 *map(str, takes), "--out", str(tmp_path / "out"), "--map", str(bone_map),
                 "--plan", str(tmp_path / "job")]) == 0
    lines = (tmp_path / "job" / "commands.txt").read_text().splitlines()
    for line in lines:
        argv = shlex.split(line)
        assert argv[argv.index("--map") + 1] == str(bone_map)
    _job(tmp_path / "job")  # the template with the map still validates
    template = yaml.safe_load((tmp_path / "job" / "template.yaml").read_text())
    args = template["steps"][0]["script"]["actions"]["onRun"]["args"]
    assert args[args.index("--map") + 1] == "{{Param.InputDir}}/maps/rig_map.json"
    refs = yaml.safe_load((tmp_path / "job" / "asset_references.yaml").read_text())
    assert str(bone_map) in refs["assetReferences"]["inputs"]["filenames"]
    # the map is one of the task's inputs: the digest changes with its bytes, not without it
    plan = json.loads((tmp_path / "job" / "plan.json").read_text())
    digest = plan["tasks"][0]["digest"]
    take, avatar = plan["tasks"][0]["take"], plan["tasks"][0]["avatar"]
    assert digest == inputs_digest(user, Path(take), avatar, 0.0, bone_map=bone_map)
    assert digest != inputs_digest(user, Path(take), avatar, 0.0)
    bone_map.write_text('{"format": "selfcontact_retarget.bone_map", "edited": 1}')
    assert digest != inputs_digest(user, Path(take), avatar, 0.0, bone_map=bone_map)
