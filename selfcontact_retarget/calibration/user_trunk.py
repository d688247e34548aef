"""The head's and the trunk's calibration steps: the jaw and skull, standing straight,
the pelvis and the torso's crude mesh."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.geometry import transforms
from ..core.geometry.fitting import (
    FitError,
    fit_sphere,
)
from ..core.model.calibration_steps import (
    JAW_POINTS,
    TORSO_MEASURED,
    TORSO_OPTIONAL,
    step,
)
from ..core.model.humanoid import (
    SIDES,
)
from .user_steps import (
    SPINE_ROOT_ABOVE,
    SPINE_ROOT_BEHIND,
    CalibratorBase,
    StepError,
    unit,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


class TrunkSteps(CalibratorBase):
    """The head's and the trunk's calibration steps: the jaw and skull, standing straight,"""

    # ------------------------------------------------------------------------- head

    def head(self) -> None:
        for point in JAW_POINTS:
            def jaw(point: str = point) -> None:
                self.jaw_points[point] = self.fingertip_touch(f"jaw_{point}")

            self.attempt([f"jaw.{point}"], jaw)

        def skull() -> None:
            names = [f"skull_{p}" for p in ("top", "left", "right", "back")]
            points = []
            failures = []
            for n in names:
                try:
                    points.append(self.fingertip_touch(n))
                except StepError as exc:
                    self.fail(exc)
                    failures.append(exc)
            if failures:
                raise failures[0]
            try:
                fit = fit_sphere(np.array(points), "the 4 skull touches", second_pass=False)
            except FitError as exc:
                raise StepError(names[0], str(exc)) from None
            self.skull = (fit.center, fit.radius)

        self.attempt(["skull"], skull)

        def skull_base() -> None:
            left, right = self.touch_pair(("skull_base_l", "skull_base_r"))
            self.joints[("hmd", "skull_base")] = 0.5 * (left + right)

        self.attempt(["skull_base"], skull_base)

    # ------------------------------------------------------------------------- trunk

    def stand(self) -> None:
        def standing() -> None:
            capture = self.hold("stand_straight")
            for role in capture.roles:
                frames = capture.world_from_tracker(role)
                good = np.all(np.isfinite(frames.reshape(len(frames), -1)), axis=1)
                if good.sum() == 0:
                    continue
                mean = frames[good].mean(axis=0)
                mean[:3, :3] = transforms.orthonormalized(mean[:3, :3])
                self.standing[role] = mean
            if "root" not in self.standing:
                raise StepError("stand_straight", "the root tracker was not tracked")
            self.ok("stand_straight")

        self.attempt(["sacrum_height", "spine_root"], standing)

    def pelvis(self) -> None:
        """Hips in the root frame (averaged over each hip swing), the sacrum origin, the spine
        root and the standing sacrum height."""
        hips = {}
        for s in SIDES:
            hip_thigh = self.joints.get((f"thigh_{s}", f"hip_{s}"))
            if hip_thigh is None:
                continue
            if f"hip_{s}" in self.anchors_in_root:
                # The swing's fit places the hip in the root tracker's frame directly.
                hips[s] = self.anchors_in_root[f"hip_{s}"]
                self.joints[("root", f"hip_{s}")] = hips[s]
                continue
            capture = self.caps.get(f"hip_swing_{s}")
            samples = []
            if capture is not None:
                samples.append(transforms.transform_points(
                    capture.tracker_in_tracker(f"thigh_{s}", "root"), hip_thigh))
            if "root" in self.standing and f"thigh_{s}" in self.standing:
                samples.append(transforms.transform_points(
                    transforms.rigid_inverse(self.standing["root"])
                    @ self.standing[f"thigh_{s}"], hip_thigh)[None])
            points = np.concatenate(samples) if samples else np.empty((0, 3))
            points = points[np.all(np.isfinite(points), axis=1)]
            if len(points):
                hips[s] = points.mean(axis=0)
                self.joints[("root", f"hip_{s}")] = hips[s]
            else:
                self.lack(f"hip_{s}.root", f"hip {s} was not seen from the root tracker")
        if len(hips) < 2:
            for part in ("pelvis", "spine_root", "sacrum_height"):
                self.lack(part, "both hips are needed for the sacrum")
            return
        pelvis = 0.5 * (hips["l"] + hips["r"])
        self.joints[("root", "pelvis")] = pelvis
        root = self.standing.get("root")
        if root is None:
            return
        left = unit(hips["l"] - hips["r"])
        up = root[:3, :3].T @ UP
        up = unit(up - (up @ left) * left)
        back = np.cross(up, left)
        self.joints[("root", "spine_root")] = pelvis + SPINE_ROOT_ABOVE * up \
            + SPINE_ROOT_BEHIND * back
        self.sacrum_height = float(transforms.transform_points(root, pelvis)[2])

    def torso(self) -> None:
        for point in (*TORSO_MEASURED, *TORSO_OPTIONAL):
            name = f"torso_{point}"
            if point in TORSO_OPTIONAL and name not in self.caps:
                continue

            def touch(point: str = point, name: str = name) -> None:
                palm = step(name).toucher
                assert palm is not None
                s = palm[-1]
                centre = self.palm_points[s].get("centre")
                if centre is None:
                    raise StepError(name, f"the centre of palm {s} is not calibrated (step "
                                          f"'palm_centre_{s}' or 'palms_together' failed)")
                self.torso_root[point] = self.touch(
                    name, "root",
                    lambda c: transforms.transform_points(c.world_from_tracker(f"hand_{s}"),
                                                          centre))

            self.attempt([f"torso.{point}"], touch)
