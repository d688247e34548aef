"""The clip readers: BVH and Acclaim ASF/AMC to skeleton frames in the project's axes and
metres, against motion whose result is known exactly; and one clear error per malformed file
(the BVH parser's defects found by fuzzing among them)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from selfcontact_retarget.core.formats.acclaim import AcclaimError, read_asf_amc
from selfcontact_retarget.core.formats.bvh import BvhError, parse_bvh, read_bvh
from selfcontact_retarget.core.formats.clip import ClipError
from selfcontact_retarget.core.formats.clip_files import read_clip
from selfcontact_retarget.core.formats.joint_names import canonical_part

from .samples import MOTION, amc_text, asf_text, bvh_text

INCH = 0.0254


def test_a_bvh_in_centimetres_y_up_reads_in_metres_z_up(tmp_path) -> None:
    path = tmp_path / "walk.bvh"
    path.write_text(bvh_text(frames=4))
    clip = read_bvh(path)
    assert clip.units == "cm" and len(clip) == 4 and clip.rate == pytest.approx(30.0, 1e-4)
    k = clip.names.index
    # hips 92 cm up (BVH +Y) -> 0.92 m up (+Z); walking forward (+Z) is -Y here
    assert clip.positions[0, k("Hips")] == pytest.approx([0.0, 0.0, 0.92])
    assert clip.positions[3, k("Hips")] == pytest.approx([0.0, -0.015, 0.92])
    # the character's left arm along BVH +X stays along +X
    shoulder = clip.positions[0, k("LeftArm")]
    assert clip.positions[0, k("LeftForeArm")] - shoulder == pytest.approx([0.28, 0.0, 0.0])
    # the left elbow bends 90 degrees about BVH Z (forward): the forearm ends pointing up
    hand = clip.positions[:, k("LeftHand")] - clip.positions[:, k("LeftForeArm")]
    assert hand[0] == pytest.approx([0.25, 0.0, 0.0], abs=1e-9)
    assert hand[-1] == pytest.approx([0.0, 0.0, 0.25], abs=1e-6)
    # the end site follows the hand, 8 cm on
    assert clip.ends[-1, k("LeftHand")] - clip.positions[-1, k("LeftHand")] == \
        pytest.approx([0.0, 0.0, 0.08], abs=1e-6)
    assert np.isnan(clip.ends[0, k("LeftForeArm")]).all()
    assert read_clip(path, unit="m").positions[0, k("Hips")] == pytest.approx([0, 0, 92.0])
    assert read_clip(path, rate=120.0).frame_time == pytest.approx(1 / 120)


def _acclaim(tmp_path, frames, hand_dofs="rx rz", angle="deg"):
    asf = tmp_path / "arm.asf"
    asf.write_text(asf_text(hand_dofs).replace("angle deg", f"angle {angle}"))
    amc = tmp_path / "arm.amc"
    amc.write_text(amc_text(frames).replace(":DEGREES\n", ""))
    return read_asf_amc(asf, amc)


def test_acclaim_bones_turn_about_their_axis_frames(tmp_path) -> None:
    foot = 4.5 / 0.45 * INCH  # a length of 4.5 at "length 0.45" is 10 inches
    clip = _acclaim(tmp_path, [{}, {"lhumerus": [90.0]}, {"lradius": [90.0]},
                               {"root": [10.0, 0, 0, 0, 0, 0], "lhand": [90.0, 90.0]}])
    k = clip.names.index
    assert clip.names == ("root", "lhumerus", "lradius", "lhand") and clip.units == "in"
    assert clip.rate == 120.0
    start, elbow, wrist = (clip.positions[:, k(n)] for n in ("lhumerus", "lradius", "lhand"))
    # rest: the arm along +X, the hand along file +Y (up here)
    assert elbow[0] == pytest.approx([foot, 0, 0]) and wrist[0] == pytest.approx([2 * foot, 0, 0])
    assert clip.ends[0, k("lhand")] - wrist[0] == pytest.approx([0, 0, foot / 2])
    # rz 90 turns the upper arm from file +X to file +Y: up
    assert elbow[1] - start[1] == pytest.approx([0, 0, foot], abs=1e-9)
    # the forearm's axis frame is turned 90 degrees about Z: its rx turns about file Y, so
    # the forearm swings from +X to file -Z (the character's front is file +Z: -Y here; it
    # swings backward, +Y)
    assert wrist[2] - elbow[2] == pytest.approx([0, foot, 0], abs=1e-9)
    # dof rx rz: rx first (file Y -> Z), then rz (Z stays): the hand ends along file +Z
    assert clip.ends[3, k("lhand")] - wrist[3] == pytest.approx([0, -foot / 2, 0], abs=1e-9)
    assert start[3] == pytest.approx([10 / 0.45 * INCH, 0, 0])
    assert np.isnan(clip.ends[:, :3]).all()


def test_acclaim_dof_order_and_radians(tmp_path) -> None:
    foot = 4.5 / 0.45 * INCH
    clip = _acclaim(tmp_path, [{"lhand": [np.pi / 2, np.pi / 2]}], hand_dofs="rz rx",
                    angle="rad")
    k = clip.names.index
    # rz first (file Y -> -X), then rx (-X stays)
    assert clip.ends[0, k("lhand")] - clip.positions[0, k("lhand")] == \
        pytest.approx([-foot / 2, 0, 0], abs=1e-9)


@pytest.mark.parametrize(("name", "expected"), [
    ("lhumerus", ("l", "upperarm")), ("rradius", ("r", "forearm")), ("lhand", ("l", "hand")),
    ("lfemur", ("l", "thigh")), ("rtibia", ("r", "shin")), ("ltoes", ("l", "toe")),
    ("lwrist", None), ("rthumb", None), ("lhipjoint", None), ("root", (None, "hips")),
    ("UpperArm_L", ("l", "upperarm")), ("LowerLeg_R", ("r", "shin")), ("Toes_L", ("l", "toe")),
    ("Shoulder_R", ("r", "clavicle")), ("lowerarm_l", ("l", "forearm")),
])
def test_acclaim_and_bandai_names(name: str, expected) -> None:
    assert canonical_part(name) == expected


@pytest.mark.skipif(not MOTION.is_dir(), reason="the shared clips are not here")
@pytest.mark.parametrize(("file", "frames", "rate", "unit"), [
    ("cmu_005_03_folding_arms.bvh", 216, 60.0, "cm"),
    ("bandai_bow_happy_001.bvh", 138, 30.0, "cm"),
    ("hdm05_tr_elbowToKnee_021.amc", 99, 120.0, "in"),
])
def test_the_shared_clips_read_standing_upright(file, frames, rate, unit) -> None:
    clip = read_clip(MOTION / file)
    assert (len(clip), clip.units) == (frames, unit)
    assert clip.rate == pytest.approx(rate, rel=1e-3)
    z = clip.positions[0, :, 2]
    assert 1.2 < np.ptp(z) < 1.8  # ankle to skull base of a standing adult, Z up


# ----------------------------------------------------------------------- malformed clips


def _refused(text: str, match: str) -> None:
    """``text`` gives one BvhError matching ``match``, within seconds (a hang fails)."""
    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            parse_bvh(text, "t.bvh")
            outcome.append(None)
        except BaseException as exc:  # the test judges whatever came out
            outcome.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(20.0)
    assert outcome, "the parser did not return within 20 s"
    assert isinstance(outcome[0], BvhError), repr(outcome[0])
    assert match in str(outcome[0]), str(outcome[0])


def test_a_negative_channel_count_is_refused_not_looped_on() -> None:
    """Issue 19 defect 1: ``CHANNELS -2`` hung the parser."""
    _refused(bvh_text().replace("CHANNELS 6", "CHANNELS -2", 1),
             "the channel count of 'Hips' is -2; expected 0 to 6")


def test_a_nan_value_is_refused_naming_its_frame_and_channel() -> None:
    """Issue 19 defect 2: one NaN made every frame of the take NaN, flagged valid."""
    text = bvh_text(frames=4)
    lines = text.splitlines()
    lines[-2] = "nan " + lines[-2].split(" ", 1)[1]
    _refused("\n".join(lines), "frame 2 column 0 (Hips Xposition) is nan")
    lines[-2] = "inf " + lines[-2].split(" ", 1)[1]
    _refused("\n".join(lines), "is inf; expected a finite number")


@pytest.mark.parametrize(("text", "match"), [
    ("HIERARCHY\nROOT", "the file ends where the name of a ROOT was expected"),
    ("HIERARCHY\nROOT Hips {\nOFFSET 0 0 0\nCHANNELS inf", "expected a whole number"),
    (bvh_text().replace("Zrotation", "Qrotation", 1), "channel 'Qrotation' of 'Hips'"),
    ("HIERARCHY\nOFFSET 1 2 3", "an OFFSET outside any joint"),
    ("HIERARCHY\nROOT Hips { OFFSET 0 nan 0 }", "the offset of 'Hips' is nan"),
    ("HIERARCHY\nROOT Hips { CHANNELS 1 Xposition MOTION", "the hierarchy is not closed"),
    ("HIERARCHY\nROOT Hips { CHANNELS 1 Xposition } }", "a '}' closes no joint"),
    (bvh_text().replace("CHANNELS 6", "CHANNELS 100000000000", 1), "expected 0 to 6"),
    (bvh_text().replace("Frames: 4", "Frames: 0"), "the motion has no frames"),
    (bvh_text().replace("Frames: 4", "Frames: 1000000000000"), "frames of 66 channels need"),
    (bvh_text().replace("Frames: 4", "Frames: 4.5"), "the frame count: expected a whole"),
])
def test_malformed_hierarchies_give_one_clear_error(text: str, match: str) -> None:
    """Issue 19 defect 3 (IndexError, OverflowError, ValueError escaped) and the rest."""
    _refused(text, match)


@pytest.mark.parametrize("frame_time", ["0", "1000", "1e6", "-0.01", "nan", "1e-9"])
def test_frame_times_outside_a_clip_rate_are_refused(frame_time: str) -> None:
    """Issue 19 defect 4: ``Frame Time: 1000`` over three frames allocated gigabytes when the
    clip was resampled."""
    _refused(bvh_text(frame_time=frame_time), "frame time" if frame_time != "nan" else "nan")


def test_a_clip_with_bad_values_never_reaches_a_simulated_take(tmp_path) -> None:
    from selfcontact_retarget.simulation.session import simulate

    path = tmp_path / "nan.bvh"
    path.write_text(bvh_text(frames=4).replace("92.0000", "nan", 1))
    with pytest.raises(ClipError, match="is nan"):
        simulate("default", script=f"bvh:{path}", calibration=False)


@pytest.mark.parametrize(("asf_edit", "amc_edit", "match"), [
    (("length 0.45", "length -1"), None, "expected a positive scale"),
    (("angle deg", "angle grad"), None, "expected 'deg' or 'rad'"),
    (("dof rz", "dof tx"), None, "expected some of rx ry rz"),
    (("axis 0 0 90 XYZ", "axis 0 0 90 XYY"), None, "expected an order of X, Y and Z"),
    (("lradius lhand", "lradius lfoot"), None, "names 'lfoot', which no bone defines"),
    (("direction 1 0 0", "direction 0 0 0"), None, "expected a non-zero direction"),
    (None, ("lhumerus 0.0", "lhumerus nan"), "bone 'lhumerus' of frame 0"),
    (None, ("lhumerus 0.0", "lhumerus 0.0 1.0"), "has 2 values; its dof need 1"),
    (None, ("lhumerus 0.0", "lfemur 0.0"), "'lfemur' is not a moving bone"),
    (None, ("1\n", ""), "before the first frame number"),
])
def test_malformed_acclaim_files_give_one_clear_error(tmp_path, asf_edit, amc_edit,
                                                       match) -> None:
    asf, amc = asf_text(), amc_text([{}])
    if asf_edit:
        asf = asf.replace(*asf_edit, 1)
    if amc_edit:
        amc = amc.replace(*amc_edit, 1)
    (tmp_path / "a.asf").write_text(asf)
    (tmp_path / "a.amc").write_text(amc)
    with pytest.raises(AcclaimError, match=match):
        read_clip(tmp_path / "a.amc")


def test_an_amc_without_frames_or_its_skeleton_is_refused(tmp_path) -> None:
    (tmp_path / "a.asf").write_text(asf_text())
    (tmp_path / "a.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n")
    with pytest.raises(AcclaimError, match="the motion has no frames"):
        read_clip(tmp_path / "a.amc")
    (tmp_path / "b.asf").write_text(asf_text())
    (tmp_path / "c.amc").write_text(amc_text([{}]))
    with pytest.raises(ClipError, match="cannot tell its skeleton"):
        read_clip(tmp_path / "c.amc")
    assert len(read_clip(f"{tmp_path / 'b.asf'}:{tmp_path / 'c.amc'}")) == 1
    with pytest.raises(ClipError, match=r"expected a \.bvh, or an \.amc"):
        read_clip(tmp_path / "a.asf")
