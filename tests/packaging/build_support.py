"""Helpers for tests of scripts/build_extension.py: load the script as a module, copy the repo's
build inputs into a scratch folder, and make a small but real wheel (so the wheel path of the
build and of Blender's installer can be checked without network)."""

import base64
import hashlib
import importlib.util
import shutil
import sys
import zipfile
from pathlib import Path
from types import ModuleType

REPO_ROOT = Path(__file__).resolve().parents[2]
BUILD_SCRIPT = REPO_ROOT / "scripts" / "build_extension.py"
MANIFEST = REPO_ROOT / "blender_manifest.toml"
PACKAGE_DIR = REPO_ROOT / "selfcontact_retarget"

PROBE_DISTRIBUTION = "scr_probe_wheel"
PROBE_VERSION = "1.0"
PROBE_VALUE = "bundled probe wheel 1.0"


def load_build_script() -> ModuleType:
    """scripts/build_extension.py as a module (registered in sys.modules once)."""
    name = "build_extension"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BUILD_SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def copy_build_inputs(target: Path, *, manifest_text: str | None = None) -> Path:
    """A scratch repo root holding the manifest, LICENSE and the package (no caches)."""
    target.mkdir(parents=True, exist_ok=True)
    text = MANIFEST.read_text(encoding="utf-8") if manifest_text is None else manifest_text
    (target / "blender_manifest.toml").write_text(text, encoding="utf-8")
    shutil.copy2(REPO_ROOT / "LICENSE", target / "LICENSE")
    shutil.copytree(
        PACKAGE_DIR,
        target / "selfcontact_retarget",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    return target


def _record_hash(data: bytes) -> str:
    digest = hashlib.sha256(data).digest()
    return "sha256=" + base64.urlsafe_b64encode(digest).rstrip(b"=").decode("ascii")


def make_probe_wheel(directory: Path) -> Path:
    """Write ``scr_probe_wheel-1.0-py3-none-any.whl`` (one module holding PROBE_VALUE)."""
    directory.mkdir(parents=True, exist_ok=True)
    dist_info = f"{PROBE_DISTRIBUTION}-{PROBE_VERSION}.dist-info"
    files = {
        f"{PROBE_DISTRIBUTION}/__init__.py": f"VALUE = {PROBE_VALUE!r}\n".encode(),
        f"{dist_info}/METADATA": (
            f"Metadata-Version: 2.1\nName: {PROBE_DISTRIBUTION}\nVersion: {PROBE_VERSION}\n"
        ).encode(),
        f"{dist_info}/WHEEL": (
            b"Wheel-Version: 1.0\nGenerator: selfcontact_retarget tests\n"
            b"Root-Is-Purelib: true\nTag: py3-none-any\n"
        ),
    }
    record_lines = [f"{name},{_record_hash(data)},{len(data)}" for name, data in files.items()]
    record_lines.append(f"{dist_info}/RECORD,,")
    files[f"{dist_info}/RECORD"] = ("\n".join(record_lines) + "\n").encode()
    path = directory / f"{PROBE_DISTRIBUTION}-{PROBE_VERSION}-py3-none-any.whl"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in files.items():
            archive.writestr(name, data)
    return path


def manifest_with_wheels(wheel_paths: list[str]) -> str:
    """The repo's manifest text with its ``wheels`` list replaced by ``wheel_paths``."""
    build = load_build_script()
    text = MANIFEST.read_text(encoding="utf-8")
    data = build.tomllib.loads(text)
    return build.rewrite_manifest(text, wheels=wheel_paths, platforms=data["platforms"])
