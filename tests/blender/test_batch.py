"""The batch over takes x avatars: a corrupt take among good ones fails alone, with its error
in the summary, the good jobs write their .blend and report, and the exit status says so; Ctrl-C
or SIGTERM ends the running job, starts no other, and leaves the summary and one line."""

import contextlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("bpy")

from selfcontact_retarget.core.formats.profiles import save_profile
from selfcontact_retarget.core.formats.take import write_take
from selfcontact_retarget.production.jobs import plan_jobs

from .bake_support import AVATARS, performance

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]


def test_one_corrupt_take_fails_alone(tmp_path):
    user, take = performance(90, 90)
    save_profile(user, tmp_path / "user.json")
    write_take(tmp_path / "first.take", take.header, take.frames())
    write_take(tmp_path / "second.take", take.header, list(take.frames())[:45])
    (tmp_path / "corrupt.take").write_bytes(b"SCRTAKE\x00" + b"\xff" * 40)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "selfcontact_retarget", "batch", "--user",
           str(tmp_path / "user.json"), "--avatars",
           str(AVATARS / "mpfb_child_game_engine.glb"), "--takes",
           str(tmp_path / "first.take"), str(tmp_path / "corrupt.take"),
           str(tmp_path / "second.take"), "--out", str(out), "--workers", "2"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert sum(1 for ln in lines if ln.startswith("[")) == 3  # a progress line per job
    assert any(ln.startswith("FAILED corrupt.take") for ln in lines)
    assert "batch: 2 ok, 1 failed" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert [j["ok"] for j in summary["jobs"]] == [True, False, True]
    assert "corrupt.take" in summary["jobs"][1]["error"]
    for name, frames in (("first", 90), ("second", 45)):
        report = json.loads((out / f"{name}__mpfb_child_game_engine.json").read_text())
        assert report["frames"] == frames and report["calibrated_avatar"] is True
        assert report["contact_gap_mm"]["samples"] >= 0 and "baseline_contact_gap_mm" in report
        assert (out / f"{name}__mpfb_child_game_engine.blend").is_file()
    assert not (out / "corrupt__mpfb_child_game_engine.blend").exists()


def test_two_jobs_writing_the_same_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="same files"):
        plan_jobs([tmp_path / "a" / "t.take", tmp_path / "b" / "t.take"], ["x.blend"], tmp_path)


def _children(pid: int) -> list[int]:
    """The processes ``pid`` started (Linux: /proc/<pid>/task/*/children)."""
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):  # a thread that just ended
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads /proc (Linux)")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_batch_ends_its_jobs_and_writes_the_summary(tmp_path, signum):
    user, take = performance(90, 90)
    save_profile(user, tmp_path / "user.json")
    takes = []
    for name in ("first", "second", "third"):
        write_take(tmp_path / f"{name}.take", take.header, list(take.frames())[:30])
        takes.append(str(tmp_path / f"{name}.take"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "selfcontact_retarget", "batch", "--user",
           str(tmp_path / "user.json"), "--avatars",
           str(AVATARS / "mpfb_child_game_engine.blend"), "--takes", *takes, "--out", str(out),
           "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while not (jobs := _children(proc.pid)) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        assert jobs, "the first job never started"
        time.sleep(0.5)  # the job is under way
        sent = time.monotonic()
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
        ended_s = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signum, stdout + stderr
    assert "Traceback" not in stdout + stderr
    lines = stdout.splitlines()
    assert len(lines) == 2 and lines[0].startswith("batch: 3 jobs"), stdout
    assert lines[1] == (f"batch interrupted by {signal.Signals(signum).name}: 1 interrupted, "
                        f"2 not started; summary in {out / 'summary.json'}")
    assert ended_s < 10, ended_s  # the job was ended, not waited for
    assert not any(Path(f"/proc/{pid}").exists() for pid in jobs)  # and no job outlives it
    summary = json.loads((out / "summary.json").read_text())
    assert [j["state"] for j in summary["jobs"]] == ["interrupted", "not started", "not started"]
    assert summary["interrupted"] is True and summary["failed"] == 3
    assert sorted(p.name for p in out.iterdir()) == ["first__mpfb_child_game_engine.log",
                                                     "summary.json"]
