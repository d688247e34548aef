"""The farm job end to end on this machine: two short takes x two bundled avatars planned with
``batch --plan``, run by Open Job Description's own runner (``openjd run``) with this Python
(bpy) as the executable, give the .blend files ``batch`` gives, pose for pose, and the same
contact gaps; a task killed outright halfway leaves nothing under its output names; then
``commands.txt`` through ``xargs -P 2`` remakes the killed task and one deleted one, skips the
two that are current, and ``batch --collect`` gives the same summary."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

from selfcontact_retarget.core.formats.profiles import save_profile
from selfcontact_retarget.core.formats.take import write_take

from .bake_support import AVATARS, bases, performance

yaml = pytest.importorskip("yaml")  # PyYAML comes with openjd-model (dev dependencies)
pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
OPENJD = Path(sys.executable).with_name("openjd")
FRAMES = 12
CLI = [sys.executable, "-m", "selfcontact_retarget"]


def _run(args, **kwargs) -> subprocess.CompletedProcess:
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600,
                          **kwargs)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _rows(summary: Path) -> list[tuple]:
    """A summary's jobs without their timings and output folder."""
    jobs = json.loads(summary.read_text())["jobs"]
    return [(j["take"], j["avatar"], j["ok"], j["state"], j["contact_gap_mm"],
             j["baseline_contact_gap_mm"], Path(j["out"]).name) for j in jobs]


@pytest.fixture(scope="module")
def farm(tmp_path_factory):
    if not OPENJD.is_file():
        pytest.skip("openjd-cli is not installed (the dev dependency group)")
    root = tmp_path_factory.mktemp("farm")
    project = root / "project"
    (project / "takes").mkdir(parents=True)
    (project / "avatars").mkdir()
    user, take = performance(90, 90)
    save_profile(user, project / "performer.json")
    frames = list(take.frames())
    takes = [project / "takes" / "clap.take", project / "takes" / "later.take"]
    write_take(takes[0], take.header, frames[:FRAMES])
    write_take(takes[1], take.header, frames[40:40 + FRAMES])
    avatars = []
    for name in ("mpfb_child_game_engine.blend", "mpfb_female_average_game_engine.glb"):
        shutil.copy(AVATARS / name, project / "avatars" / name)
        avatars.append(str(project / "avatars" / name))
    inputs = ["--user", str(project / "performer.json"), "--avatars", *avatars, "--takes",
              *map(str, takes)]
    _run([*CLI, "batch", *inputs, "--out", str(root / "batch"), "--workers", "2"])
    bundle = root / "bundle"
    _run([*CLI, "batch", *inputs, "--out", str(root / "farm"), "--plan", str(bundle),
          "--executable", sys.executable])
    values = yaml.safe_load((bundle / "parameter_values.yaml").read_text())["parameterValues"]
    params = [a for v in values for a in ("-p", f"{v['name']}={v['value']}")]
    _run([str(OPENJD), "run", str(bundle / "template.yaml"), *params])
    _run([*CLI, "batch", "--collect", str(bundle)])
    first = (root / "farm" / "summary.json").read_text()
    return root, bundle, first


def _poses(blend: Path) -> np.ndarray:
    """The pose-bone bases (frames, bones, 4, 4) of the baked take in ``blend`` at each take
    frame's time (the 90 Hz take lands on sub-frames of the scene)."""
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    report = json.loads(blend.with_suffix(".json").read_text())
    armature = bpy.data.objects[report["armature"]]
    scene = bpy.context.scene
    out = []
    for time in np.linspace(report["frame_start"], report["frame_end"], report["frames"]):
        scene.frame_set(int(time), subframe=float(time - int(time)))
        out.append(bases(armature))
    return np.array(out)


def test_openjd_run_gives_batchs_results_pose_for_pose(farm):
    root, _, _ = farm
    assert _rows(root / "farm" / "summary.json") == _rows(root / "batch" / "summary.json")
    blends = sorted(p.name for p in (root / "batch").glob("*.blend"))
    assert len(blends) == 4
    for name in blends:
        farm_poses, batch_poses = _poses(root / "farm" / name), _poses(root / "batch" / name)
        assert farm_poses.shape == batch_poses.shape and len(farm_poses) == FRAMES
        np.testing.assert_array_equal(farm_poses, batch_poses, err_msg=name)


def test_a_killed_task_rerun_and_the_commands_list_give_the_same(farm):
    root, bundle, first = farm
    out = root / "farm"
    lines = (bundle / "commands.txt").read_text().splitlines()
    killed, deleted = out / "clap__mpfb_child_game_engine", out / "later__mpfb_child_game_engine"
    reference = {p: _poses(p.with_suffix(".blend")) for p in (killed, deleted)}
    kept = {p: p.stat().st_mtime_ns for p in out.glob("*__mpfb_female_average_game_engine.*")}
    for base in (killed, deleted):
        for suffix in (".blend", ".json"):
            base.with_suffix(suffix).unlink()
    # killed outright (as a farm cancels or a worker dies) once its solve is under way
    proc = subprocess.Popen(shlex.split(lines[0]), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        for line in proc.stderr:
            if line.startswith("retargeting"):
                break
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(60)
    assert not killed.with_suffix(".blend").exists()
    assert not killed.with_suffix(".json").exists()
    assert not (out / f"{killed.name}.failed.json").exists()

    xargs = subprocess.run(["xargs", "-d", "\n", "-n", "1", "-P", "2", "sh", "-c"],
                           input="\n".join(lines) + "\n", cwd=ROOT, capture_output=True,
                           text=True, timeout=600)
    assert xargs.returncode == 0, xargs.stderr[-3000:]
    assert xargs.stderr.count("up to date") == 2
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # the current tasks were skipped
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporaries
    for base, poses in reference.items():
        np.testing.assert_array_equal(_poses(base.with_suffix(".blend")), poses)
    _run([*CLI, "batch", "--collect", str(bundle)])
    again = json.loads((out / "summary.json").read_text())
    before = json.loads(first)
    for doc in (again, before):
        for job in doc["jobs"]:
            job.pop("seconds")
    assert again == before
