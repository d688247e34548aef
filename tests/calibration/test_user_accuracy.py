"""Accuracy of the user calibration against the virtual performer's true body, with its
realistic device noise (tracker noise and soft-tissue wobble, dropouts, marker occlusions),
over 5 seeds and the default, child, heavy and tall bodies.

Limits (millimetres): shoulder and hip centres 15, elbows and knees 8, wrists, ankles and finger
bases 5, the hand bone's end 2, limb radii 5, finger radii 2; the hand bone's rest frame in its
tracker's frame within 1.5 degrees (the three hand targets ride in it). Joints are compared in
the frame of every tracker that stores them, radii at both ends of each capsule.
"""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.calibration.user import calibrate_user, compare_profiles
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES

from .sessions import calibration_session

BODIES = ("default", "child", "heavy", "tall")
SEEDS = range(5)

LIMITS_MM = {
    **{f"{j}_{s}": 15.0 for s in SIDES for j in ("shoulder", "hip")},
    **{f"{j}_{s}": 8.0 for s in SIDES for j in ("elbow", "knee")},
    **{f"{j}_{s}": 5.0 for s in SIDES for j in ("wrist", "ankle")},
    **{f"{f}_base_{s}": 5.0 for s in SIDES for f in FINGERS},
    **{f"hand_end_{s}": 2.0 for s in SIDES},
}
RADIUS_LIMITS_MM = {
    **{f"{b}_{s}": 5.0 for s in SIDES for b in ("upperarm", "forearm", "thigh", "shin")},
    **{f"{f}_{k}_{s}": 2.0 for s in SIDES for f in FINGERS for k in ("01", "02", "03")},
}
HAND_FRAME_LIMIT_DEG = 1.5


def hand_frame_errors_deg(calibrated, truth) -> dict[str, float]:
    """Angle (degrees) between the calibrated and the true rest frame of each hand bone, both
    seen from the hand's tracker."""
    out = {}
    for s in SIDES:
        mine = calibrated.tracker(f"hand_{s}").bone_in_tracker[:3, :3]
        true = truth.tracker(f"hand_{s}").bone_in_tracker[:3, :3]
        cos = (np.trace(true.T @ mine) - 1.0) / 2.0
        out[f"hand_{s} frame"] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return out


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("body", BODIES)
def test_calibration_accuracy(body, seed):
    captures, truth = calibration_session(body, seed, "realistic")
    result = calibrate_user(captures)
    errors = compare_profiles(result.profile, truth)
    unmeasured = [j for j in LIMITS_MM if j not in errors.joints] + \
        [r for r in RADIUS_LIMITS_MM if r not in errors.radii]
    assert not unmeasured, (unmeasured, result.failures)
    over = {j: round(errors.joints[j], 2) for j, limit in LIMITS_MM.items()
            if errors.joints[j] > limit}
    over |= {r: round(errors.radii[r], 2) for r, limit in RADIUS_LIMITS_MM.items()
             if errors.radii[r] > limit}
    over |= {h: round(angle, 2) for h, angle in
             hand_frame_errors_deg(result.profile, truth).items()
             if angle > HAND_FRAME_LIMIT_DEG}
    assert not over, over

