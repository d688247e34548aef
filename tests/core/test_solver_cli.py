"""The solve command end to end on a simulated take: poses file, quality report, bad input."""

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from selfcontact_retarget.cli import main
from selfcontact_retarget.core.formats.profiles import save_profile

simulation = pytest.importorskip("selfcontact_retarget.simulation.session")
bodies = pytest.importorskip("selfcontact_retarget.simulation.bodies")


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    logging.getLogger("selfcontact_retarget").setLevel(logging.ERROR)
    folder = tmp_path_factory.mktemp("solve")
    session = simulation.simulate("default", seed=1, script="contacts", noise="realistic",
                                  calibration=False)
    child = simulation.true_profiles(bodies.performer_body("child"), session.wearables)[1]
    paths = {"user": folder / "user.json", "avatar": folder / "child.json",
             "take": folder / "performance.take", "out": folder / "poses.npz",
             "report": folder / "report.json"}
    save_profile(session.profile, paths["user"])
    save_profile(child, paths["avatar"])
    # the first 600 frames: standing, then the first scripted contacts
    short = simulation.Recording(
        "performance", None, session.performance.times[:600],
        session.performance.frames[:600], session.performance.lengths[:600],
        session.performance.local[:600],
        type(session.performance.streams)(*[
            getattr(session.performance.streams, f) if i < 4 else
            getattr(session.performance.streams, f)[:600]
            for i, f in enumerate(("roles", "marker_names", "curl_names", "splay_names",
                                   "poses", "pose_valid", "markers", "marker_valid", "curls",
                                   "splays"))]))
    simulation.write_recording(session, short, paths["take"])
    return paths


def test_solve_writes_poses_and_the_report(files, capsys) -> None:
    status = main(["solve", "--user", str(files["user"]), "--avatar", str(files["avatar"]),
                   "--take", str(files["take"]), "--out", str(files["out"]),
                   "--report", str(files["report"])])
    assert status == 0
    poses = np.load(files["out"])
    assert poses["local_quats"].shape == (600, len(poses["bone_names"]), 4)
    assert np.all(np.isfinite(poses["local_quats"])) and poses["root"].shape == (600, 3)
    np.testing.assert_allclose(np.linalg.norm(poses["local_quats"], axis=-1), 1.0, atol=1e-9)
    assert list(poses["rig_bones"]) == list(poses["bone_names"])  # the simulated identity map
    report = json.loads(files["report"].read_text())
    for key in ("contact_gap_mm", "baseline_contact_gap_mm"):
        assert set(report[key]) >= {"median", "p95", "max", "frames"}
    assert set(report["penetration_mm"]) >= {"p95", "max"}
    assert "median" in report["jitter_mm"] and report["frames_per_s"] > 0
    assert report["frames"] == 600
    printed = json.loads(capsys.readouterr().out)
    assert printed["contact_gap_mm"] == report["contact_gap_mm"]


def test_solve_without_a_report_and_bad_input(files, tmp_path, capsys) -> None:
    out = tmp_path / "p.npz"
    assert main(["solve", "--user", str(files["user"]), "--avatar", str(files["avatar"]),
                 "--take", str(files["take"]), "--out", str(out)]) == 0
    assert out.exists()
    # a user profile given as the avatar: one clear line, exit status 1
    assert main(["solve", "--user", str(files["user"]), "--avatar", str(files["user"]),
                 "--take", str(files["take"]), "--out", str(out)]) == 1
    assert main(["solve", "--user", str(files["user"]), "--avatar", str(tmp_path / "none.json"),
                 "--take", str(files["take"]), "--out", str(out)]) == 1


def test_solve_never_overwrites_unasked_and_never_writes_an_input(files, tmp_path,
                                                                  caplog) -> None:
    common = ["solve", "--user", str(files["user"]), "--avatar", str(files["avatar"]),
              "--take", str(files["take"])]
    out = tmp_path / "p.npz"
    out.write_bytes(b"earlier poses")
    assert main([*common, "--out", str(out)]) == 1
    assert out.read_bytes() == b"earlier poses" and "pass --force" in caplog.text
    for given in ("user", "avatar", "take"):  # an input is never the output, even forced
        before = files[given].read_bytes()
        assert main([*common, "--out", str(files[given]), "--force"]) == 1
        assert files[given].read_bytes() == before
    assert main([*common, "--out", str(out), "--report", str(out), "--force"]) == 1
    # a run that fails (an unreadable take) leaves the forced output as it was
    bad = tmp_path / "bad.take"
    bad.write_bytes(b"not a take")
    assert main([*common[:5], "--take", str(bad), "--out", str(out), "--force"]) == 1
    assert out.read_bytes() == b"earlier poses"
    assert main([*common, "--out", str(out), "--force"]) == 0
    assert np.load(out)["local_quats"].shape[0] == 600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.take", "p.npz"]


def test_skin_keep_out_is_an_option_of_a_solve(tmp_path) -> None:
    from selfcontact_retarget.cli import build_parser

    base = ["solve", "--avatar", "a.json", "--out", str(tmp_path / "o.npz")]
    assert build_parser().parse_args([*base, "--user", "u.json", "--take", "t.take",
                                      "--skin-keep-out"]).skin_keep_out
    assert not build_parser().parse_args([*base, "--user", "u.json", "--take", "t.take"]
                                         ).skin_keep_out
    assert build_parser().parse_args([*base, "--source", "c.bvh", "--skin-keep-out"]
                                     ).skin_keep_out
