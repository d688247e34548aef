"""The batch over takes x avatars: a corrupt take among good ones fails alone, with its error
in the summary, the good jobs write their .blend and report, and the exit status says so."""

import json
import subprocess
import sys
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
