"""scripts/test refuses interpreters it cannot use, before it creates anything."""

import os
import stat
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "test"


def run_script(tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    venv = tmp_path / "venv"
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("SCR_")}
    full_env.update(SCR_VENV=str(venv), **env)
    done = subprocess.run(
        ["bash", str(SCRIPT)],
        env=full_env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert not venv.exists(), "scripts/test created a venv although it refused to run"
    return done


def fake_python(tmp_path: Path, version: str) -> Path:
    """An executable that answers the version query like a Python ``version`` would."""
    path = tmp_path / f"python{version}"
    path.write_text(f"#!/bin/sh\necho {version}\n", encoding="utf-8")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def test_refuses_an_unsupported_python_version_request(tmp_path):
    done = run_script(tmp_path, SCR_PYTHON_VERSION="3.12")
    assert done.returncode == 2
    assert "SCR_PYTHON_VERSION=3.12; expected one of 3.13 3.11" in done.stderr


def test_refuses_an_interpreter_of_another_version(tmp_path):
    python = fake_python(tmp_path, "3.12")
    done = run_script(tmp_path, SCR_PYTHON=str(python))
    assert done.returncode == 2
    assert f"SCR_PYTHON={python} is Python 3.12; expected 3.13 or 3.11" in done.stderr


@pytest.mark.parametrize("version", ["3.13", "3.11"])
def test_refuses_an_interpreter_that_contradicts_the_version_asked_for(tmp_path, version):
    other = "3.11" if version == "3.13" else "3.13"
    python = fake_python(tmp_path, other)
    done = run_script(tmp_path, SCR_PYTHON=str(python), SCR_PYTHON_VERSION=version)
    assert done.returncode == 2
    assert f"is Python {other} but SCR_PYTHON_VERSION={version}" in done.stderr


def test_refuses_an_interpreter_that_does_not_run(tmp_path):
    done = run_script(tmp_path, SCR_PYTHON=str(tmp_path / "no-such-python"))
    assert done.returncode == 2
    assert "does not run" in done.stderr
