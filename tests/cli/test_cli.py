"""The command line: --help, --version and inspect, run as a user would run them."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from selfcontact_retarget import __version__
from selfcontact_retarget.core.formats.frame import RigidPose, TrackerFrame
from selfcontact_retarget.core.formats.profiles import save_profile
from selfcontact_retarget.core.formats.take import TakeHeader, write_take
from tests.core.profile_samples import sample_avatar, sample_user

ROOT = Path(__file__).resolve().parents[2]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "selfcontact_retarget", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_help_and_version() -> None:
    result = run_cli("--help")
    assert result.returncode == 0 and "inspect" in result.stdout
    result = run_cli("--version")
    assert result.returncode == 0 and __version__ in result.stdout
    assert run_cli().returncode == 2


def test_inspect_profiles(tmp_path: Path) -> None:
    save_profile(sample_user(), tmp_path / "u.json")
    save_profile(sample_avatar(), tmp_path / "a.json")
    out = run_cli("inspect", str(tmp_path / "u.json"))
    assert out.returncode == 0, out.stderr
    assert "user profile" in out.stdout and "vertebrae" in out.stdout and "12" in out.stdout
    assert "hand_l" in out.stdout
    data = json.loads(run_cli("inspect", "--json", str(tmp_path / "a.json")).stdout)
    assert data["kind"] == "avatar profile" and data["vertebrae"] == 3
    assert data["rig preset"] == "rigify" and data["schema version"] == 1


def test_inspect_take(tmp_path: Path) -> None:
    header = TakeHeader(roles=("hmd", "root"), rate=60.0)
    frames = [TrackerFrame(i / 60, {"hmd": RigidPose(np.eye(4))}) for i in range(121)]
    write_take(tmp_path / "t.take", header, frames)
    data = json.loads(run_cli("inspect", "--json", str(tmp_path / "t.take")).stdout)
    assert data["kind"] == "take" and data["frames"] == 121
    assert data["duration_s"] == 2.0 and data["roles"] == ["hmd", "root"]
    text = run_cli("inspect", str(tmp_path / "t.take")).stdout
    assert "frames" in text and "121" in text


def test_inspect_bad_files_give_one_line(tmp_path: Path) -> None:
    (tmp_path / "bad.json").write_text('{"schema": "selfcontact_retarget.user_profile", "ver')
    result = run_cli("inspect", str(tmp_path / "bad.json"))
    assert result.returncode == 1
    assert "not valid JSON" in result.stderr and "Traceback" not in result.stderr
    result = run_cli("inspect", str(tmp_path / "missing.take"))
    assert result.returncode == 1 and "no such file" in result.stderr


def test_inspect_a_folder_says_it_is_one(tmp_path: Path) -> None:
    result = run_cli("inspect", str(tmp_path))
    assert result.returncode == 1 and "is a folder" in result.stderr
    assert "no such file" not in result.stderr and "Traceback" not in result.stderr


def test_bench_on_a_short_take_still_samples_the_live_step(capsys) -> None:
    from selfcontact_retarget.cli import main

    assert main(["bench", "--frames", "0"]) == 1
    assert main(["bench", "--frames", "3", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["batch_frames"] == 3
    assert figures["live_step_ms"]["samples"] == 400  # a take of 3 frames stepped through again
    assert 0 < figures["live_step_ms"]["median"] <= figures["live_step_ms"]["p99"]
