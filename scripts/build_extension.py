#!/usr/bin/env python3
"""Build one installable Blender extension zip per platform and Blender generation.

Blender 4.5 LTS and 5.0 bundle Python 3.11 (numpy 1.26); Blender 5.1 and newer bundle Python 3.13
(numpy 2.x). A compiled wheel serves one Python only, so each platform (linux-x64, windows-x64,
macos-arm64) gets two zips, one per generation, each carrying only the wheels its Python loads
and saying in its manifest which Blender versions it is for (``blender_version_min`` and, for the
older generation, ``blender_version_max``). For each platform and generation this

1. picks, from the ``wheels`` list of ``blender_manifest.toml`` (the source of truth), the wheels
   that platform and that Python use (pure-Python wheels serve both);
2. makes sure those wheel files are in the wheels folder (default ``build/wheels/``, git-ignored),
   downloading the missing ones with ``pip download --only-binary=:all: --no-deps --platform ...
   --python-version ...`` and checking that pip fetched exactly the file the manifest names;
3. stages the manifest, ``LICENSE``, the contents of the ``selfcontact_retarget`` package (the
   package directory becomes the extension's root, without ``__pycache__``) and the wheels into
   ``<out>/stage/<platform>-<generation>/``, rewriting the staged manifest's ``wheels``,
   ``platforms`` and Blender range to match what was staged;
4. zips the staging folder into
   ``<out>/selfcontact_retarget-<version>-<platform>-blender<first version>.zip`` and refuses a
   zip over :data:`MAX_ZIP_BYTES`.

Offline use: ``--no-download`` uses only wheel files already in the wheels folder and fails,
naming them, when some are missing; ``--without-wheels`` bundles no wheels at all (the staged
manifest then has no ``wheels`` key), for installing into a Blender whose Python already has
numba, pyserial and hidapi (for example the bpy module in this project's test venv). The tests
use ``--without-wheels`` for the zip they install, and check the wheel selection, download
commands and staging separately, without network.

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

MAX_ZIP_BYTES = 90 * 2**20
"""The largest zip the build writes (90 MiB): Blender downloads and unpacks it on install."""


@dataclass(frozen=True)
class Generation:
    """Blender versions that bundle one Python: ``python`` ("3.11"), the first Blender version
    (``blender_min``) and the first one it no longer serves (``blender_max``; None: every later
    one)."""

    python: str
    blender_min: str
    blender_max: str | None

    @property
    def label(self) -> str:
        """The zip name's part: ``blender`` and the first version's major.minor ("blender4.5")."""
        return "blender" + ".".join(self.blender_min.split(".")[:2])


GENERATIONS: tuple[Generation, ...] = (
    Generation("3.11", "4.5.0", "5.1.0"),  # Blender 4.5 LTS and 5.0: Python 3.11, numpy 1.26
    Generation("3.13", "5.1.0", None),  # Blender 5.1 and newer: Python 3.13, numpy 2.x
)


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


def wheels_for_generation(wheels: Iterable[Wheel], platform: str,
                          generation: Generation) -> list[Wheel]:
    """The wheels Blender of ``generation`` on ``platform`` loads, in manifest order."""
    return [wheel for wheel in wheels_for_platform(wheels, platform)
            if not wheel.python_versions() or generation.python in wheel.python_versions()]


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


def _replace_top_level_string(text: str, key: str, value: str | None) -> str:
    """Set (or, with None, remove) the top-level ``key = "..."`` assignment in TOML text; a new
    one goes after ``blender_version_min`` when that is there, else before the first table."""
    pattern = re.compile(rf'^{re.escape(key)}\s*=\s*"[^"\n]*"\s*?$\n?', re.MULTILINE)
    first_table = re.search(r"^\[", text, re.MULTILINE)
    top = [m for m in pattern.finditer(text)
           if first_table is None or m.start() < first_table.start()]
    line = "" if value is None else f'{key} = "{value}"\n'
    if top:
        return text[: top[0].start()] + line + text[top[0].end() :]
    if value is None:
        return text
    anchor = re.search(r'^blender_version_min\s*=.*$\n?', text, re.MULTILINE)
    at = anchor.end() if anchor else (first_table.start() if first_table else len(text))
    return text[:at] + line + text[at:]


def rewrite_manifest(text: str, *, wheels: Sequence[str], platforms: Sequence[str],
                     generation: Generation | None = None) -> str:
    """The manifest text with ``wheels`` and ``platforms`` set to what was staged, and with a
    ``generation``, the Blender range that generation serves.

    An empty ``wheels`` removes the key. The result is parsed again and checked to differ from
    the input only in those keys.
    """
    original = tomllib.loads(text)
    rewritten = _replace_top_level_array(
        text, "wheels", _toml_string_array("wheels", wheels) if wheels else None)
    rewritten = _replace_top_level_array(rewritten, "platforms",
                                         _toml_string_array("platforms", platforms))
    changed = ["wheels", "platforms"]
    if generation is not None:
        rewritten = _replace_top_level_string(rewritten, "blender_version_min",
                                              generation.blender_min)
        rewritten = _replace_top_level_string(rewritten, "blender_version_max",
                                              generation.blender_max)
        changed += ["blender_version_min", "blender_version_max"]
    expected = {k: v for k, v in original.items() if k not in changed}
    expected["platforms"] = list(platforms)
    if wheels:
        expected["wheels"] = list(wheels)
    if generation is not None:
        expected["blender_version_min"] = generation.blender_min
        if generation.blender_max is not None:
            expected["blender_version_max"] = generation.blender_max
    try:
        got = tomllib.loads(rewritten)
    except tomllib.TOMLDecodeError as error:
        raise BuildError(f"rewriting the manifest produced invalid TOML: {error}") from error
    if got != expected:
        raise BuildError(f"rewriting the manifest changed more than {', '.join(changed)}: "
                         f"expected {expected!r}, got {got!r}")
    return rewritten


def pip_download_command(wheel: Wheel, dest: Path) -> list[str]:
    """The ``pip download`` command that fetches exactly ``wheel`` for its platform and Python."""
    command = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--no-deps",
               "--dest", str(dest)]
    if not wheel.is_pure:
        versions = wheel.python_versions()
        if len(versions) != 1:
            raise BuildError(f"{wheel.filename}: expected exactly one CPython tag (cpXY) for a "
                             f"platform wheel, got {'.'.join(wheel.python_tags)}")
        for platform_tag in wheel.platform_tags:
            command += ["--platform", platform_tag]
        command += ["--python-version", versions[0], "--implementation", "cp", "--abi",
                    wheel.abi_tag]
    command.append(f"{wheel.distribution}=={wheel.version}")
    return command


def ensure_wheels(wheels: Sequence[Wheel], wheels_dir: Path, *, download: bool) -> None:
    """Make sure every wheel file is in ``wheels_dir``, downloading missing ones if allowed."""
    missing = [wheel for wheel in wheels if not (wheels_dir / wheel.filename).is_file()]
    if not missing:
        return
    if not download:
        raise BuildError(f"{len(missing)} wheel(s) missing from {wheels_dir} and --no-download "
                         "was given: " + ", ".join(wheel.filename for wheel in missing)
                         + " (run without --no-download to fetch them, or build with "
                         "--without-wheels)")
    wheels_dir.mkdir(parents=True, exist_ok=True)
    for wheel in missing:
        command = pip_download_command(wheel, wheels_dir)
        logger.info("downloading %s", wheel.filename)
        logger.debug("running %s", " ".join(command))
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise BuildError(f"pip download of {wheel.filename} failed (exit "
                             f"{result.returncode}):\n" + result.stderr.strip())
        if not (wheels_dir / wheel.filename).is_file():
            got = sorted(p.name for p in wheels_dir.glob(f"{wheel.distribution}-*.whl"))
            raise BuildError(
                f"pip download did not produce {wheel.filename} in {wheels_dir}; "
                f"{wheel.distribution} files there: {got or 'none'}"
            )


def _excluded(path: Path) -> bool:
    return (path.name in EXCLUDED_FILE_NAMES or path.name.endswith(EXCLUDED_SUFFIXES)
            or any(part in EXCLUDED_DIR_NAMES for part in path.parts))


def stage_platform(
    manifest: Manifest,
    platform: str,
    *,
    package_dir: Path,
    license_file: Path,
    wheels_dir: Path | None,
    stage_dir: Path,
    generation: Generation | None = None,
) -> list[str]:
    """Fill ``stage_dir`` (emptied first) for ``platform`` and ``generation`` (None: every
    Python's wheels, the manifest's own Blender range); return the staged wheel paths.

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
        chosen = (wheels_for_platform(manifest.wheels, platform) if generation is None
                  else wheels_for_generation(manifest.wheels, platform, generation))
        for wheel in chosen:
            shutil.copy2(wheels_dir / wheel.filename, stage_dir / "wheels" / wheel.filename)
            staged_wheels.append(wheel.path)

    text = rewrite_manifest(manifest.text, wheels=staged_wheels, platforms=[platform],
                            generation=generation)
    (stage_dir / MANIFEST_NAME).write_text(text, encoding="utf-8")
    logger.debug("staged %s in %s (%d wheels)", platform, stage_dir, len(staged_wheels))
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


def zip_name(manifest: Manifest, platform: str, generation: Generation) -> str:
    """Blender's split-platform naming plus the generation:
    ``<id>-<version>-<platform, dashes as underscores>-<generation label>.zip``."""
    return (f"{manifest.id}-{manifest.version}-{platform.replace('-', '_')}-"
            f"{generation.label}.zip")


def _checked_platforms(manifest: Manifest, platforms: Sequence[str] | None) -> list[str]:
    chosen = list(platforms) if platforms else list(manifest.platforms)
    not_declared = [p for p in chosen if p not in manifest.platforms]
    if not_declared:
        raise BuildError(f"platforms {not_declared} are not in the manifest's platforms "
                         f"{list(manifest.platforms)}")
    return chosen


def build(*, platforms: Sequence[str] | None = None, pythons: Sequence[str] | None = None,
          out_dir: Path = DEFAULT_OUT_DIR, wheels_dir: Path = DEFAULT_WHEELS_DIR,
          download: bool = True, with_wheels: bool = True,
          repo_root: Path = REPO_ROOT) -> list[Path]:
    """Build the zips; return their paths (per platform in the order given, one per
    generation of :data:`GENERATIONS`, or of those whose Python is in ``pythons``)."""
    manifest = load_manifest(repo_root / MANIFEST_NAME)
    package_dir = repo_root / PACKAGE_NAME
    init_version = package_version(package_dir)
    if init_version != manifest.version:
        raise BuildError(f"version mismatch: {MANIFEST_NAME} says {manifest.version!r}, "
                         f"{PACKAGE_NAME}/__init__.py says {init_version!r}")
    chosen = _checked_platforms(manifest, platforms)
    generations = [g for g in GENERATIONS if not pythons or g.python in pythons]
    if not generations:
        raise BuildError(f"Pythons {list(pythons or [])}: expected some of "
                         f"{[g.python for g in GENERATIONS]}")
    if with_wheels:
        needed = {w.filename: w for p in chosen for g in generations
                  for w in wheels_for_generation(manifest.wheels, p, g)}
        ensure_wheels(list(needed.values()), wheels_dir, download=download)
    else:
        logger.warning("building without wheels: numba, pyserial and hidapi must already be "
                       "importable in the Blender that installs these zips")
    zips = []
    for platform in chosen:
        for generation in generations:
            stage_dir = out_dir / "stage" / f"{platform}-{generation.label}"
            stage_platform(manifest, platform, package_dir=package_dir,
                           license_file=repo_root / "LICENSE",
                           wheels_dir=wheels_dir if with_wheels else None,
                           stage_dir=stage_dir, generation=generation)
            zip_path = out_dir / zip_name(manifest, platform, generation)
            zip_directory(stage_dir, zip_path)
            size = zip_path.stat().st_size
            if size > MAX_ZIP_BYTES:
                raise BuildError(f"{zip_path.name} is {size / 2**20:.1f} MiB; expected at most "
                                 f"{MAX_ZIP_BYTES / 2**20:.0f} MiB")
            logger.info("wrote %s (%.1f MiB)", zip_path, size / 2**20)
            zips.append(zip_path)
    return zips


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Build the selfcontact_retarget Blender "
                                     "extension, one zip per platform and Blender generation.")
    parser.add_argument("--platform", dest="platforms", action="append",
                        choices=SUPPORTED_PLATFORMS,
                        help="platform to build (repeatable; default: every platform in the "
                        "manifest)")
    parser.add_argument("--python", dest="pythons", action="append",
                        choices=[g.python for g in GENERATIONS],
                        help="Blender generation by its Python (repeatable; default: every "
                        "generation): 3.11 for Blender 4.5 LTS and 5.0, 3.13 for 5.1 and newer")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT_DIR,
                        help=f"output folder for zips and staging (default: {DEFAULT_OUT_DIR})")
    parser.add_argument("--wheels-dir", type=Path, default=DEFAULT_WHEELS_DIR,
                        help="where wheels are cached and downloaded (default: "
                        f"{DEFAULT_WHEELS_DIR})")
    wheel_mode = parser.add_mutually_exclusive_group()
    wheel_mode.add_argument("--no-download", action="store_true",
                            help="use only wheel files already in --wheels-dir; fail if any "
                            "is missing")
    wheel_mode.add_argument("--without-wheels", action="store_true",
                            help="bundle no wheels (for a Blender whose Python already has "
                            "the dependencies)")
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="store_true", help="log debug details")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="log warnings only")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s")
    try:
        build(platforms=args.platforms, pythons=args.pythons, out_dir=args.out.resolve(),
              wheels_dir=args.wheels_dir.resolve(), download=not args.no_download,
              with_wheels=not args.without_wheels)
    except BuildError as error:
        logger.error("%s", error)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
