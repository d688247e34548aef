"""scripts/build_extension.py without bpy and without network: wheel selection per platform,
the pip commands it would run, manifest rewriting, staging and zipping."""

import logging
import subprocess
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from tests.packaging.build_support import (
    MANIFEST,
    REPO_ROOT,
    copy_build_inputs,
    load_build_script,
    make_probe_wheel,
    manifest_with_wheels,
)

build = load_build_script()

PLATFORMS = ("linux-x64", "windows-x64", "macos-arm64")


@pytest.fixture(scope="module")
def manifest():
    return build.load_manifest(MANIFEST)


def pyproject_pin(distribution: str, python_version: str) -> str:
    """The version pyproject.toml pins ``distribution`` to under ``python_version``."""
    data = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    pins = []
    for line in data["project"]["dependencies"]:
        requirement = Requirement(line)
        if requirement.name != distribution:
            continue
        if requirement.marker and not requirement.marker.evaluate(
            {"python_version": python_version, "python_full_version": python_version + ".0"}
        ):
            continue
        (specifier,) = requirement.specifier
        assert specifier.operator == "==", f"{line!r} should be an exact pin"
        pins.append(specifier.version)
    assert len(pins) == 1, f"{distribution} on Python {python_version}: pins {pins}"
    return pins[0]


def test_manifest_declares_the_three_platforms(manifest):
    assert manifest.platforms == PLATFORMS
    assert manifest.id == "selfcontact_retarget"


@pytest.mark.parametrize("platform", PLATFORMS)
def test_each_platform_gets_its_compiled_wheels_for_both_pythons_and_pyserial(manifest, platform):
    chosen = build.wheels_for_platform(manifest.wheels, platform)
    summary = sorted((w.distribution, w.python_versions()) for w in chosen)
    compiled = ("hidapi", "llvmlite", "numba")
    assert summary == sorted(
        [(name, (version,)) for name in compiled for version in ("3.11", "3.13")]
        + [("pyserial", ())]
    )
    others = [p for p in PLATFORMS if p != platform]
    for wheel in chosen:
        if not wheel.is_pure:
            assert not any(wheel.runs_on(other) for other in others), wheel.filename


def test_no_numpy_wheel_is_bundled(manifest):
    # Every Blender ships its own numpy; a bundled one would shadow it.
    assert all(w.distribution != "numpy" for w in manifest.wheels)


@pytest.mark.parametrize("python_version", ["3.11", "3.13"])
@pytest.mark.parametrize("distribution", ["hidapi", "pyserial", "numba", "llvmlite"])
def test_bundled_wheel_versions_match_the_pyproject_pins(manifest, distribution, python_version):
    versions = {
        w.version
        for w in manifest.wheels
        if w.distribution == distribution
        and (not w.python_versions() or python_version in w.python_versions())
    }
    assert versions == {pyproject_pin(distribution, python_version)}


def test_versions_agree_everywhere():
    import selfcontact_retarget

    manifest_version = tomllib.loads(MANIFEST.read_text(encoding="utf-8"))["version"]
    pyproject = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert selfcontact_retarget.__version__ == manifest_version == pyproject["project"]["version"]
    assert build.package_version(REPO_ROOT / "selfcontact_retarget") == manifest_version


def test_coverage_problems_name_the_missing_and_duplicated_wheels(manifest):
    without_win_hidapi_313 = [
        w for w in manifest.wheels if w.filename != "hidapi-0.15.0-cp313-cp313-win_amd64.whl"
    ]
    assert build.wheel_coverage_problems(without_win_hidapi_313, PLATFORMS) == [
        "windows-x64, Python 3.13: no hidapi wheel listed"
    ]
    extra = build.parse_wheel("./wheels/numba-0.68.0-cp311-cp311-win_amd64.whl")
    problems = build.wheel_coverage_problems([*manifest.wheels, extra], PLATFORMS)
    assert len(problems) == 1
    assert problems[0].startswith("windows-x64, Python 3.11: 2 numba wheels listed, expected one")
    assert build.wheel_coverage_problems(manifest.wheels, PLATFORMS) == []


def test_parse_wheel_reads_compound_platform_tags():
    wheel = build.parse_wheel(
        "./wheels/scipy-1.18.1-cp313-cp313-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
    )
    assert (wheel.distribution, wheel.version, wheel.abi_tag) == ("scipy", "1.18.1", "cp313")
    assert wheel.platform_tags == ("manylinux_2_27_x86_64", "manylinux_2_28_x86_64")
    assert wheel.runs_on("linux-x64")
    assert not wheel.runs_on("windows-x64")
    assert not wheel.runs_on("macos-arm64")


@pytest.mark.parametrize(
    ("path", "message"),
    [
        ("./wheels/scipy-1.18.1-cp313-cp313-win_amd64.zip", "ending in '.whl'"),
        ("./wheels/scipy-cp313-win_amd64.whl", "got 3 dash-separated fields"),
    ],
)
def test_parse_wheel_rejects_bad_names(path, message):
    with pytest.raises(ValueError, match=message):
        build.parse_wheel(path)


def test_pip_command_for_a_platform_wheel_pins_platform_python_and_abi(tmp_path):
    wheel = build.parse_wheel(
        "./wheels/scipy-1.17.1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
    )
    command = build.pip_download_command(wheel, tmp_path)
    assert command[1:4] == ["-m", "pip", "download"]
    assert "--only-binary=:all:" in command
    assert "--no-deps" in command
    args = " ".join(command[4:])
    assert "--platform manylinux_2_27_x86_64 --platform manylinux_2_28_x86_64" in args
    assert "--python-version 3.11 --implementation cp --abi cp311" in args
    assert command[-1] == "scipy==1.17.1"
    assert command[command.index("--dest") + 1] == str(tmp_path)


def test_pip_command_for_a_pure_wheel_has_no_platform(tmp_path):
    wheel = build.parse_wheel("./wheels/pyserial-3.5-py2.py3-none-any.whl")
    command = build.pip_download_command(wheel, tmp_path)
    assert "--platform" not in command
    assert command[-1] == "pyserial==3.5"


def test_missing_wheels_with_no_download_name_every_file(manifest, tmp_path):
    wheels = build.wheels_for_platform(manifest.wheels, "macos-arm64")
    (tmp_path / wheels[0].filename).write_bytes(b"present")
    with pytest.raises(build.BuildError) as caught:
        build.ensure_wheels(wheels, tmp_path, download=False)
    message = str(caught.value)
    assert f"{len(wheels) - 1} wheel(s) missing" in message
    for wheel in wheels[1:]:
        assert wheel.filename in message
    assert wheels[0].filename not in message


def test_download_that_yields_another_file_is_an_error(monkeypatch, tmp_path):
    wheel = build.parse_wheel("./wheels/pyserial-3.5-py2.py3-none-any.whl")

    def fake_pip(command, **kwargs):
        dest = Path(command[command.index("--dest") + 1])
        (dest / "pyserial-3.4-py2.py3-none-any.whl").write_bytes(b"wrong version")
        return subprocess.CompletedProcess(command, 0, "", "")

    monkeypatch.setattr(build.subprocess, "run", fake_pip)
    with pytest.raises(build.BuildError, match=r"did not produce pyserial-3\.5-py2\.py3"):
        build.ensure_wheels([wheel], tmp_path, download=True)


def test_rewrite_keeps_everything_but_wheels_and_platforms():
    text = MANIFEST.read_text(encoding="utf-8")
    original = tomllib.loads(text)
    wheels = ["./wheels/pyserial-3.5-py2.py3-none-any.whl"]
    rewritten = build.rewrite_manifest(text, wheels=wheels, platforms=["linux-x64"])
    data = tomllib.loads(rewritten)
    assert data["wheels"] == wheels
    assert data["platforms"] == ["linux-x64"]
    for key in original.keys() - {"wheels", "platforms"}:
        assert data[key] == original[key], key

    without = tomllib.loads(build.rewrite_manifest(text, wheels=[], platforms=["macos-arm64"]))
    assert "wheels" not in without
    assert without["platforms"] == ["macos-arm64"]


def test_rewrite_adds_missing_keys_before_the_first_table():
    text = 'id = "x"\n\n[permissions]\nfiles = "Read takes"\n'
    data = tomllib.loads(
        build.rewrite_manifest(text, wheels=["./wheels/a-1-py3-none-any.whl"], platforms=["p"])
    )
    assert data == {
        "id": "x",
        "wheels": ["./wheels/a-1-py3-none-any.whl"],
        "platforms": ["p"],
        "permissions": {"files": "Read takes"},
    }


def test_load_manifest_rejects_an_unknown_platform(tmp_path):
    text = MANIFEST.read_text(encoding="utf-8").replace('"macos-arm64"]', '"macos-x64"]')
    path = tmp_path / "blender_manifest.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(build.BuildError, match=r"platforms \['macos-x64'\] are not built here"):
        build.load_manifest(path)


def zip_names(path: Path) -> list[str]:
    with zipfile.ZipFile(path) as archive:
        return archive.namelist()


def read_zip_manifest(path: Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        return tomllib.loads(archive.read("blender_manifest.toml").decode("utf-8"))


def test_build_without_wheels_makes_one_clean_zip_per_platform(tmp_path):
    root = copy_build_inputs(tmp_path / "repo")
    cache = root / "selfcontact_retarget" / "blender" / "__pycache__"
    cache.mkdir()
    (cache / "panels.cpython-313.pyc").write_bytes(b"stale bytecode")
    out = tmp_path / "out"

    zips = build.build(out_dir=out, with_wheels=False, repo_root=root)

    assert [z.name for z in zips] == [
        f"selfcontact_retarget-0.1.0-{p}-{g}.zip"
        for p in ("linux_x64", "windows_x64", "macos_arm64")
        for g in ("blender4.5", "blender5.1")
    ]
    for k, zip_path in enumerate(zips):
        platform = PLATFORMS[k // 2]
        names = zip_names(zip_path)
        for expected in (
            "blender_manifest.toml",
            "LICENSE",
            "__init__.py",
            "blender/registration.py",
            "blender/properties.py",
            "blender/panels.py",
        ):
            assert expected in names, f"{expected} missing from {zip_path.name}"
        assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
        assert not [n for n in names if n.startswith("selfcontact_retarget/")]
        data = read_zip_manifest(zip_path)
        assert data["platforms"] == [platform]
        assert "wheels" not in data
        # Blender 4.5 LTS and 5.0 (Python 3.11), or 5.1 and newer (Python 3.13)
        if k % 2 == 0:
            assert (data["blender_version_min"], data["blender_version_max"]) == ("4.5.0",
                                                                                  "5.1.0")
        else:
            assert data["blender_version_min"] == "5.1.0" and "blender_version_max" not in data


@pytest.mark.parametrize("platform", PLATFORMS)
def test_each_generation_stages_only_its_pythons_wheels(manifest, platform, tmp_path):
    """A zip of each platform and generation: its Python's compiled wheels and the pure ones,
    named in its manifest (the wheel files are stand-ins: staging copies, it does not read)."""
    wheels_dir = tmp_path / "wheels"
    wheels_dir.mkdir()
    for wheel in manifest.wheels:
        (wheels_dir / wheel.filename).write_bytes(wheel.filename.encode())
    for generation, tag in zip(build.GENERATIONS, ("cp311", "cp313"), strict=True):
        stage = tmp_path / "stage" / f"{platform}-{generation.label}"
        staged = build.stage_platform(manifest, platform,
                                      package_dir=REPO_ROOT / "selfcontact_retarget",
                                      license_file=REPO_ROOT / "LICENSE", wheels_dir=wheels_dir,
                                      stage_dir=stage, generation=generation)
        names = sorted(p.name for p in (stage / "wheels").iterdir())
        assert names == sorted(p.rsplit("/", 1)[-1] for p in staged)
        assert sorted(build.parse_wheel(n).distribution for n in names) == [
            "hidapi", "llvmlite", "numba", "pyserial"]
        assert all(tag in n or "py3-none-any" in n for n in names)
        data = tomllib.loads((stage / "blender_manifest.toml").read_text(encoding="utf-8"))
        assert data["wheels"] == staged and data["blender_version_min"] == generation.blender_min


def test_build_with_wheels_stages_exactly_the_listed_wheels(tmp_path):
    wheels_dir = tmp_path / "wheels"
    probe = make_probe_wheel(wheels_dir)
    root = copy_build_inputs(
        tmp_path / "repo", manifest_text=manifest_with_wheels([f"./wheels/{probe.name}"])
    )
    (wheels_dir / "unlisted-1.0-py3-none-any.whl").write_bytes(b"not in the manifest")

    (zip_path,) = build.build(
        platforms=["linux-x64"],
        pythons=["3.13"],
        out_dir=tmp_path / "out",
        wheels_dir=wheels_dir,
        download=False,
        repo_root=root,
    )

    names = zip_names(zip_path)
    assert [n for n in names if n.startswith("wheels/")] == [f"wheels/{probe.name}"]
    data = read_zip_manifest(zip_path)
    assert data["wheels"] == [f"./wheels/{probe.name}"]
    assert data["platforms"] == ["linux-x64"]
    with zipfile.ZipFile(zip_path) as archive:
        assert archive.read(f"wheels/{probe.name}") == probe.read_bytes()


def test_builds_are_byte_for_byte_reproducible(tmp_path):
    root = copy_build_inputs(tmp_path / "repo")
    first, second = (
        build.build(platforms=["linux-x64"], pythons=["3.11"], out_dir=out, with_wheels=False,
                    repo_root=root)
        for out in (tmp_path / "a", tmp_path / "b")
    )
    assert first[0].read_bytes() == second[0].read_bytes()


def test_version_mismatch_is_refused(tmp_path):
    text = MANIFEST.read_text(encoding="utf-8").replace('version = "0.1.0"', 'version = "0.2.0"')
    root = copy_build_inputs(tmp_path / "repo", manifest_text=text)
    with pytest.raises(build.BuildError, match=r"manifest\.toml says '0\.2\.0'.*says '0\.1\.0'"):
        build.build(out_dir=tmp_path / "out", with_wheels=False, repo_root=root)


def test_main_reports_missing_wheels_and_exits_1(tmp_path, caplog):
    caplog.set_level(logging.ERROR, logger="build_extension")
    status = build.main(
        [
            "--platform",
            "windows-x64",
            "--no-download",
            "--wheels-dir",
            str(tmp_path / "empty"),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert status == 1
    assert "7 wheel(s) missing" in caplog.text
    assert "llvmlite-0.50.0-cp313-cp313-win_amd64.whl" in caplog.text
    assert not (tmp_path / "out").exists()
