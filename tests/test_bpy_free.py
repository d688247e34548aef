"""The pure packages never import bpy or mathutils (DESIGN.md section 3)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = ("core", "calibration", "devices", "simulation", "production")


def _modules(package: str) -> list[str]:
    folder = ROOT / "selfcontact_retarget" / package
    if not folder.is_dir():
        return []
    return [f"selfcontact_retarget.{package}." + p.relative_to(folder).with_suffix("")
            .as_posix().replace("/", ".").removesuffix(".__init__")
            for p in sorted(folder.rglob("*.py"))]


@pytest.mark.parametrize("package", PURE)
def test_pure_package_imports_without_bpy(package: str) -> None:
    modules = _modules(package)
    if not modules:
        pytest.skip(f"selfcontact_retarget/{package} has no modules yet")
    code = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        "leaked = sorted(m for m in ('bpy', 'mathutils', 'bmesh') if m in sys.modules)\n"
        "print(','.join(leaked))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "", f"{package} imported {result.stdout.strip()}"


def test_top_level_package_and_cli_import_without_bpy() -> None:
    code = ("import sys, selfcontact_retarget, selfcontact_retarget.cli, "
            "selfcontact_retarget.inspection\nprint('bpy' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert result.stdout.strip() == "False", result.stderr
