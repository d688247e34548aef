"""Blender's own extension validator (``blender --command extension validate``, reached through
the bl_pkg add-on that the bpy module bundles) on the manifest and on what the build stages."""

import shutil
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

from tests.packaging.build_support import (  # noqa: E402
    MANIFEST,
    copy_build_inputs,
    load_build_script,
)

pytestmark = pytest.mark.blender

build = load_build_script()
PLATFORMS = ("linux-x64", "windows-x64", "macos-arm64")


def blender_validate(path: Path, capfd: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Run Blender's validator on a folder or zip; its exit status and what it printed."""
    # bl_pkg lives in the bpy module's scripts/addons_core, which `import bpy` puts on sys.path.
    from bl_pkg import bl_extension_cli

    capfd.readouterr()
    status = bl_extension_cli.cli_extension_handler(["validate", str(path)])
    captured = capfd.readouterr()
    return status, captured.out + captured.err


def extension_dir(target: Path, manifest_text: str) -> Path:
    """A folder laid out like an extension: the manifest beside the package's __init__.py."""
    root = copy_build_inputs(target / "inputs")
    shutil.copytree(root / "selfcontact_retarget", target / "extension")
    (target / "extension" / "blender_manifest.toml").write_text(manifest_text, encoding="utf-8")
    return target / "extension"


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    """Zips (and their staging folders) of every platform, built without wheels."""
    out = tmp_path_factory.mktemp("built")
    root = copy_build_inputs(out / "repo")
    zips = build.build(out_dir=out / "out", with_wheels=False, repo_root=root)
    return out / "out" / "stage", zips


def test_the_source_manifest_is_valid_with_every_wheel_and_platform(tmp_path, capfd):
    folder = extension_dir(tmp_path, MANIFEST.read_text(encoding="utf-8"))
    status, output = blender_validate(folder, capfd)
    assert status == 0, output
    assert "Success" in output


@pytest.mark.parametrize("platform", PLATFORMS)
def test_each_staged_build_folder_and_zip_is_valid(built, platform, capfd):
    stage_root, zips = built
    for generation in build.GENERATIONS:
        (zip_path,) = [z for z in zips if z.name.endswith(f"{platform.replace('-', '_')}-"
                                                          f"{generation.label}.zip")]
        for path in (stage_root / f"{platform}-{generation.label}", zip_path):
            status, output = blender_validate(path, capfd)
            assert status == 0, f"{path}:\n{output}"


@pytest.mark.parametrize("generation", build.GENERATIONS, ids=lambda g: g.label)
@pytest.mark.parametrize("platform", PLATFORMS)
def test_each_platforms_rewritten_manifest_with_its_wheels_is_valid(tmp_path, platform,
                                                                    generation, capfd):
    manifest = build.load_manifest(MANIFEST)
    wheels = [w.path for w in build.wheels_for_generation(manifest.wheels, platform,
                                                          generation)]
    text = build.rewrite_manifest(manifest.text, wheels=wheels, platforms=[platform],
                                  generation=generation)
    status, output = blender_validate(extension_dir(tmp_path, text), capfd)
    assert status == 0, output


@pytest.mark.parametrize(
    ("old", "new", "complaint"),
    [
        ('"Tracking"]', '"Motion Tracking"]', 'invalid tag "Motion Tracking"'),
        (
            'tagline = "Retarget tracked performers onto avatars keeping self-contacts"',
            'tagline = "Retarget tracked performers onto avatars."',
            "must not end with punctuation",
        ),
        (
            'network = "Receive live tracking data from VMC senders over UDP"',
            'network = "Receive live tracking data from VMC senders over UDP."',
            "must not end with punctuation",
        ),
        ('type = "add-on"', 'type = "addon"', 'key "type" invalid'),
        (
            'license = ["SPDX:GPL-3.0-or-later"]',
            "license = []",
            'key "license" invalid',
        ),
    ],
)
def test_the_validator_rejects_a_broken_manifest(tmp_path, capfd, old, new, complaint):
    text = MANIFEST.read_text(encoding="utf-8")
    assert old in text, f"the test expects {old!r} in the manifest"
    status, output = blender_validate(extension_dir(tmp_path, text.replace(old, new)), capfd)
    assert status != 0, output
    assert complaint in output
