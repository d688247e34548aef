"""Accuracy of the user calibration against the virtual performer's true body, with its
realistic device noise (tracker noise and soft-tissue wobble, dropouts, marker occlusions),
over 5 seeds and the default, child, heavy and tall bodies.

Limits (millimetres): shoulder and hip centres 15, elbows and knees 8, wrists, ankles and finger
bases 5, limb radii 5, finger radii 2. Joints are compared in the frame of every tracker that
stores them, radii at both ends of each capsule.
"""

from __future__ import annotations

import pytest

from selfcontact_retarget.calibration.user import calibrate_user, compare_profiles
from selfcontact_retarget.core.humanoid import FINGERS, SIDES

from .sessions import calibration_session

BODIES = ("default", "child", "heavy", "tall")
SEEDS = range(5)

LIMITS_MM = {
    **{f"{j}_{s}": 15.0 for s in SIDES for j in ("shoulder", "hip")},
    **{f"{j}_{s}": 8.0 for s in SIDES for j in ("elbow", "knee")},
    **{f"{j}_{s}": 5.0 for s in SIDES for j in ("wrist", "ankle")},
    **{f"{f}_base_{s}": 5.0 for s in SIDES for f in FINGERS},
}
RADIUS_LIMITS_MM = {
    **{f"{b}_{s}": 5.0 for s in SIDES for b in ("upperarm", "forearm", "thigh", "shin")},
    **{f"{f}_{k}_{s}": 2.0 for s in SIDES for f in FINGERS for k in ("01", "02", "03")},
}


def _errors(body: str, seed: int):
    captures, truth = calibration_session(body, seed, "realistic")
    result = calibrate_user(captures)
    return result, compare_profiles(result.profile, truth)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("body", BODIES)
def test_calibration_accuracy(body, seed):
    result, errors = _errors(body, seed)
    unmeasured = [j for j in LIMITS_MM if j not in errors.joints] + \
        [r for r in RADIUS_LIMITS_MM if r not in errors.radii]
    assert not unmeasured, (unmeasured, result.failures)
    over = {j: round(errors.joints[j], 2) for j, limit in LIMITS_MM.items()
            if errors.joints[j] > limit}
    over |= {r: round(errors.radii[r], 2) for r, limit in RADIUS_LIMITS_MM.items()
             if errors.radii[r] > limit}
    assert not over, over

