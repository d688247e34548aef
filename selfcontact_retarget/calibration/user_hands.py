"""The hands' calibration steps: the palm plane from the palms together, each hand's
wrist, finger bases, tips and radii, and the flex gloves' open and fist readings."""

from __future__ import annotations

import itertools
import logging

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import FINGER_CHANNELS
from ..core.formats.profiles import CurlCalibration
from ..core.geometry import transforms
from ..core.geometry.fitting import (
    FitError,
    fit_plane,
)
from ..core.model.calibration_steps import (
    PALM_POINTS,
)
from ..core.model.humanoid import (
    FINGERS,
    SIDES,
    finger_joint_name,
    other_side,
)
from .captures import Capture, CaptureError
from .user_steps import (
    FIST_FLEXION,
    PHALANX_FRACTIONS,
    PRESSED_LIMIT,
    STILL_USABLE_MINIMUM,
    CalibratorBase,
    HandMeasure,
    StepError,
    fist_flexion_from_reach,
    hand_end,
    unit,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


class HandSteps(CalibratorBase):
    """The hands' calibration steps: the palm plane from the palms together, each hand's"""

    # ------------------------------------------------------------------------- hands

    def hands_from_palms_together(self) -> None:
        name = "palms_together"
        capture = self.capture(name)
        tips = {}
        try:
            for s in SIDES:
                capture.world_from_tracker(f"hand_{s}")
                for f in FINGERS:
                    tips[(s, f)] = capture.marker_world(finger_joint_name(f, "tip", s))
        except CaptureError as exc:
            raise StepError(name, str(exc).split(": ", 1)[-1].split("; ")[0]) from None
        hands = np.concatenate([capture.world_from_tracker(f"hand_{s}").reshape(len(capture), -1)
                                for s in SIDES], axis=1)
        good = self.usable_mask(name, hands, "a hand tracker")
        # Each finger pair is used where both its markers are seen (occlusions differ).
        seen = {f: good & np.all(np.isfinite(np.concatenate([tips[("l", f)], tips[("r", f)]],
                                                           axis=1)), axis=1) for f in FINGERS}
        fingers = [f for f in FINGERS if seen[f].sum() >= 3]
        if len(fingers) < 3:
            raise StepError(name, f"only {len(fingers)} fingers' markers were seen on both "
                                  "hands; the palm plane needs at least 3")
        for f in FINGERS:
            if f not in fingers:
                for s in SIDES:
                    self.lack(f"{f}_{s}", f"step '{name}': the {f} markers were not seen")
        for s in SIDES:
            inverse = transforms.rigid_inverse(capture.world_from_tracker(f"hand_{s}"))
            other = other_side(s)
            own = {f: transforms.transform_points(inverse[seen[f]], tips[(s, f)][seen[f]])
                   for f in fingers}
            mids = {f: transforms.transform_points(
                inverse[seen[f]], 0.5 * (tips[(s, f)][seen[f]] + tips[(other, f)][seen[f]]))
                for f in fingers}
            own_mean = {f: p.mean(axis=0) for f, p in own.items()}
            pressed = list(fingers)
            for _ in range(2):
                try:
                    plane = fit_plane(np.concatenate([mids[f] for f in pressed]),
                                      f"step '{name}'")
                except FitError as exc:
                    raise StepError(name, str(exc).split(": ", 1)[-1]) from None
                # The hand's own fingertips lie on its back's side of the contact plane; a
                # vote over the fingers, since a thumb can cross the plane.
                votes = sum(1 if (own_mean[f] - plane.origin) @ plane.normal < 0 else -1
                            for f in pressed)
                volar = plane.normal if votes > 0 else -plane.normal
                heights = {f: float(-(own_mean[f] - plane.origin) @ volar) for f in fingers}
                typical = float(np.median([heights[f] for f in pressed]))
                # A finger whose tip is not about one radius above the contact plane was not
                # pressed flat (a thumb held across the palm): refit without it.
                flat = [f for f in fingers if 0.0 < heights[f] < PRESSED_LIMIT * typical]
                if flat == pressed or len(flat) < 3:
                    break
                pressed = flat
            result = HandMeasure(plane.origin, volar)
            for f in fingers:
                # The fingertip's end sits on the finger's axis, one radius from the contact
                # plane between the palms.
                result.tips[f] = own_mean[f]
                if f in pressed:
                    result.radii[f] = float(np.mean(np.abs((own[f] - plane.origin) @ volar)))
                else:
                    log.info("palms_together: the %s of hand %s was not pressed flat (tip %.0f "
                             "mm from the palm plane); its radius comes from its knuckle "
                             "touch", f, s, 1000 * heights[f])
            self.hands[s] = result
        self.ok(name)

    def hand(self, s: str) -> None:
        hand_role = f"hand_{s}"
        palm = self.hands.get(s)
        wrist_parts = [f"wrist_{s}"]

        def wrist() -> None:
            top, bottom = self.touch_pair((f"wrist_top_{s}", f"wrist_bottom_{s}"))
            self.joints[(hand_role, f"wrist_{s}")] = 0.5 * (top + bottom)
            self.radii[f"wrist_{s}"] = 0.5 * float(np.linalg.norm(top - bottom))

        self.attempt(wrist_parts, wrist)
        for f in FINGERS:
            base_joint = finger_joint_name(f, "base", s)
            finger_parts = [base_joint, *(finger_joint_name(f, j, s) for j in ("j1", "j2",
                                                                              "tip"))]
            if palm is None or f not in palm.tips:
                for part in finger_parts:
                    self.lack(part, "step 'palms_together' could not be used for it")
                self.lack(f"{f}_{s}", "step 'palms_together' could not be used (finger "
                                      "radius)")
                continue
            marker = palm.tips[f]

            def base(f: str = f, base_joint: str = base_joint, marker: Array = marker) -> None:
                p = self.fingertip_touch(f"finger_base_{f}_{s}")
                height = float(-(p - palm.origin) @ palm.volar)
                on_plane = p + height * palm.volar
                if f not in palm.radii:
                    # Not pressed flat: the knuckle's top is one finger thickness above the
                    # palm surface.
                    if height <= 0:
                        raise StepError(f"finger_base_{f}_{s}", "the touch is not on the back "
                                                                "of the hand")
                    palm.radii[f] = 0.5 * height
                radius = palm.radii[f]
                b = on_plane - radius * palm.volar
                self.joints[(hand_role, base_joint)] = b
                # The marker is the very end of the fingertip: the tip joint is one finger
                # radius back along the extended finger.
                tip = marker - radius * unit(marker - b)
                self.joints[(hand_role, finger_joint_name(f, "tip", s))] = tip
                fractions = PHALANX_FRACTIONS[f]
                j1 = b + fractions[0] * (tip - b)
                j2 = b + (fractions[0] + fractions[1]) * (tip - b)
                self.joints[(hand_role, finger_joint_name(f, "j1", s))] = j1
                self.joints[(hand_role, finger_joint_name(f, "j2", s))] = j2

            if not self.attempt(finger_parts[:3], base):
                wrist_p = self.joints.get((hand_role, f"wrist_{s}"))
                radius = palm.radii.get(f)
                if radius is None:
                    self.lack(finger_joint_name(f, "tip", s), "its finger radius was not "
                                                              "measured")
                elif wrist_p is not None:
                    # Without the base, the wrist gives the finger's direction closely enough
                    # to step back from the fingertip's end to the tip joint.
                    self.joints[(hand_role, finger_joint_name(f, "tip", s))] = \
                        marker - radius * unit(marker - wrist_p)
                else:
                    self.lack(finger_joint_name(f, "tip", s), "needs the finger base or the "
                                                              "wrist")
        for point in PALM_POINTS:
            if palm is None:
                break

            def palm_point(point: str = point) -> None:
                p = self.fingertip_touch(f"palm_{point}_{s}")
                self.palm_points[s][point] = p - ((p - palm.origin) @ palm.volar) * palm.volar

            self.attempt([f"palm_{s}.{point}"], palm_point)
        if palm is None:
            self.lack(f"palm_{s}", "step 'palms_together' could not be used (palm plane)")
        middle_base = self.joints.get((hand_role, finger_joint_name("middle", "base", s)))
        wrist_p = self.joints.get((hand_role, f"wrist_{s}"))
        if middle_base is not None and wrist_p is not None and palm is not None:
            self.joints[(hand_role, f"hand_end_{s}")] = hand_end(wrist_p, middle_base,
                                                                 palm.tips.get("middle"),
                                                                 palm.volar)
        else:
            self.lack(f"hand_end_{s}", f"needs the wrist, the palm plane and the middle finger "
                                       f"base of hand {s}")


    def gloves(self) -> None:
        open_cap, fist_cap = self.caps.get("glove_open"), self.caps.get("glove_fist")
        if open_cap is None and fist_cap is None:
            return  # no flex gloves in this session

        def calibrate() -> None:
            opened = self.hold("glove_open")
            fist = self.hold("glove_fist")
            channels = [c for c in FINGER_CHANNELS if c in opened.take.header.curls
                        and c in fist.take.header.curls]
            if not channels:
                raise StepError("glove_open", "no glove curl channel was recorded")
            problems: list[StepError] = []
            for c in channels:
                o = opened.curl_values(c)
                f = fist.curl_values(c)
                o, f = o[np.isfinite(o)], f[np.isfinite(f)]
                problem = None
                if len(o) == 0:
                    problem = StepError("glove_open", f"channel '{c}' gave no reading")
                elif len(f) == 0:
                    problem = StepError("glove_fist", f"channel '{c}' gave no reading")
                elif abs(np.median(f) - np.median(o)) < 1e-9:
                    problem = StepError("glove_fist", f"channel '{c}' reads the same open and "
                                                      "closed; the sensor did not respond")
                if problem is not None:
                    # One dead sensor does not lose the others.
                    problems.append(problem)
                    self.lack(f"curl.{c}", problem.problem)
                    continue
                self.curls.append(CurlCalibration(c, float(np.median(o)), float(np.median(f)),
                                                  self.fist_flexion(fist, c)))
            for problem in problems:
                self.fail(problem)
            self.ok("glove_open")
            self.ok("glove_fist")

        self.attempt(["gloves"], calibrate)

    def fist_flexion(self, fist: Capture, channel: str) -> float:
        """The flexion (radians, at each of the finger's joints) of the fist held in
        ``fist``: measured from the fingertip marker when the glove has one and the finger is
        calibrated, else :data:`FIST_FLEXION`."""
        finger, s = channel.rsplit("_", 1)
        role = f"hand_{s}"
        marker = finger_joint_name(finger, "tip", s)
        names = [finger_joint_name(finger, j, s) for j in ("base", "j1", "j2", "tip")]
        hand = self.hands.get(s)
        if marker not in fist.markers or not fist.has_role(role) or hand is None \
                or finger not in hand.radii or not all((role, n) in self.joints for n in names):
            return float(FIST_FLEXION)
        local = fist.marker_in_tracker(marker, role)
        local = local[np.all(np.isfinite(local), axis=1)]
        if len(local) < STILL_USABLE_MINIMUM:
            return float(FIST_FLEXION)
        joints = [self.joints[(role, n)] for n in names]
        lengths = [float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(joints)]
        reach = float(np.linalg.norm(local - joints[0], axis=1).mean())
        return fist_flexion_from_reach(lengths, hand.radii[finger], reach)
