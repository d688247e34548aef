"""A clip's report measured on the avatar's skin: the figures at the source's contact frames,
the new penetration where it has none, the proxy figures beside them, a skinless profile's
message, and the opt-in skin keep-out with a clip."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from selfcontact_retarget.cli import main
from selfcontact_retarget.core.formats.clip_files import read_clip
from selfcontact_retarget.core.formats.profiles import save_profile
from selfcontact_retarget.core.retarget.metrics import QualityReport, SideReport
from selfcontact_retarget.core.retarget.skin_metrics import SkinSide
from selfcontact_retarget.core.retarget.stats import Stats
from selfcontact_retarget.production.clips import (
    NO_SKIN,
    clip_quality,
    clip_report,
    contact_frame_figures,
    load_clip_source,
    solve_clip,
)
from selfcontact_retarget.simulation.bvh import clip_joints
from selfcontact_retarget.simulation.session import true_profiles
from selfcontact_retarget.simulation.source_body import fit_source_body
from selfcontact_retarget.simulation.wearables import draw_wearables

from .samples import MOTION

BOW = MOTION / "bandai_bow_happy_001.bvh"
NAN = np.nan


def _report(skin: SkinSide | None, baseline: SkinSide | None) -> QualityReport:
    """Six frames, two targets: target 0 touches element 3 at frames 1 to 3, target 1
    element 5 at frame 2; the source's own penetration 2 mm everywhere."""
    contact = np.full((6, 2), -1)
    contact[1:4, 0] = 3
    contact[2, 1] = 5
    zeros = np.zeros((6, 2))
    side = SideReport(*(Stats.of(np.zeros(1)),) * 2, 3, *(Stats.of(np.zeros(1)),) * 2)
    return QualityReport(side, side, 6, zeros, zeros, zeros, contact, np.zeros(6), np.zeros(6),
                         np.full(6, 0.002), skin, baseline)


def test_the_figures_at_source_contacts_are_the_skins_at_those_frames() -> None:
    """Known per-frame skin figures: the gaps of the contact frames' measured contacts,
    the penetration of the measured contact frames, the new penetration of the others
    (above the source's 2 mm), and the frames not measured (NaN) left out."""
    gap = np.full((6, 2), NAN)
    gap[1, 0], gap[3, 0], gap[2, 1] = 0.004, 0.010, 0.0  # frame 2's target 0 not measured
    # frames 0, 4, 5 have no contact; frame 5 not measured
    pen = np.array([0.030, 0.006, NAN, 0.012, 0.009, NAN])
    inside = np.array([0.1, 0.0, NAN, 0.5, 0.0, NAN])
    base = SkinSide(gap + 0.02, pen * 2, inside)
    doc = contact_frame_figures(_report(SkinSide(gap, pen, inside), base))
    assert doc["measured_on"] == "skin" and doc["contact_frames"] == 3
    ours = doc["retargeted"]
    assert ours["contact_gap_mm"]["samples"] == 3
    assert ours["contact_gap_mm"]["median"] == pytest.approx(4.0)
    assert ours["contact_gap_mm"]["max"] == pytest.approx(10.0)
    assert ours["penetration_mm"]["frames"] == 2  # frames 1 and 3
    assert ours["penetration_mm"]["max"] == pytest.approx(12.0)
    assert ours["penetration_ratio"] == pytest.approx(0.25)
    assert doc["baseline"]["contact_gap_mm"]["median"] == pytest.approx(24.0)
    assert doc["baseline"]["penetration_mm"]["max"] == pytest.approx(24.0)
    # no contact at frames 0 and 4: 30 - 2 and 9 - 2 mm new; the baseline 58 and 16 mm
    assert doc["new_penetration"] == {"max_mm": pytest.approx(28.0), "frames_over_10_mm": 1,
                                      "frames_measured": 2}
    assert doc["baseline_new_penetration"]["frames_over_10_mm"] == 2
    assert set(doc["proxy"]) == {"retargeted", "baseline", "new_penetration",
                                 "baseline_new_penetration"}


def test_without_the_skin_the_proxy_figures_say_to_recalibrate() -> None:
    doc = contact_frame_figures(_report(None, None))
    assert doc["measured_on"] == "proxy" and "recalibrate" in doc["note"]
    assert doc["retargeted"] == doc["proxy"]["retargeted"]
    assert doc["retargeted"]["contact_gap_mm"]["samples"] == 4


def _skin_of(body):
    """A skin for ``body``: a tube round each of its capsules, hands and feet, on its bone,
    and a box round each vertebra's stretch of the spine."""
    from selfcontact_retarget.core.model.skin_regions import bone_regions
    from tests.core.meshes import box
    from tests.core.test_skin_solid import _along, _skin

    topo, regions = body.topology, bone_regions(body.topology)
    radii = {c.bone: 0.5 * (c.radius_head + c.radius_tail) for c in body.capsules}
    radii.update({"hand_l": 0.03, "hand_r": 0.03, "foot_l": 0.04, "foot_r": 0.04})
    parts = [(*_along(body, bone, r), topo.bone_index[bone], regions[topo.bone_index[bone]])
             for bone, r in radii.items()]
    spine = [topo.bone_index[n] for n in topo.spine_bone_names]
    joints = body.skeleton.rest_frames[spine, :3, 3]
    half = np.array([0.15, 0.1, 0.0])
    for bone, a, b in zip(spine, joints[:-1], joints[1:], strict=False):
        parts.append((*box(np.minimum(a, b) - half, np.maximum(a, b) + half), bone,
                      regions[bone]))
    return _skin(parts)


@pytest.fixture(scope="module")
def bow_onto_its_body():
    """Frames 100 to 111 of the Bandai bow (the feet together, the right wrist on the belly,
    the hands clasped) and its fitted body as the avatar, skinned with a mesh round each of
    its capsules, its hands and feet, and a box trunk."""
    clip = read_clip(BOW)
    performer = fit_source_body(clip, clip_joints(clip), "bow").performer
    avatar = true_profiles(performer, draw_wearables(performer, np.random.default_rng(0)))[1]
    skinned = dataclasses.replace(avatar, skin=_skin_of(avatar.body))
    return load_clip_source(BOW, frame_range=(100, 112)), skinned


@pytest.mark.skipif(not BOW.is_file(), reason="the shared Bandai clip is not here")
def test_a_clips_report_measures_the_avatars_skin(bow_onto_its_body) -> None:
    source, avatar = bow_onto_its_body
    solver, _, details, fps = solve_clip(source, avatar)
    report = clip_quality(solver, details, avatar)
    doc = clip_report(solver, report, source, fps, 0)
    at = doc["at_source_contacts"]
    assert doc["measured_on"] == at["measured_on"] == "skin"
    assert doc["measure"].startswith("the avatar's skin") and not doc["skin_keep_out"]
    assert at["contact_frames"] == 12
    # one contact frame in three measured, as for a take, each of its contacts a sample
    assert at["retargeted"]["penetration_mm"]["frames"] == 4
    samples = int((report.contact[::3] >= 0).sum())  # each contact of frames 0, 3, 6, 9
    assert at["retargeted"]["contact_gap_mm"]["samples"] == samples
    assert at["baseline"]["contact_gap_mm"]["samples"] == samples
    for side in ("retargeted", "baseline"):
        assert 0.0 <= at[side]["contact_gap_mm"]["median"] < 200.0
    held = int((report.contact >= 0).sum())
    assert at["proxy"]["retargeted"]["contact_gap_mm"]["samples"] == held
    # the profile without its skin: the proxy figures, saying so, no error
    bare = dataclasses.replace(avatar, skin=None)
    doc = clip_report(solver, clip_quality(solver, details, bare), source, fps, 0)
    assert doc["measured_on"] == "proxy" and doc["measure"] == NO_SKIN
    assert doc["at_source_contacts"]["note"] == NO_SKIN


def _kept_out_report(avatar, tmp_path, name: str) -> dict:
    """The report of the first six frames of the bow solved onto ``avatar`` with the
    keep-out, from the command line."""
    save_profile(avatar, tmp_path / f"{name}.json")
    report = tmp_path / f"{name}.report.json"
    assert main(["solve", "--source", str(BOW), "--range", "0:6", "--avatar",
                 str(tmp_path / f"{name}.json"), "--out", str(tmp_path / f"{name}.npz"),
                 "--report", str(report), "--skin-keep-out"]) == 0
    return json.loads(report.read_text())


@pytest.mark.skipif(not BOW.is_file(), reason="the shared Bandai clip is not here")
def test_skin_keep_out_goes_with_a_clip(bow_onto_its_body, tmp_path) -> None:
    _, avatar = bow_onto_its_body
    doc = _kept_out_report(avatar, tmp_path, "avatar")
    assert doc["skin_keep_out"] is True and doc["measured_on"] == "skin"
    doc = _kept_out_report(dataclasses.replace(avatar, skin=None), tmp_path, "bare")
    assert doc["measured_on"] == "proxy" and "recalibrate" in doc["measure"]
    assert doc["skin_keep_out"] is False


def test_batch_passes_the_skin_keep_out_to_every_clips_job(tmp_path, monkeypatch, caplog
                                                           ) -> None:
    from selfcontact_retarget.production import jobs

    seen = {}

    def run_batch(*args, **kwargs):
        seen.update(kwargs)
        return []

    monkeypatch.setattr(jobs, "run_batch", run_batch)
    clip = tmp_path / "c.bvh"
    clip.write_text("HIERARCHY\n")
    common = ["batch", "--avatars", "a.blend", "--out", str(tmp_path / "out"),
              "--skin-keep-out"]
    assert main([*common, "--sources", str(clip), "--range", "0:6"]) == 0
    assert seen["clips"] and seen["clip_options"] == ["--range", "0:6", "--skin-keep-out"]
    seen.clear()
    assert main([*common, "--user", "u.json", "--takes", "t.take"]) == 1
    assert not seen and "batch --skin-keep-out goes with clips" in caplog.text
