"""``batch --map FILE``: the map is checked once, then handed to every job's command."""

import json
import sys

import pytest

from selfcontact_retarget.core.formats.bone_map_file import BoneMapError, BoneMapFile, save_bone_map
from selfcontact_retarget.production.jobs import run_batch

FAKE_JOB = """
import json, sys
args = sys.argv[1:]
report = args[args.index("--report") + 1]
json.dump({"argv": args, "contact_gap_mm": {"median": 1.0},
           "baseline_contact_gap_mm": {"median": 2.0}}, open(report, "w"))
"""


def test_every_job_gets_the_map(tmp_path):
    bone_map = save_bone_map(tmp_path / "map.json", BoneMapFile({"pelvis": "hips"}))
    (tmp_path / "user.json").write_text("{}")
    script = tmp_path / "fake_job.py"
    script.write_text(FAKE_JOB)
    results = run_batch(tmp_path / "user.json", ["a.blend", "b.blend"], [tmp_path / "t.take"],
                        tmp_path / "out", workers=1, say=lambda line: None,
                        command=[sys.executable, str(script)], bone_map=bone_map)
    assert all(r.ok for r in results)
    for name in ("t__a", "t__b"):
        argv = json.loads((tmp_path / "out" / f"{name}.json").read_text())["argv"]
        assert argv[argv.index("--map") + 1] == str(bone_map.resolve())


def test_a_bad_map_fails_before_any_job(tmp_path):
    (tmp_path / "map.json").write_text('{"format": "nope"}')
    (tmp_path / "user.json").write_text("{}")
    with pytest.raises(BoneMapError, match="format"):
        run_batch(tmp_path / "user.json", ["a.blend"], [tmp_path / "t.take"], tmp_path / "out",
                  say=lambda line: None, command=[sys.executable, "-c", "pass"],
                  bone_map=tmp_path / "map.json")
    assert not (tmp_path / "out" / "summary.json").exists()


@pytest.mark.parametrize("command", [
    ["calibrate-avatar", "a.blend", "--out", "a.json"],
    ["retarget", "--user", "u.json", "--avatar", "a.blend", "--take", "t.take", "--out", "o.blend"],
    ["batch", "--user", "u.json", "--avatars", "a.blend", "--takes", "t.take", "--out", "out"],
])
def test_map_is_an_option_of_the_commands_that_take_an_avatar(command):
    from pathlib import Path

    from selfcontact_retarget.cli import build_parser

    args = build_parser().parse_args([*command, "--map", "rig_map.json"])
    assert args.bone_map == Path("rig_map.json")
    assert build_parser().parse_args(command).bone_map is None


def test_a_second_batch_into_the_same_folder_asks_before_replacing(tmp_path):
    (tmp_path / "user.json").write_text("{}")
    script = tmp_path / "fake_job.py"
    script.write_text(FAKE_JOB)

    def batch(**options):
        return run_batch(tmp_path / "user.json", ["a.blend", "b.blend"], [tmp_path / "t.take"],
                         tmp_path / "out", workers=1, say=lambda line: None,
                         command=[sys.executable, str(script)], **options)

    assert all(r.ok for r in batch())
    first = (tmp_path / "out" / "t__a.json").read_text()
    with pytest.raises(ValueError, match=r"2 results of this batch are already there "
                       r"\(t__a.json, t__b.json\); expected a new folder, or --force"):
        batch()
    assert (tmp_path / "out" / "t__a.json").read_text() == first  # nothing lost on refusal
    results = batch(force=True)
    assert all(r.ok for r in results)
    argv = json.loads((tmp_path / "out" / "t__a.json").read_text())["argv"]
    assert argv[-1] == "--force"  # each job may replace its own results


def test_a_failing_job_keeps_the_earlier_report(tmp_path):
    (tmp_path / "user.json").write_text("{}")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "t__a.json").write_text('{"earlier": true}')
    results = run_batch(tmp_path / "user.json", ["a.blend"], [tmp_path / "t.take"],
                        tmp_path / "out", workers=1, say=lambda line: None,
                        command=[sys.executable, "-c", "raise SystemExit(3)"], force=True)
    assert not results[0].ok and "exit 3" in results[0].error
    assert json.loads((tmp_path / "out" / "t__a.json").read_text()) == {"earlier": True}
