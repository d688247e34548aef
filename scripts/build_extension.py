#!/usr/bin/env python3
"""Build one installable Blender extension zip per platform.

For each platform (linux-x64, windows-x64, macos-arm64) this

1. picks, from the ``wheels`` list of ``blender_manifest.toml`` (the source of truth), the wheels
   that platform uses: the cp311 ones serve Blender 4.5 LTS and 5.0 (Python 3.11, numpy 1.26),
   the cp313 ones Blender 5.1 and newer (Python 3.13, numpy 2.x), pure-Python wheels serve both;
2. makes sure those wheel files are in the wheels folder (default ``build/wheels/``, git-ignored),
   downloading the missing ones with ``pip download --only-binary=:all: --no-deps --platform ...
   --python-version ...`` and checking that pip fetched exactly the file the manifest names;
3. stages the manifest, ``LICENSE``, the contents of the ``selfcontact_retarget`` package (the
   package directory becomes the extension's root, without ``__pycache__``) and the wheels into
   ``<out>/stage/<platform>/``, rewriting the staged manifest's ``wheels`` and ``platforms`` to
   match what was staged;
4. zips the staging folder into ``<out>/selfcontact_retarget-<version>-<platform>.zip``.

Offline use: ``--no-download`` uses only wheel files already in the wheels folder and fails,
naming them, when some are missing; ``--without-wheels`` bundles no wheels at all (the staged
manifest then has no ``wheels`` key), for installing into a Blender whose Python already has
scipy, pyserial and hidapi (for example the bpy module in this project's test venv). The tests use
``--without-wheels`` for the zip they install, and check the wheel selection, download commands
and staging separately, without network.

Run with any Python >= 3.11 that has pip: ``python scripts/build_extension.py [--platform ...]``.
"""

from __future__ import annotations

import argparse
import ast
import logging
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

logger = logging.getLogger("build_extension")

REPO_ROOT = Path(__file__).resolve().parent.parent
MANIFEST_NAME = "blender_manifest.toml"
PACKAGE_NAME = "selfcontact_retarget"
DEFAULT_WHEELS_DIR = REPO_ROOT / "build" / "wheels"
DEFAULT_OUT_DIR = REPO_ROOT / "build" / "extension"

# What the staged package leaves out.
EXCLUDED_DIR_NAMES = frozenset({"__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis"})
EXCLUDED_SUFFIXES = (".pyc", ".pyo", ".orig", ".rej", ".swp", "~")
EXCLUDED_FILE_NAMES = frozenset({".DS_Store", "Thumbs.db"})

# A fixed time for every zip entry, so the same inputs give the same archive.
ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)


class BuildError(Exception):
    """A build step could not be done; the message says what was expected and what came."""


def _is_linux_x64(tag: str) -> bool:
    return tag == "linux_x86_64" or (
        tag.startswith(("manylinux", "musllinux")) and tag.endswith("_x86_64")
    )


def _is_windows_x64(tag: str) -> bool:
    return tag == "win_amd64"


def _is_macos_arm64(tag: str) -> bool:
    return tag.startswith("macosx_") and tag.endswith(("_arm64", "_universal2"))


# Blender platform name -> which wheel platform tags it runs.
PLATFORM_TAG_MATCHERS: dict[str, Callable[[str], bool]] = {
    "linux-x64": _is_linux_x64,
    "windows-x64": _is_windows_x64,
    "macos-arm64": _is_macos_arm64,
}
SUPPORTED_PLATFORMS: tuple[str, ...] = tuple(PLATFORM_TAG_MATCHERS)


@dataclass(frozen=True)
class Wheel:
    """A wheel the manifest names: ``dist-version[-build]-python-abi-platform.whl``."""

    path: str  # as written in the manifest, e.g. "./wheels/pyserial-3.5-py2.py3-none-any.whl"
    distribution: str
    version: str
    python_tags: tuple[str, ...]  # e.g. ("cp313",) or ("py2", "py3")
    abi_tag: str
    platform_tags: tuple[str, ...]  # e.g. ("manylinux2014_x86_64", "manylinux_2_17_x86_64")

    @property
    def filename(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    @property
    def is_pure(self) -> bool:
        return self.platform_tags == ("any",)

    def runs_on(self, platform: str) -> bool:
        """Whether Blender on ``platform`` (e.g. "linux-x64") can use this wheel."""
        if self.is_pure:
            return True
        matcher = PLATFORM_TAG_MATCHERS[platform]
        return any(matcher(tag) for tag in self.platform_tags)

    def python_versions(self) -> tuple[str, ...]:
        """CPython versions of a version-specific wheel ("3.13"); empty for pure ``py3`` wheels."""
        versions = []
        for tag in self.python_tags:
            match = re.fullmatch(r"cp(\d)(\d+)", tag)
            if match:
                versions.append(f"{match.group(1)}.{match.group(2)}")
        return tuple(versions)


def parse_wheel(path: str) -> Wheel:
    """Parse a manifest wheel path; ValueError when it does not follow the wheel name spec."""
    filename = path.rsplit("/", 1)[-1]
    if not filename.endswith(".whl"):
        raise ValueError(f"wheel path {path!r}: expected a file name ending in '.whl'")
    parts = filename[: -len(".whl")].split("-")
    if len(parts) not in (5, 6):
        raise ValueError(
            f"wheel path {path!r}: expected 'dist-version[-build]-python-abi-platform.whl', "
            f"got {len(parts)} dash-separated fields"
        )
    distribution, version = parts[0], parts[1]
    python_tag, abi_tag, platform_tag = parts[-3:]
    if not all((distribution, version, python_tag, abi_tag, platform_tag)):
        raise ValueError(f"wheel path {path!r}: a name field is empty")
    return Wheel(
        path=path,
        distribution=distribution,
        version=version,
        python_tags=tuple(python_tag.split(".")),
        abi_tag=abi_tag,
        platform_tags=tuple(platform_tag.split(".")),
    )


def wheels_for_platform(wheels: Iterable[Wheel], platform: str) -> list[Wheel]:
    """The wheels that Blender on ``platform`` uses, in manifest order."""
    if platform not in PLATFORM_TAG_MATCHERS:
        raise ValueError(
            f"unknown platform {platform!r}; expected one of {', '.join(SUPPORTED_PLATFORMS)}"
        )
    return [wheel for wheel in wheels if wheel.runs_on(platform)]


def wheel_coverage_problems(wheels: Sequence[Wheel], platforms: Sequence[str]) -> list[str]:
    """Gaps and clashes in the manifest's wheel list; empty when it is complete.

    Every platform must have, for every Python version some wheel targets, exactly one wheel of
    every distribution the manifest bundles (a pure-Python wheel counts for every version).
    """
    problems: list[str] = []
    distributions = sorted({wheel.distribution for wheel in wheels})
    python_versions = sorted({v for wheel in wheels for v in wheel.python_versions()})
    for platform in platforms:
        chosen = wheels_for_platform(wheels, platform)
        for python_version in python_versions or ["any"]:
            for distribution in distributions:
                matching = [
                    wheel.filename
                    for wheel in chosen
                    if wheel.distribution == distribution
                    and (not wheel.python_versions() or python_version in wheel.python_versions())
                ]
                if not matching:
                    problems.append(
                        f"{platform}, Python {python_version}: no {distribution} wheel listed"
                    )
                elif len(matching) > 1:
                    problems.append(
                        f"{platform}, Python {python_version}: {len(matching)} {distribution} "
                        f"wheels listed, expected one: {', '.join(matching)}"
                    )
    return problems


@dataclass(frozen=True)
class Manifest:
    """The parts of blender_manifest.toml the build reads, plus its raw text for rewriting."""

    path: Path
    text: str
    data: dict[str, object]
    id: str
    version: str
    platforms: tuple[str, ...]
    wheels: tuple[Wheel, ...]


def load_manifest(path: Path) -> Manifest:
    """Read and check the manifest; BuildError naming the field when something is off."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise BuildError(f"cannot read the manifest {path}: {error}") from error
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise BuildError(f"{path} is not valid TOML: {error}") from error

    def field(name: str, kind: type) -> object:
        value = data.get(name)
        if not isinstance(value, kind):
            raise BuildError(
                f"{path}: expected '{name}' to be a {kind.__name__}, got {type(value).__name__}"
            )
        return value

    ext_id = field("id", str)
    version = field("version", str)
    platforms = field("platforms", list)
    wheel_paths = data.get("wheels", [])
    if not isinstance(wheel_paths, list) or not all(isinstance(w, str) for w in wheel_paths):
        raise BuildError(f"{path}: expected 'wheels' to be a list of strings, got {wheel_paths!r}")
    unknown = [p for p in platforms if p not in PLATFORM_TAG_MATCHERS]
    if unknown:
        raise BuildError(
            f"{path}: platforms {unknown} are not built here; expected a subset of "
            f"{list(SUPPORTED_PLATFORMS)}"
        )
    wheels = []
    for wheel_path in wheel_paths:
        if not wheel_path.startswith("./wheels/"):
            raise BuildError(f"{path}: wheel {wheel_path!r} should start with './wheels/'")
        try:
            wheels.append(parse_wheel(wheel_path))
        except ValueError as error:
            raise BuildError(f"{path}: {error}") from error
    problems = wheel_coverage_problems(wheels, platforms)
    if problems:
        raise BuildError(f"{path}: the wheel list is incomplete: " + "; ".join(problems))
    assert isinstance(ext_id, str) and isinstance(version, str)
    return Manifest(
        path=path,
        text=text,
        data=data,
        id=ext_id,
        version=version,
        platforms=tuple(platforms),
        wheels=tuple(wheels),
    )


def package_version(package_dir: Path) -> str:
    """``__version__`` of the package, read from its ``version.py`` without importing it."""
    init = package_dir / "version.py"
    tree = ast.parse(init.read_text(encoding="utf-8"), filename=str(init))
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and any(isinstance(t, ast.Name) and t.id == "__version__" for t in node.targets)
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            return node.value.value
    raise BuildError(f"{init}: expected a literal __version__ = '...' assignment, found none")


def _toml_string_array(key: str, values: Sequence[str]) -> str:
    if not values:
        return f"{key} = []"
    lines = [f"{key} = ["] + [f'  "{value}",' for value in values] + ["]"]
    return "\n".join(lines)


def _replace_top_level_array(text: str, key: str, replacement: str | None) -> str:
    """Replace (or, with None, remove) the top-level ``key = [...]`` assignment in TOML text."""
    pattern = re.compile(rf"^{re.escape(key)}\s*=\s*\[[^\]]*\]\s*?$", re.MULTILINE)
    matches = list(pattern.finditer(text))
    first_table = re.search(r"^\[", text, re.MULTILINE)
    top_level = [m for m in matches if first_table is None or m.start() < first_table.start()]
    if len(top_level) > 1:
        raise BuildError(f"manifest has {len(top_level)} top-level '{key}' arrays, expected one")
    if top_level:
        match = top_level[0]
        new = "" if replacement is None else replacement
        return text[: match.start()] + new + text[match.end() :]
    if replacement is None:
        return text
    insert_at = first_table.start() if first_table else len(text)
    return text[:insert_at] + replacement + "\n\n" + text[insert_at:]


def rewrite_manifest(text: str, *, wheels: Sequence[str], platforms: Sequence[str]) -> str:
    """The manifest text with ``wheels`` and ``platforms`` set to what was staged.

    An empty ``wheels`` removes the key. The result is parsed again and checked to differ from
    the input only in those two keys.
    """
    original = tomllib.loads(text)
    rewritten = _replace_top_level_array(
        text, "wheels", _toml_string_array("wheels", wheels) if wheels else None
    )
    rewritten = _replace_top_level_array(
        rewritten, "platforms", _toml_string_array("platforms", platforms)
    )
    expected = {k: v for k, v in original.items() if k not in ("wheels", "platforms")}
    expected["platforms"] = list(platforms)
    if wheels:
        expected["wheels"] = list(wheels)
    try:
        got = tomllib.loads(rewritten)
    except tomllib.TOMLDecodeError as error:
        raise BuildError(f"rewriting the manifest produced invalid TOML: {error}") from error
    if got != expected:
        raise BuildError(
            "rewriting the manifest changed more than 'wheels' and 'platforms': "
            f"expected {expected!r}, got {got!r}"
        )
    return rewritten


def pip_download_command(wheel: Wheel, dest: Path) -> list[str]:
    """The ``pip download`` command that fetches exactly ``wheel`` for its platform and Python."""
    command = [
        sys.executable,
        "-m",
        "pip",
        "download",
        "--only-binary=:all:",
        "--no-deps",
        "--dest",
        str(dest),
    ]
    if not wheel.is_pure:
        versions = wheel.python_versions()
        if len(versions) != 1:
            raise BuildError(
                f"{wheel.filename}: expected exactly one CPython tag (cpXY) for a platform wheel, "
                f"got {'.'.join(wheel.python_tags)}"
            )
        for platform_tag in wheel.platform_tags:
            command += ["--platform", platform_tag]
        command += [
            "--python-version",
            versions[0],
            "--implementation",
            "cp",
            "--abi",
            wheel.abi_tag,
        ]
    command.append(f"{wheel.distribution}=={wheel.version}")
    return command


def ensure_wheels(wheels: Sequence[Wheel], wheels_dir: Path, *, download: bool) -> None:
    """Make sure every wheel file is in ``wheels_dir``, downloading missing ones if allowed."""
    missing = [wheel for wheel in wheels if not (wheels_dir / wheel.filename).is_file()]
    if not missing:
        return
    if not download:
        raise BuildError(
            f"{len(missing)} wheel(s) missing from {wheels_dir} and --no-download was given: "
            + ", ".join(wheel.filename for wheel in missing)
            + " (run without --no-download to fetch them, or build with --without-wheels)"
        )
    wheels_dir.mkdir(parents=True, exist_ok=True)
    for wheel in missing:
        command = pip_download_command(wheel, wheels_dir)
        logger.info("downloading %s", wheel.filename)
        logger.debug("running %s", " ".join(command))
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise BuildError(
                f"pip download of {wheel.filename} failed (exit {result.returncode}):\n"
                + result.stderr.strip()
            )
        if not (wheels_dir / wheel.filename).is_file():
            got = sorted(p.name for p in wheels_dir.glob(f"{wheel.distribution}-*.whl"))
            raise BuildError(
                f"pip download did not produce {wheel.filename} in {wheels_dir}; "
                f"{wheel.distribution} files there: {got or 'none'}"
            )


def _excluded(path: Path) -> bool:
    return (
        path.name in EXCLUDED_FILE_NAMES
        or path.name.endswith(EXCLUDED_SUFFIXES)
        or any(part in EXCLUDED_DIR_NAMES for part in path.parts)
    )


def stage_platform(
    manifest: Manifest,
    platform: str,
    *,
    package_dir: Path,
    license_file: Path,
    wheels_dir: Path | None,
    stage_dir: Path,
) -> list[str]:
    """Fill ``stage_dir`` (emptied first) for ``platform``; return the staged wheel paths.

    ``wheels_dir`` None stages no wheels.
    """
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    stage_dir.mkdir(parents=True)

    for source in sorted(package_dir.rglob("*")):
        relative = source.relative_to(package_dir)
        if not source.is_file() or _excluded(relative):
            continue
        target = stage_dir / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)
    if not (stage_dir / "__init__.py").is_file():
        raise BuildError(f"{package_dir} has no __init__.py; expected the add-on package there")
    shutil.copy2(license_file, stage_dir / "LICENSE")

    staged_wheels: list[str] = []
    if wheels_dir is not None:
        (stage_dir / "wheels").mkdir()
        for wheel in wheels_for_platform(manifest.wheels, platform):
            shutil.copy2(wheels_dir / wheel.filename, stage_dir / "wheels" / wheel.filename)
            staged_wheels.append(wheel.path)

    text = rewrite_manifest(manifest.text, wheels=staged_wheels, platforms=[platform])
    (stage_dir / MANIFEST_NAME).write_text(text, encoding="utf-8")
    logger.info("staged %s in %s (%d wheels)", platform, stage_dir, len(staged_wheels))
    return staged_wheels


def zip_directory(source_dir: Path, zip_path: Path) -> None:
    """Zip ``source_dir``'s contents (not the folder itself) with fixed timestamps."""
    zip_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = zip_path.with_suffix(zip_path.suffix + ".part")
    with zipfile.ZipFile(tmp_path, "w") as archive:
        for path in sorted(p for p in source_dir.rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(source_dir).as_posix(), ZIP_DATE_TIME)
            info.external_attr = 0o644 << 16
            info.compress_type = (
                zipfile.ZIP_STORED if path.suffix == ".whl" else zipfile.ZIP_DEFLATED
            )
            archive.writestr(info, path.read_bytes())
    tmp_path.replace(zip_path)


def zip_name(manifest: Manifest, platform: str) -> str:
    """Blender's split-platform naming: ``<id>-<version>-<platform, dashes as underscores>.zip``."""
    return f"{manifest.id}-{manifest.version}-{platform.replace('-', '_')}.zip"


def build(
    *,
    platforms: Sequence[str] | None = None,
    out_dir: Path = DEFAULT_OUT_DIR,
    wheels_dir: Path = DEFAULT_WHEELS_DIR,
    download: bool = True,
    with_wheels: bool = True,
    repo_root: Path = REPO_ROOT,
) -> list[Path]:
    """Build the zips; return their paths (one per platform, in the order given)."""
    manifest = load_manifest(repo_root / MANIFEST_NAME)
    package_dir = repo_root / PACKAGE_NAME
    init_version = package_version(package_dir)
    if init_version != manifest.version:
        raise BuildError(
            f"version mismatch: {MANIFEST_NAME} says {manifest.version!r}, "
            f"{PACKAGE_NAME}/__init__.py says {init_version!r}"
        )
    chosen = list(platforms) if platforms else list(manifest.platforms)
    not_declared = [p for p in chosen if p not in manifest.platforms]
    if not_declared:
        raise BuildError(
            f"platforms {not_declared} are not in the manifest's platforms "
            f"{list(manifest.platforms)}"
        )
    if with_wheels:
        needed = {w.filename: w for p in chosen for w in wheels_for_platform(manifest.wheels, p)}
        ensure_wheels(list(needed.values()), wheels_dir, download=download)
    else:
        logger.warning(
            "building without wheels: scipy, pyserial and hidapi must already be importable "
            "in the Blender that installs these zips"
        )

    zips = []
    for platform in chosen:
        stage_dir = out_dir / "stage" / platform
        stage_platform(
            manifest,
            platform,
            package_dir=package_dir,
            license_file=repo_root / "LICENSE",
            wheels_dir=wheels_dir if with_wheels else None,
            stage_dir=stage_dir,
        )
        zip_path = out_dir / zip_name(manifest, platform)
        zip_directory(stage_dir, zip_path)
        logger.info("wrote %s (%.1f MiB)", zip_path, zip_path.stat().st_size / 2**20)
        zips.append(zip_path)
    return zips


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Build the selfcontact_retarget Blender extension, one zip per platform.",
    )
    parser.add_argument(
        "--platform",
        dest="platforms",
        action="append",
        choices=SUPPORTED_PLATFORMS,
        help="platform to build (repeatable; default: every platform in the manifest)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT_DIR,
        help=f"output folder for zips and staging (default: {DEFAULT_OUT_DIR})",
    )
    parser.add_argument(
        "--wheels-dir",
        type=Path,
        default=DEFAULT_WHEELS_DIR,
        help=f"where wheels are cached and downloaded (default: {DEFAULT_WHEELS_DIR})",
    )
    wheel_mode = parser.add_mutually_exclusive_group()
    wheel_mode.add_argument(
        "--no-download",
        action="store_true",
        help="use only wheel files already in --wheels-dir; fail if any is missing",
    )
    wheel_mode.add_argument(
        "--without-wheels",
        action="store_true",
        help="bundle no wheels (for a Blender whose Python already has the dependencies)",
    )
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="store_true", help="log debug details")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="log warnings only")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s")
    try:
        zips = build(
            platforms=args.platforms,
            out_dir=args.out.resolve(),
            wheels_dir=args.wheels_dir.resolve(),
            download=not args.no_download,
            with_wheels=not args.without_wheels,
        )
    except BuildError as error:
        logger.error("%s", error)
        return 1
    for zip_path in zips:
        logger.info("built %s", zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
