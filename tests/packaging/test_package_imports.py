"""House rules for imports inside the package, checked on the source without importing it.

As an extension, Blender imports the package as ``bl_ext.<repository>.selfcontact_retarget``, so
an absolute ``import selfcontact_retarget...`` inside it would load a second copy (or fail)."""

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[2] / "selfcontact_retarget"
SOURCES = sorted(PACKAGE_DIR.rglob("*.py"))


def absolute_project_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [
            f"line {node.lineno}: {name}"
            for name in names
            if name == "selfcontact_retarget" or name.startswith("selfcontact_retarget.")
        ]
    return found


def test_the_package_has_sources():
    assert PACKAGE_DIR / "__init__.py" in SOURCES
    assert PACKAGE_DIR / "blender" / "registration.py" in SOURCES


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE_DIR)))
def test_imports_inside_the_package_are_relative(path):
    assert absolute_project_imports(path) == [], (
        f"{path.relative_to(PACKAGE_DIR.parent)} imports the package absolutely; "
        "use a relative import (from .core import ..., from ..core import ...)"
    )


def test_the_checker_catches_an_absolute_import(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text(
        "import os\nfrom . import core\nfrom selfcontact_retarget.core import pose\n"
        "import selfcontact_retarget\n",
        encoding="utf-8",
    )
    assert absolute_project_imports(sample) == [
        "line 3: selfcontact_retarget.core",
        "line 4: selfcontact_retarget",
    ]
