"""The calibration step catalogue: complete, well named, and consistent with the body model."""

import pytest

from selfcontact_retarget.core.formats.frame import FINGERTIP_MARKERS, STANDARD_ROLES
from selfcontact_retarget.core.model.body_model import MESH_LAYOUTS
from selfcontact_retarget.core.model.calibration_steps import (
    CALIBRATION_STEPS,
    STEPS_BY_NAME,
    TORSO_MEASURED,
    CalibrationStep,
    required_steps,
    step,
)
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, USER_TOPOLOGY


def test_names_are_unique_and_cover_appendix_b() -> None:
    names = [s.name for s in CALIBRATION_STEPS]
    assert len(names) == len(set(names))
    expected = {"palms_together", "stand_straight", "glove_open", "glove_fist",
                "skull_top", "skull_left", "skull_right", "skull_back",
                "skull_base_l", "skull_base_r"}
    expected |= {f"jaw_{p}" for p in ("ear_l", "ear_r", "upper_lip", "chin", "jaw_l", "jaw_r")}
    expected |= {f"torso_{p}" for p in MESH_LAYOUTS["torso"].point_names}
    for s in SIDES:
        expected |= {f"wrist_top_{s}", f"wrist_bottom_{s}", f"ankle_inner_{s}",
                     f"ankle_outer_{s}", f"elbow_flex_{s}", f"knee_flex_{s}",
                     f"elbow_inner_{s}", f"elbow_outer_{s}", f"knee_inner_{s}",
                     f"knee_outer_{s}", f"shoulder_swing_{s}", f"hip_swing_{s}",
                     f"shoulder_front_{s}", f"shoulder_back_{s}", f"hip_front_{s}",
                     f"hip_back_{s}"}
        expected |= {f"finger_base_{f}_{s}" for f in FINGERS}
        expected |= {f"palm_{p}_{s}" for p in MESH_LAYOUTS[f"palm_{s}"].point_names}
        expected |= {f"sole_{p}_{s}" for p in MESH_LAYOUTS[f"sole_{s}"].point_names}
    assert set(names) == expected


def test_targets_touchers_and_frames_are_real_names() -> None:
    joints = set(USER_TOPOLOGY.joint_names)
    for s in CALIBRATION_STEPS:
        assert s.frame_role in STANDARD_ROLES, s.name
        mesh_point = s.target_mesh_point
        if mesh_point is not None:
            mesh, point = mesh_point
            assert point in MESH_LAYOUTS[mesh].point_names, s.name
        elif s.kind == "touch":
            assert s.target in joints | {"skull"} | set(MESH_LAYOUTS), s.name
        if s.toucher is not None:
            assert s.toucher in FINGERTIP_MARKERS or s.toucher in {"palm_l", "palm_r"}, s.name
        # a hand cannot touch itself: per-side limb steps use the other hand's index
        if (s.side is not None and s.toucher is not None and s.toucher.startswith("index")
                and not s.name.startswith("skull_base")):
            assert s.toucher.endswith("_" + ("r" if s.side == "l" else "l")), s.name


def test_motions_have_enough_frames_and_spread() -> None:
    for name in ("elbow_flex_l", "knee_flex_r"):
        assert step(name).kind == "motion"
        assert step(name).min_frames >= 150
        assert step(name).min_spread_deg >= 60
    for name in ("shoulder_swing_l", "hip_swing_r"):
        assert step(name).kind == "motion" and step(name).min_spread_deg > 0


def test_hand_is_not_flipped_back_and_forth() -> None:
    # On each hand, every touch on its back comes before every touch on its palm side.
    order = [s.name for s in CALIBRATION_STEPS]
    for side in SIDES:
        back = [order.index(f"wrist_top_{side}")] + \
               [order.index(f"finger_base_{f}_{side}") for f in FINGERS]
        front = [order.index(f"wrist_bottom_{side}")] + \
                [order.index(n) for n in order if n.startswith("palm_") and n.endswith(side)]
        assert max(back) < min(front)
    assert order[0] == "palms_together"


def test_optional_steps_are_the_belly_centre() -> None:
    optional = {s.name for s in CALIBRATION_STEPS if s.optional}
    assert optional == {f"torso_belly_centre_{a}_{b}" for a in ("upper", "lower")
                        for b in ("l", "r")}
    assert len([s for s in required_steps() if s.name.startswith("torso_")]) == \
        len(TORSO_MEASURED) == 10


def test_lookup_and_validation_errors() -> None:
    assert step("jaw_chin") is STEPS_BY_NAME["jaw_chin"]
    with pytest.raises(KeyError, match="'palm_middle_l' is not a calibration step"):
        step("palm_middle_l")
    with pytest.raises(ValueError, match="kind must be one of"):
        CalibrationStep("x", "wave", None, "wrist_l", None, "hand_l", "", 10)
    with pytest.raises(ValueError, match="a touch needs a toucher"):
        CalibrationStep("x", "touch", None, "wrist_l", None, "hand_l", "", 10)
    with pytest.raises(ValueError, match="side must be"):
        CalibrationStep("x", "hold", "left", "pelvis", None, "root", "", 10)
