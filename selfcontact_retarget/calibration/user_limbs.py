"""The limbs' calibration steps: feet and toes, the elbow and knee hinges (plane and
circle fits of the traced wrist or ankle) and the shoulder and hip anchors."""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.geometry import transforms
from ..core.geometry.fitting import (
    FitError,
    fit_circle,
    fit_rotation_centre,
    rotation_spread_deg,
)
from ..core.model.calibration_steps import (
    SOLE_POINTS,
    step,
)
from .captures import Capture, CaptureError
from .user_steps import (
    ANCHOR_AGREEMENT_MM,
    HINGE_AGREEMENT_MM,
    TOE_HEIGHT_RATIO,
    CalibratorBase,
    HingeMeasure,
    StepError,
    usable_minimum,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


class LimbSteps(CalibratorBase):
    """The limbs' calibration steps: feet and toes, the elbow and knee hinges (plane and"""

    # ------------------------------------------------------------------------- feet

    def foot(self, s: str) -> None:
        role = f"foot_{s}"
        for point in SOLE_POINTS:
            def sole(point: str = point) -> None:
                name = f"sole_{point}_{s}"
                marker = step(name).toucher
                assert marker is not None

                def on_floor(c: Capture) -> Array:
                    p = c.marker_world(marker).copy()
                    p[:, 2] = 0.0  # the fingertip projected to the floor
                    return p

                self.sole_points[s][point] = self.touch(name, role, on_floor)

            self.attempt([f"sole_{s}.{point}"], sole)

        def ankle() -> None:
            inner, outer = self.touch_pair((f"ankle_inner_{s}", f"ankle_outer_{s}"))
            self.joints[(role, f"ankle_{s}")] = 0.5 * (inner + outer)
            self.radii[f"ankle_{s}"] = 0.5 * float(np.linalg.norm(inner - outer))

        self.attempt([f"ankle_{s}"], ankle)

    def toe(self, s: str) -> None:
        """The toe joint above the middle of the ball of the foot (needs the standing pose to
        know the floor's up in the foot's frame)."""
        role = f"foot_{s}"
        sole = self.sole_points[s]
        ankle_p = self.joints.get((role, f"ankle_{s}"))
        pose = self.standing.get(role)
        if ankle_p is None or pose is None or not all(p in sole for p in ("ball_inner",
                                                                        "ball_outer")):
            self.lack(f"toe_{s}", f"needs the ankle, both ball points of sole {s} and the "
                                  "standing pose")
            return
        up = pose[:3, :3].T @ UP
        ball = 0.5 * (sole["ball_inner"] + sole["ball_outer"])
        height = float((ankle_p - ball) @ up)
        self.joints[(role, f"toe_{s}")] = ball + TOE_HEIGHT_RATIO * height * up

    # ------------------------------------------------------------------------- limbs

    def hinge(self, s: str, limb: str) -> None:
        """Elbow (limb 'arm') or knee ('leg') of side ``s``."""
        if limb == "arm":
            joint, anchored, effector_role, effector = "elbow", "upperarm", "hand", "wrist"
        else:
            joint, anchored, effector_role, effector = "knee", "thigh", "foot", "ankle"
        name = f"{joint}_flex_{s}"
        role = f"{anchored}_{s}"
        joint_name = f"{joint}_{s}"

        def flex() -> None:
            capture = self.capture(name)
            spec = step(name)
            try:
                effector_frames = capture.world_from_tracker(f"{effector_role}_{s}")
                anchor_frames = capture.world_from_tracker(role)
            except CaptureError as exc:
                raise StepError(name, str(exc).split(": ", 1)[-1].split("; ")[0]) from None
            local_effector = self.joints.get((f"{effector_role}_{s}", f"{effector}_{s}"))
            traced = (transforms.transform_points(effector_frames, local_effector)
                      if local_effector is not None else effector_frames[:, :3, 3])
            points = transforms.transform_points(transforms.rigid_inverse(anchor_frames), traced)
            good = self.usable_mask(name, points, f"tracker '{role}' or '{effector_role}_{s}'")
            points = points[good]
            # The turn of the limb itself, before any fit: a circle fitted to a short noisy arc
            # can make it look wide.
            turned = rotation_spread_deg(np.swapaxes(anchor_frames[good, :3, :3], -1, -2)
                                         @ effector_frames[good, :3, :3])
            if turned < spec.min_spread_deg:
                raise StepError(name, f"the joint turned {turned:.0f} degrees; it needs at "
                                      f"least {spec.min_spread_deg:.0f} degrees (flex and "
                                      "extend it fully while capturing)")
            try:
                circle = fit_circle(points, f"step '{name}'", min_points=usable_minimum(spec),
                                    min_spread_deg=spec.min_spread_deg)
            except FitError as exc:
                raise StepError(name, str(exc).split(": ", 1)[-1]) from None
            n = circle.normal
            # Articular limit: the joint never passes straight, so the samples' mean lies on the
            # flexed side of the half-plane through the tracker and the centre.
            extension = circle.center - (circle.center @ n) * n  # tracker (origin) -> centre
            mean = points[circle.inliers].mean(axis=0) - circle.center
            mean -= (mean @ n) * n
            side = float(np.cross(extension, mean) @ n)
            if abs(side) < 1e-12:
                raise StepError(name, "the samples do not show which way the joint flexes")
            self.hinges[f"{joint}_{s}"] = HingeMeasure(circle.center, n if side > 0 else -n,
                                                 local_effector is not None)
            self.ok(name)

        self.attempt([f"{joint_name}.axis"], flex)
        hinge = self.hinges.get(joint_name)

        def sides() -> None:
            inner, outer = self.touch_pair((f"{joint}_inner_{s}", f"{joint}_outer_{s}"))
            # The two touches sit across the joint along its flex axis: their mid-point is the
            # joint and half their distance the limb's radius there (the circle's centre, from
            # a tracker that wobbles on the moving limb, only gives the axis).
            mid = 0.5 * (inner + outer)
            self.radii[joint_name] = 0.5 * float(np.linalg.norm(outer - inner))
            if hinge is None:
                self.joints[(role, joint_name)] = mid
                return
            off_axis = mid - hinge.centre
            off_axis -= (off_axis @ hinge.axis) * hinge.axis
            gap = 1000.0 * float(np.linalg.norm(off_axis))
            if gap > HINGE_AGREEMENT_MM:
                raise StepError(f"{joint}_inner_{s}", f"the mid-point of this touch and "
                                                     f"'{joint}_outer_{s}' lies {gap:.0f} mm "
                                                     f"from the flex axis (expected within "
                                                     f"{HINGE_AGREEMENT_MM:.0f} mm); a touch "
                                                     "missed the joint")
            self.joints[(role, joint_name)] = mid

        if not self.attempt([f"{joint}_{s}.radius"], sides):
            self.radii.pop(joint_name, None)
            if hinge is not None and hinge.from_wrist:
                # Traced by the joint below, the circle's centre is already on the joint.
                self.joints[(role, joint_name)] = hinge.centre
            else:
                self.lack(joint_name, f"steps '{joint}_inner_{s}' and '{joint}_outer_{s}' are "
                                      f"needed to place it (with '{joint}_flex_{s}')")

    def anchor(self, s: str, limb: str) -> None:
        if limb == "arm":
            joint, role, swing, touches = "shoulder", f"upperarm_{s}", f"shoulder_swing_{s}", \
                ("front", "back")
        else:
            joint, role, swing, touches = "hip", f"thigh_{s}", f"hip_swing_{s}", \
                ("front", "back")
        joint_name = f"{joint}_{s}"

        def sphere() -> None:
            capture = self.capture(swing)
            spec = step(swing)
            try:
                limb = capture.world_from_tracker(role)
                root = capture.world_from_tracker("root")
            except CaptureError as exc:
                raise StepError(swing, str(exc).split(": ", 1)[-1].split("; ")[0]) from None
            good = self.usable_mask(swing, np.concatenate(
                [limb.reshape(len(limb), -1), root.reshape(len(root), -1)], axis=1),
                f"tracker 'root' or '{role}'")
            try:
                fit = fit_rotation_centre(limb[good], root[good], f"step '{swing}'",
                                          min_points=usable_minimum(spec),
                                          min_spread_deg=spec.min_spread_deg)
            except FitError as exc:
                raise StepError(swing, str(exc).split(": ", 1)[-1]) from None
            fitted[joint_name] = (fit.center_in_a, fit.center_in_b)
            self.ok(swing)

        fitted: dict[str, tuple[Array, Array]] = {}
        self.attempt([], sphere)

        def radius() -> None:
            names = (f"{joint}_{touches[0]}_{s}", f"{joint}_{touches[1]}_{s}")
            a, b = self.touch_pair(names, role)
            self.radii[joint_name] = 0.5 * float(np.linalg.norm(a - b))
            mid = 0.5 * (a + b)
            if joint_name in fitted:
                # Held still across the joint, the touches pin its centre more closely than
                # the swing (its tracker wobbles on the moving limb); they must agree with it.
                gap = 1000.0 * float(np.linalg.norm(mid - fitted[joint_name][0]))
                if gap > ANCHOR_AGREEMENT_MM:
                    raise StepError(names[0], f"the mid-point of this touch and '{names[1]}' "
                                              f"lies {gap:.0f} mm from the joint centre the "
                                              f"swing found (expected within "
                                              f"{ANCHOR_AGREEMENT_MM:.0f} mm); a touch missed "
                                              "the joint")
            self.joints[(role, joint_name)] = mid
            if joint == "hip":
                # The thigh turns between the two touches, so they straddle the hip in the
                # thigh's frame only: carry their mid-point into the root's frame.
                seen = [transforms.transform_points(
                    self.capture(name).tracker_in_tracker(role, "root"), mid)
                    for name in names if self.capture(name).has_role("root")]
                points = np.concatenate(seen) if seen else np.empty((0, 3))
                points = points[np.all(np.isfinite(points), axis=1)]
                if len(points):
                    self.anchors_in_root[joint_name] = points.mean(axis=0)
                elif joint_name in fitted:
                    self.anchors_in_root[joint_name] = fitted[joint_name][1]

        if not self.attempt([f"{joint_name}.radius"], radius):
            self.radii.pop(joint_name, None)
            if joint_name in fitted:
                self.joints[(role, joint_name)] = fitted[joint_name][0]
                self.anchors_in_root[joint_name] = fitted[joint_name][1]
            else:
                self.lack(joint_name, f"neither step '{swing}' nor the touches at the "
                                      f"{joint} could be used")
