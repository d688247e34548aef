"""The built linux zip of this bpy's generation (Blender 4.5 LTS and 5.0 on Python 3.11, 5.1
and newer on Python 3.13) installs into Blender as an extension, enables, registers its
operator and panel, and disables cleanly, twice in a row.

Each install runs in its own isolated interpreter (tests/blender/install_probe.py) because
BLENDER_USER_RESOURCES must be set before bpy is imported; the throwaway user folder keeps the
machine's own Blender settings out of it. No network: the zips are built either without wheels
(numba, pyserial and hidapi already live in the test venv beside bpy) or with a small wheel the
test makes, which checks that Blender unpacks the bundled wheels and puts them on sys.path.
"""

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("bpy")

from tests.packaging.build_support import (
    PROBE_DISTRIBUTION,
    PROBE_VALUE,
    copy_build_inputs,
    load_build_script,
    make_probe_wheel,
    manifest_with_wheels,
)

pytestmark = [pytest.mark.blender, pytest.mark.slow]

build = load_build_script()
PYTHON = f"{sys.version_info.major}.{sys.version_info.minor}"
PROBE = Path(__file__).with_name("install_probe.py")
ADDON_MODULE = "bl_ext.user_default.selfcontact_retarget"


def install_in_fresh_blender(zip_path: Path, work: Path, extra_module: str = "") -> dict[str, Any]:
    user = work / "blender_user"
    user.mkdir(parents=True)
    result_path = work / "result.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "BLENDER_"))}
    env["BLENDER_USER_RESOURCES"] = str(user)
    command = [sys.executable, "-I", str(PROBE), str(zip_path), str(result_path)]
    if extra_module:
        command.append(extra_module)
    done = subprocess.run(
        command, cwd=work, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, f"probe exited {done.returncode}:\n{done.stdout}\n{done.stderr}"
    facts = json.loads(result_path.read_text(encoding="utf-8"))
    assert "error" not in facts, f"{facts['error']}\nBlender said:\n{done.stdout}\n{done.stderr}"
    assert facts["user_resources"] == str(user)
    return facts


ALL_ON = {
    "enabled": True,
    "panel": True,
    "operator": True,
    "object_property": True,
    "scene_property": True,
}
ALL_OFF = dict.fromkeys(ALL_ON, False)


def assert_two_clean_cycles(facts: dict[str, Any], user: Path) -> None:
    assert facts["before_install"] == ALL_OFF
    assert facts["install"] == ["FINISHED"]
    assert facts["version"] == "0.1.0"
    assert Path(facts["module_file"]).is_relative_to(user)
    assert facts["reenable"] == [["FINISHED"]]
    assert len(facts["cycles"]) == 2
    for cycle in facts["cycles"]:
        assert cycle["enabled_state"] == ALL_ON
        assert cycle["operator_run"] == {"result": ["FINISHED"], "profile_after": ""}
        assert cycle["disable"] == ["FINISHED"]
        assert cycle["disabled_state"] == ALL_OFF
    # Everything came from the installed extension, nothing from the repo.
    assert facts["top_level_package_imported"] == []


def test_the_linux_zip_installs_enables_and_disables_twice(tmp_path):
    root = copy_build_inputs(tmp_path / "repo")
    (zip_path,) = build.build(
        platforms=["linux-x64"], pythons=[PYTHON], out_dir=tmp_path / "out", with_wheels=False,
        repo_root=root,
    )
    work = tmp_path / "run"
    work.mkdir()
    facts = install_in_fresh_blender(zip_path, work)
    assert_two_clean_cycles(facts, work / "blender_user")
    installed = Path(facts["extension_dir"])
    assert (installed / "blender_manifest.toml").is_file()
    assert (installed / "blender" / "registration.py").is_file()


def test_a_bundled_wheel_is_unpacked_and_importable_inside_blender(tmp_path):
    wheel = make_probe_wheel(tmp_path / "wheels")
    root = copy_build_inputs(
        tmp_path / "repo", manifest_text=manifest_with_wheels([f"./wheels/{wheel.name}"])
    )
    (zip_path,) = build.build(
        platforms=["linux-x64"],
        pythons=[PYTHON],
        out_dir=tmp_path / "out",
        wheels_dir=tmp_path / "wheels",
        download=False,
        repo_root=root,
    )
    work = tmp_path / "run"
    work.mkdir()
    facts = install_in_fresh_blender(zip_path, work, extra_module=PROBE_DISTRIBUTION)
    assert_two_clean_cycles(facts, work / "blender_user")
    assert facts["extra_module"]["value"] == PROBE_VALUE
    module_file = Path(facts["extra_module"]["file"])
    assert module_file.is_relative_to(work / "blender_user" / "extensions")
    assert "site-packages" in module_file.parts
