"""User calibration from self-touch (Appendix B): stored captures in, a UserProfile out.

Every quantity is measured in the frame of the tracker that will carry it (contract: a
``TrackerMount`` per role stores its bone's rest frame and its joints in the tracker's frame):

- hands (``hand_s`` frame): the palm plane from the palms-together pose (each fingertip marker
  averaged with its opposite, plane fit), the finger radii (the fingertip's distance to that
  plane), the extended fingertips, the wrist (mean of the top and bottom touches, half their
  distance the wrist radius), the finger bases (touch projected on the palm plane, lifted by the
  finger radius toward the back of the hand), the hand bone's end (from the wrist along the
  extended middle finger in the palm plane, level with its base) and the palm crude mesh
  (touches projected on the palm plane);
- feet (``foot_s``): the sole crude mesh (touches projected to the floor) and the ankle (mean of
  both malleoli, half their distance the ankle radius);
- elbows and knees (``upperarm_s`` / ``thigh_s``): the wrist (ankle) traced during the flexion is
  fitted with a plane and a circle (2-sigma second pass); the circle's normal is the flex axis,
  its sign set by the articular limit (the samples' mean lies on the flexed side of the
  half-plane through the tracker and the centre); the joint is the mid-point of the two side
  touches (checked against the axis), half their distance the limb radius there;
- shoulders and hips (``upperarm_s`` / ``thigh_s``): the centre of rotation of the swing (the
  centre of the spheres every point of the root tracker traces in the limb tracker's frame, 2-sigma
  second pass), then the mid-point of the diametric touches when they agree with it, half their
  distance the limb radius there. Departure from the paper, measured on the simulated performer
  with realistic tracker wobble: the sphere through the root tracker's own path puts a hip 50 to
  120 mm off, the centre of rotation 1 to 14 mm, the held touches under 1 mm;
- head (``hmd``): the jaw crude mesh (6 touches), the back-of-skull sphere (4 touches), the skull
  base (mean of 2 touches);
- trunk (``root``): the hips in the root frame, the sacrum origin at their mid-point, the spine
  root 10 cm above and 5 cm behind it (vertical while standing straight), the spine from there to
  the skull base in 12 equal vertebrae, clavicles from vertebra 5 to the shoulders, the torso
  crude mesh (palm-centre touches) stored in the closest vertebra's frame, the belly-centre points
  interpolated from the belly corners unless measured, and the standing sacrum height;
- flex gloves: each channel's open-hand and fist readings, and the fist's flexion measured from
  the fingertip markers when the gloves have them.

Each step that cannot be used (not captured, too few samples, NaN or lost samples, too little
angular spread, collinear points) gets a message naming it, what is wrong and how to redo it; the
other steps still compute and the profile lists every joint and element it could not measure in
``body.missing`` instead of inventing it. Joints that are missing still need a place in the rest
skeleton (a BodyModel is a whole skeleton): they are put where a generic body scaled onto the
measured joints has them, and are never stored in a tracker mount.
"""

from __future__ import annotations

import itertools
import logging
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.formats.frame import FINGER_CHANNELS, MOUNT_JOINTS, TRACKER_BONES
from ..core.formats.profiles import CurlCalibration, TrackerMount, UserProfile
from ..core.geometry import transforms
from ..core.geometry.fitting import (
    FitError,
    fit_circle,
    fit_plane,
    fit_rotation_centre,
    fit_sphere,
    rotation_spread_deg,
)
from ..core.model.body_model import (
    BELLY_CENTRE,
    BELLY_CORNERS,
    MESH_LAYOUTS,
    BodyModel,
    Capsule,
    CrudeMesh,
    MissingPart,
    Skeleton,
    Sphere,
    belly_centre_from_corners,
    crude_mesh_from_world,
)
from ..core.model.calibration_steps import (
    CALIBRATION_STEPS,
    JAW_POINTS,
    PALM_POINTS,
    SOLE_POINTS,
    TORSO_MEASURED,
    TORSO_OPTIONAL,
    CalibrationStep,
    step,
)
from ..core.model.humanoid import (
    FINGERS,
    SIDES,
    USER_TOPOLOGY,
    BoneKind,
    Topology,
    finger_bone_name,
    finger_joint_name,
    other_side,
    vertebra_joint_name,
)
from .captures import Capture, CaptureError, LoadedCaptures, load_session_captures

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

SPINE_ROOT_ABOVE = 0.10
"""Metres the spine root sits above the sacrum origin (Appendix B: sacrum height ~11 cm)."""
SPINE_ROOT_BEHIND = 0.05
"""Metres the spine root sits behind the sacrum origin."""

PHALANX_FRACTIONS: Mapping[str, tuple[float, float, float]] = {
    "thumb": (0.40, 0.33, 0.27),
    **{f: (0.49, 0.29, 0.22) for f in ("index", "middle", "ring", "pinky")},
}
"""Share of the base-to-tip length of each phalanx (proximal, middle, distal): the extended
finger is measured only at its two ends, so the inner joints follow typical proportions."""

TOE_HEIGHT_RATIO = 0.29
"""Height of the toe joint above the ball of the foot, as a share of the ankle's height: the
sole is measured on the floor, the toe joint sits inside the foot above it."""

FIST_FLEXION = np.pi / 2
"""Flexion (radians) of each finger joint in a fist when no marker measures it: the most the
finger model bends."""

PRESSED_LIMIT = 2.0
"""A fingertip further from the palms' contact plane than this many times the typical finger's
was not pressed flat: its radius is measured from its knuckle instead."""

STILL_TOUCH_MM = 15.0
"""A touch whose toucher wanders more than this (RMS, millimetres) was not held still."""

ANCHOR_AGREEMENT_MM = 40.0
"""The diametric touches at a shoulder or hip must straddle the centre the swing found within
this distance (millimetres), else one of them missed the joint."""

HINGE_AGREEMENT_MM = 30.0
"""The side touches at an elbow or knee must straddle the flex axis within this distance."""


class StepError(ValueError):
    """A calibration step that cannot be used; the message names the step, says what is wrong
    and how to redo it."""

    def __init__(self, name: str, problem: str) -> None:
        self.step = name
        self.problem = problem
        super().__init__(f"step '{name}': {problem}; {_redo(name)}")


MOTION_USABLE_SHARE = 1.0 / 3.0
"""The share of a motion's ``min_frames`` that must be usable (tracked, finite) samples."""

STILL_USABLE_MINIMUM = 5
"""The fewest usable samples a held touch or posture is averaged over."""


def usable_minimum(spec: CalibrationStep) -> int:
    """The fewest usable samples a capture of ``spec`` may have (its total length must still
    reach ``min_frames``: lost samples are dropped, not the capture)."""
    if spec.kind == "motion":
        return max(3, int(np.ceil(MOTION_USABLE_SHARE * spec.min_frames)))
    return min(STILL_USABLE_MINIMUM, spec.min_frames)


def _redo(name: str) -> str:
    try:
        return f"redo it: {step(name).instruction}"
    except KeyError:
        return "redo it"


@dataclass(frozen=True, eq=False)
class UserCalibration:
    """The result of a calibration: the profile and, for every step of the catalogue (and any
    extra capture found), ``"ok"`` or the message saying why it could not be used."""

    profile: UserProfile
    steps: Mapping[str, str]

    @property
    def failures(self) -> dict[str, str]:
        return {name: message for name, message in self.steps.items() if message != "ok"}

    @property
    def missing(self) -> tuple[MissingPart, ...]:
        return self.profile.body.missing

    def summary_lines(self) -> list[str]:
        """One line per step, then one per missing joint or element."""
        lines = [f"{name:28s} {message}" for name, message in self.steps.items()]
        ok = sum(1 for m in self.steps.values() if m == "ok")
        lines.append(f"{ok} of {len(self.steps)} steps ok")
        for part in self.missing:
            lines.append(f"missing {part.name}: {part.reason}")
        return lines


# ------------------------------------------------------------------------------- helpers


def _unit(v: Array) -> Array:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("cannot take the direction of a zero-length vector")
    return v / n


def _similarity(source: Array, target: Array) -> tuple[float, Array, Array]:
    """Scale, rotation (3, 3) and translation (3,) taking ``source`` (N, 3) onto ``target``
    (N, 3) in least squares (Umeyama)."""
    ms, mt = source.mean(axis=0), target.mean(axis=0)
    s, t = source - ms, target - mt
    u, d, vt = np.linalg.svd(t.T @ s)
    sign = np.eye(3)
    sign[2, 2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ sign @ vt
    var = float(np.sum(s**2))
    scale = float(np.sum(d * np.diag(sign)) / var) if var > 0 else 1.0
    return scale, rotation, mt - scale * rotation @ ms


def fist_flexion_from_reach(lengths: Iterable[float], radius: float, reach: float) -> float:
    """The flexion (radians, the same at each of a finger's three joints, as the glove's curl
    drives them) that brings the fingertip's end to ``reach`` metres from the finger's base;
    ``lengths`` are the three phalanges, ``radius`` the finger's (the end is one radius past
    the tip joint). Clamped to [0, :data:`FIST_FLEXION`]."""
    l1, l2, l3 = lengths
    angles = np.linspace(0.0, FIST_FLEXION, 721)

    def end_distance(alpha: Array) -> Array:
        # The finger curls in its own plane: segment k turns k * alpha from the extended line.
        x = l1 * np.cos(alpha) + l2 * np.cos(2 * alpha) + (l3 + radius) * np.cos(3 * alpha)
        y = l1 * np.sin(alpha) + l2 * np.sin(2 * alpha) + (l3 + radius) * np.sin(3 * alpha)
        return np.hypot(x, y)

    distance = end_distance(angles)  # decreasing over this range
    return float(np.interp(-reach, -distance, angles))


def hand_end(wrist: Array, middle_base: Array, middle_tip: Array | None,
             volar: Array) -> Array:
    """The hand bone's end (3,), from the wrist, the middle finger's base, the end of the
    extended middle finger (None when its marker was not seen) and the palm's volar normal,
    all (3,) in one frame.

    The hand bone runs from the wrist along the extended middle finger, in the palm plane, and
    ends level with the finger's base. The finger's base is not on that line (it sits some
    millimetres toward the thumb or the little finger): aiming at it instead turns the hand's
    frame, and so the three hand targets carried in it, about the palm normal (4 to 5 degrees,
    8 mm at the hand's end, on the virtual performer). Without the finger's direction, the
    bone aims at its base."""
    reach = middle_base - wrist
    direction = reach if middle_tip is None else middle_tip - middle_base
    direction = direction - (direction @ volar) * volar
    if np.linalg.norm(direction) < 1e-9:
        direction = reach - (reach @ volar) * volar
    u = _unit(direction)
    return wrist + (reach @ u) * u


def generic_standing_joints(topology: Topology = USER_TOPOLOGY) -> dict[str, Array]:
    """World joints (3,) of a generic 1.75 m body standing straight, facing -Y, arms hanging:
    where a joint that could not be measured is put in the rest skeleton (scaled onto the
    measured ones), never a measurement."""
    j: dict[str, Array] = {"pelvis": np.array([0.0, 0.0, 0.95])}
    j["spine_root"] = j["pelvis"] + np.array([0.0, SPINE_ROOT_BEHIND, SPINE_ROOT_ABOVE])
    skull = np.array([0.0, 0.03, 1.56])
    for k in range(1, topology.vertebrae):
        j[vertebra_joint_name(k)] = j["spine_root"] + k / topology.vertebrae * (skull
                                                                               - j["spine_root"])
    j["skull_base"] = skull
    j["head_top"] = skull + np.array([0.0, -0.01, 0.19])
    for s in SIDES:
        x = 1.0 if s == "l" else -1.0
        j[f"shoulder_{s}"] = np.array([0.18 * x, 0.02, 1.43])
        j[f"elbow_{s}"] = np.array([0.21 * x, 0.03, 1.14])
        j[f"wrist_{s}"] = np.array([0.23 * x, 0.0, 0.88])
        j[f"hand_end_{s}"] = np.array([0.235 * x, -0.005, 0.79])
        for k, finger in enumerate(FINGERS):
            base = np.array([0.235 * x, -0.03 + 0.015 * k, 0.79])
            if finger == "thumb":
                base = np.array([0.225 * x, -0.035, 0.85])
            for n, name in enumerate(("base", "j1", "j2", "tip")):
                j[finger_joint_name(finger, name, s)] = base + n * np.array([0.0, -0.002, -0.025])
        j[f"hip_{s}"] = np.array([0.09 * x, 0.0, 0.95])
        j[f"knee_{s}"] = np.array([0.095 * x, -0.01, 0.51])
        j[f"ankle_{s}"] = np.array([0.10 * x, 0.02, 0.08])
        j[f"toe_{s}"] = np.array([0.11 * x, -0.13, 0.02])
    return {name: np.asarray(p, dtype=np.float64) for name, p in j.items()}


@dataclass
class _Hand:
    origin: Array  # a point of the palm plane, hand frame
    volar: Array  # unit normal of the palm plane, pointing out of the palm
    radii: dict[str, float] = field(default_factory=dict)
    tips: dict[str, Array] = field(default_factory=dict)


@dataclass
class _Hinge:
    centre: Array  # on the flex axis, in the anchored tracker's frame
    axis: Array  # the flex axis (+X), anchored tracker's frame
    from_wrist: bool  # traced by the calibrated wrist/ankle (centre on the joint) or the tracker


class _Calibrator:
    """Computes every step from the captures; failures are recorded, never raised."""

    def __init__(self, captures: LoadedCaptures) -> None:
        self.caps = captures
        self.status: dict[str, str] = {}
        # (role, joint) -> position (3,) in that tracker's frame
        self.joints: dict[tuple[str, str], Array] = {}
        self.missing: dict[str, str] = {}
        self.radii: dict[str, float] = {}  # "wrist_l", "elbow_l", ... limb radius at joints
        self.hands: dict[str, _Hand] = {}
        self.hinges: dict[str, _Hinge] = {}
        self.anchors_in_root: dict[str, Array] = {}  # shoulders and hips seen from the root
        self.palm_points: dict[str, dict[str, Array]] = {s: {} for s in SIDES}
        self.sole_points: dict[str, dict[str, Array]] = {s: {} for s in SIDES}
        self.jaw_points: dict[str, Array] = {}
        self.torso_root: dict[str, Array] = {}  # torso points in the root tracker's frame
        self.skull: tuple[Array, float] | None = None
        self.standing: dict[str, Array] = {}  # role -> world-from-tracker while standing
        self.sacrum_height: float | None = None
        self.curls: list[CurlCalibration] = []
        for name, message in captures.unreadable.items():
            self.status[name.removesuffix(".take")] = message

    # ------------------------------------------------------------------ step bookkeeping

    def ok(self, name: str) -> None:
        self.status.setdefault(name, "ok")

    def fail(self, exc: StepError) -> None:
        # The first problem found with a step is the one to fix first.
        if self.status.get(exc.step, "ok") == "ok":
            self.status[exc.step] = str(exc)
        log.debug("%s", exc)

    def lack(self, part: str, reason: str) -> None:
        self.missing.setdefault(part, reason)

    def attempt(self, parts: Iterable[str], compute: Callable[[], None]) -> bool:
        """Run ``compute``; on a StepError, record it and list ``parts`` as missing."""
        try:
            try:
                compute()
            except CaptureError as exc:
                if exc.step is None:
                    raise
                # A capture without a tracker or marker a computation needs.
                raise StepError(exc.step, str(exc).split(": ", 1)[-1].split("; ")[0]) from None
        except StepError as exc:
            self.fail(exc)
            for part in parts:
                self.lack(part, f"step '{exc.step}' could not be used ({exc.problem})")
            return False
        return True

    def capture(self, name: str) -> Capture:
        if name in self.status and self.status[name] != "ok" and name not in self.caps:
            raise StepError(name, self.status[name])
        capture = self.caps.get(name)
        if capture is None:
            raise StepError(name, "was not captured")
        return capture

    def usable_mask(self, name: str, samples: Array, what: str) -> NDArray[np.bool_]:
        """Which rows of ``samples`` (F, ...) are finite, refusing a capture shorter than the
        step's ``min_frames`` or with fewer than :func:`usable_minimum` finite rows."""
        spec = step(name)
        flat = samples.reshape(len(samples), -1)
        good = np.all(np.isfinite(flat), axis=1)
        total = len(samples)
        if total < spec.min_frames:
            raise StepError(name, f"{total} samples; it needs at least {spec.min_frames}")
        need = usable_minimum(spec)
        if good.sum() < need:
            raise StepError(name, f"{total - int(good.sum())} of {total} samples are NaN or "
                                  f"lost ({what} not tracked); {int(good.sum())} usable, it "
                                  f"needs at least {need}")
        return good

    def usable(self, name: str, samples: Array, what: str) -> Array:
        """The finite rows of ``samples`` (see :meth:`usable_mask`)."""
        return samples[self.usable_mask(name, samples, what)]

    def touch(self, name: str, role: str, toucher_world: Callable[[Capture], Array]) -> Array:
        """The held touch of step ``name``: the toucher (F, 3 world) averaged in ``role``'s
        frame, refusing a wandering toucher."""
        capture = self.capture(name)
        try:
            local = capture.points_in_tracker(role, toucher_world(capture))
        except CaptureError as exc:
            raise StepError(name, str(exc).split(": ", 1)[-1].split("; ")[0]) from None
        good = self.usable(name, local, f"the toucher or tracker '{role}'")
        spread_mm = 1000.0 * float(np.sqrt(np.mean(np.sum((good - good.mean(0)) ** 2, 1))))
        if spread_mm > STILL_TOUCH_MM:
            raise StepError(name, f"the toucher moved {spread_mm:.0f} mm (RMS) during the "
                                  f"touch; it must stay within {STILL_TOUCH_MM:.0f} mm")
        self.ok(name)
        return good.mean(axis=0)

    def touch_pair(self, names: tuple[str, str], role: str | None = None) -> tuple[Array, Array]:
        """Both fingertip touches of a diametric pair (each step's problem recorded), in
        ``role``'s frame (default: the steps' own)."""
        found: list[Array] = []
        errors: list[StepError] = []
        for name in names:
            try:
                found.append(self.fingertip_touch(name, role))
            except StepError as exc:
                self.fail(exc)
                errors.append(exc)
        if errors:
            raise errors[0]
        return found[0], found[1]

    def fingertip_touch(self, name: str, role: str | None = None) -> Array:
        spec = step(name)
        marker = spec.toucher
        assert marker is not None
        return self.touch(name, role or spec.frame_role, lambda c: c.marker_world(marker))

    def hold(self, name: str) -> Capture:
        capture = self.capture(name)
        if len(capture) < step(name).min_frames:
            raise StepError(name, f"{len(capture)} samples; it needs at least "
                                  f"{step(name).min_frames} held still")
        return capture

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
            result = _Hand(plane.origin, volar)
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
                tip = marker - radius * _unit(marker - b)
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
                        marker - radius * _unit(marker - wrist_p)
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
            self.hinges[f"{joint}_{s}"] = _Hinge(circle.center, n if side > 0 else -n,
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
        left = _unit(hips["l"] - hips["r"])
        up = root[:3, :3].T @ UP
        up = _unit(up - (up @ left) * left)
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

    # ------------------------------------------------------------------------- all

    def run(self) -> None:
        self.attempt(["palm_l", "palm_r"], self.hands_from_palms_together)
        for s in SIDES:
            self.hand(s)
        for s in SIDES:
            self.foot(s)
        for s in SIDES:
            self.hinge(s, "arm")
            self.hinge(s, "leg")
            self.anchor(s, "arm")
            self.anchor(s, "leg")
        self.head()
        self.stand()
        for s in SIDES:
            self.toe(s)
        self.pelvis()
        self.torso()
        self.gloves()


# ------------------------------------------------------------------------------ assembly


class _Assembler:
    """Builds the rest skeleton (standing straight), the surface elements and the mounts."""

    def __init__(self, cal: _Calibrator, topology: Topology) -> None:
        self.cal = cal
        self.topology = topology
        self.world = self._world_joints()

    def _measured_world(self) -> dict[str, Array]:
        """World positions while standing of every measured joint (from its first tracker)."""
        out: dict[str, Array] = {}
        for (role, joint), p in self.cal.joints.items():
            pose = self.cal.standing.get(role)
            if pose is not None and joint not in out:
                out[joint] = transforms.transform_points(pose, p)
        for s in SIDES:
            # Both trackers see the hip: the thigh's is the one reconstruction leans on.
            pose = self.cal.standing.get(f"thigh_{s}")
            p = self.cal.joints.get((f"thigh_{s}", f"hip_{s}"))
            if pose is not None and p is not None:
                out[f"hip_{s}"] = transforms.transform_points(pose, p)
        return out

    def _world_joints(self) -> dict[str, Array]:
        measured = self._measured_world()
        if "skull_base" in measured and "spine_root" in measured:
            a, b = measured["spine_root"], measured["skull_base"]
            for k in range(1, self.topology.vertebrae):
                measured[vertebra_joint_name(k)] = a + k / self.topology.vertebrae * (b - a)
        if "skull_base" in measured and self.cal.skull is not None and "hmd" in self.cal.standing:
            centre, radius = self.cal.skull
            hmd = self.cal.standing["hmd"]
            top = transforms.transform_points(hmd, centre) + radius * UP
            measured.setdefault("head_top", top)
            self.cal.joints[("hmd", "head_top")] = transforms.transform_points(
                transforms.rigid_inverse(hmd), measured["head_top"])
        generic = generic_standing_joints(self.topology)
        names = [j for j in self.topology.joint_names if j in measured]
        if len(names) >= 3:
            scale, rotation, shift = _similarity(np.array([generic[j] for j in names]),
                                                 np.array([measured[j] for j in names]))
        else:
            scale, rotation, shift = 1.0, np.eye(3), np.zeros(3)
        world = {}
        for joint in self.topology.joint_names:
            if joint in measured:
                world[joint] = measured[joint]
            else:
                world[joint] = scale * rotation @ generic[joint] + shift
                self.cal.lack(joint, "not measured; placed from a generic body")
        return world

    def _left(self) -> Array:
        w = self.world
        for a, b in (("hip_l", "hip_r"), ("shoulder_l", "shoulder_r")):
            v = w[a] - w[b]
            v = v - (v @ UP) * UP
            if np.linalg.norm(v) > 1e-6:
                return _unit(v)
        return np.array([1.0, 0.0, 0.0])

    def x_hints(self) -> dict[str, Array]:
        left = self._left()
        forward = np.cross(left, UP)
        right = -left
        hints: dict[str, Array] = {}
        flex_world: dict[str, Array] = {}
        for name, hinge in self.cal.hinges.items():
            role = ("upperarm_" if name.startswith("elbow") else "thigh_") + name[-1]
            pose = self.cal.standing.get(role)
            if pose is not None:
                flex_world[name] = pose[:3, :3] @ hinge.axis
        for bone in self.topology.bones:
            s = bone.side
            if bone.kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM):
                hints[bone.name] = flex_world.get(f"elbow_{s}", right)
            elif bone.kind in (BoneKind.THIGH, BoneKind.SHIN):
                hints[bone.name] = flex_world.get(f"knee_{s}", left)
            elif bone.kind in (BoneKind.HAND, BoneKind.METACARPAL, BoneKind.PHALANX):
                hints[bone.name] = self._hand_hint(bone.name, s or "l", right)
            elif bone.kind == BoneKind.CLAVICLE:
                hints[bone.name] = forward
            else:
                hints[bone.name] = left
        return hints

    def _hand_hint(self, bone: str, s: str, fallback: Array) -> Array:
        palm = self.cal.hands.get(s)
        pose = self.cal.standing.get(f"hand_{s}")
        if palm is None or pose is None:
            return fallback
        b = self.topology.bone(bone)
        z = self.world[b.tail] - self.world[b.head]
        volar = pose[:3, :3] @ palm.volar
        if b.kind == BoneKind.PHALANX and b.finger == "thumb":
            # The thumb curls across the palm, toward the little finger.
            w = self.world
            across = (w[finger_joint_name("pinky", "tip", s)] - w[finger_joint_name("pinky",
                                                                                    "base", s)])
            across = _unit(across) - _unit(w[finger_joint_name("thumb", "tip", s)]
                                           - w[finger_joint_name("thumb", "base", s)])
            if np.linalg.norm(across) > 1e-9:
                volar = _unit(volar + _unit(across))
        # +X = Z x volar: a positive turn about it curls the finger toward the palm.
        x = np.cross(z, volar)
        return x if np.linalg.norm(x) > 1e-9 else fallback

    def skeleton(self) -> Skeleton:
        hints = self.x_hints()
        for bone in self.topology.bones:
            # A hint along the bone fixes no turn about it (a joint placed from the generic
            # body can line up with one): fall back to any direction across the bone.
            z = _unit(self.world[bone.tail] - self.world[bone.head])
            hint = hints[bone.name]
            if np.linalg.norm(np.cross(z, hint)) < 1e-3 * max(float(np.linalg.norm(hint)), 1e-12):
                across = np.cross(z, UP)
                hints[bone.name] = across if np.linalg.norm(across) > 1e-3 else np.cross(
                    z, np.array([1.0, 0.0, 0.0]))
        return Skeleton.from_joints(self.topology, self.world, hints)


def _capsules(cal: _Calibrator, topology: Topology) -> list[Capsule]:
    out: list[Capsule] = []
    for s in SIDES:
        for bone, head, tail in ((f"upperarm_{s}", f"shoulder_{s}", f"elbow_{s}"),
                                 (f"forearm_{s}", f"elbow_{s}", f"wrist_{s}"),
                                 (f"thigh_{s}", f"hip_{s}", f"knee_{s}"),
                                 (f"shin_{s}", f"knee_{s}", f"ankle_{s}")):
            rh, rt = cal.radii.get(head), cal.radii.get(tail)
            if rh is None or rt is None or rh <= 0 or rt <= 0:
                lacking = [j for j, r in ((head, rh), (tail, rt)) if r is None or r <= 0]
                cal.lack(bone, f"limb radius not measured at {lacking}")
                continue
            out.append(Capsule(bone, rh, rt))
        hand = cal.hands.get(s)
        if not topology.fingers:
            continue
        for f in FINGERS:
            for segment in ("01", "02", "03"):
                name = finger_bone_name(f, segment, s)
                if hand is None or not hand.radii.get(f, 0.0) > 0:
                    cal.lack(name, "finger radius not measured (step 'palms_together')")
                    continue
                out.append(Capsule(name, hand.radii[f], hand.radii[f]))
    return out


def _meshes(cal: _Calibrator, skeleton: Skeleton) -> tuple[list[CrudeMesh], list[Sphere]]:
    meshes: list[CrudeMesh] = []
    spheres: list[Sphere] = []
    standing = cal.standing
    topo = skeleton.topology

    def world_points(points: Mapping[str, Array], role: str) -> dict[str, Array] | None:
        pose = standing.get(role)
        if pose is None:
            return None
        return {p: transforms.transform_points(pose, v) for p, v in points.items()}

    for s in SIDES:
        layout = MESH_LAYOUTS[f"palm_{s}"]
        hand = cal.hands.get(s)
        pts = world_points(cal.palm_points[s], f"hand_{s}")
        if hand is not None and pts is not None and all(p in pts for p in layout.point_names):
            volar = standing[f"hand_{s}"][:3, :3] @ hand.volar
            inside = np.mean(list(pts.values()), axis=0) - 0.02 * volar
            meshes.append(crude_mesh_from_world(skeleton, layout.name, pts, (f"hand_{s}",),
                                                inside))
        else:
            cal.lack(layout.name, "palm points not all measured")
        layout = MESH_LAYOUTS[f"sole_{s}"]
        pts = world_points(cal.sole_points[s], f"foot_{s}")
        if pts is not None and all(p in pts for p in layout.point_names):
            inside = np.mean(list(pts.values()), axis=0) + 0.03 * UP
            meshes.append(crude_mesh_from_world(skeleton, layout.name, pts, (f"foot_{s}",),
                                                inside))
        else:
            cal.lack(layout.name, "sole points not all measured")
    head_pose = standing.get("hmd")
    jaw = world_points(cal.jaw_points, "hmd")
    layout = MESH_LAYOUTS["jaw"]
    if jaw is not None and all(p in jaw for p in layout.point_names):
        inside = (transforms.transform_points(head_pose, cal.skull[0])
                  if cal.skull is not None and head_pose is not None
                  else np.mean(list(jaw.values()), axis=0) + 0.05 * np.cross(UP, [1.0, 0, 0]))
        meshes.append(crude_mesh_from_world(skeleton, "jaw", jaw, ("head",), inside))
    else:
        cal.lack("jaw", "jaw points not all measured")
    if cal.skull is not None and head_pose is not None:
        centre, radius = cal.skull
        frame = skeleton.frame("head")
        world_centre = transforms.transform_points(head_pose, centre)
        spheres.append(Sphere("skull", "head", transforms.transform_points(
            transforms.rigid_inverse(frame), world_centre), radius))
    else:
        cal.lack("skull", "the skull touches or the headset pose while standing are missing")
    torso = world_points(cal.torso_root, "root")
    layout = MESH_LAYOUTS["torso"]
    if torso is not None and all(p in torso for p in TORSO_MEASURED):
        torso = dict(torso)
        if not all(p in torso for p in BELLY_CENTRE):
            centre = belly_centre_from_corners(np.array([torso[c] for c in BELLY_CORNERS]))
            for p, v in zip(BELLY_CENTRE, centre, strict=True):
                if p not in torso:
                    torso[p] = v
                    # Interpolated, as when the optional step is not taken: not missing.
                    cal.missing.pop(f"torso.{p}", None)
        joints = skeleton.joint_positions()
        inside = np.array([[*joints["spine_root"][:2], v[2]] for v in
                           (np.mean([torso[p] for p in t], axis=0)
                            for t in np.array(layout.point_names)[np.array(layout.triangles)])])
        # Inside each triangle: the spine's line at the triangle's height, pulled forward to
        # the torso's middle so back triangles still face backward.
        mid_y = np.mean([v[1] for v in torso.values()])
        inside[:, 1] = mid_y
        meshes.append(crude_mesh_from_world(skeleton, "torso", torso, topo.spine_bone_names,
                                            inside))
    else:
        cal.lack("torso", "torso points not all measured (or no standing pose)")
    return meshes, spheres


def _mounts(cal: _Calibrator, skeleton: Skeleton) -> list[TrackerMount]:
    mounts = []
    world = skeleton.joint_positions()
    for role, pose in cal.standing.items():
        bone = TRACKER_BONES.get(role)
        if bone is None:
            continue
        inverse = transforms.rigid_inverse(pose)
        bone_in_tracker = inverse @ skeleton.frame(bone)
        joints = {}
        for j in MOUNT_JOINTS[role]:
            if (role, j) in cal.joints:
                joints[j] = cal.joints[(role, j)]
            elif role.startswith(("forearm_", "shin_")) and j not in cal.missing:
                # No step measures from the optional forearm and shin trackers: their joints
                # are the ones the other trackers measured, seen from them while standing.
                joints[j] = transforms.transform_points(inverse, world[j])
        mounts.append(TrackerMount(role, bone, bone_in_tracker, joints))
    return mounts


def calibrate_user(captures: LoadedCaptures, name: str = "performer",
                   topology: Topology = USER_TOPOLOGY) -> UserCalibration:
    """Compute a UserProfile from stored captures; never raises for a bad step (see
    :class:`UserCalibration`)."""
    cal = _Calibrator(captures)
    cal.run()
    if not cal.standing:
        # Without a standing pose no rest skeleton can be placed in the world: use the first
        # frame where every tracker is seen, from any capture, and say so.
        for capture in captures.captures.values():
            if len(capture) == 0:
                continue
            frames = {r: capture.world_from_tracker(r)[0] for r in capture.roles}
            if all(np.all(np.isfinite(f)) for f in frames.values()):
                cal.standing = frames
                break
    assembler = _Assembler(cal, topology)
    skeleton = assembler.skeleton()
    capsules = _capsules(cal, topology)
    meshes, spheres = _meshes(cal, skeleton)
    mounts = _mounts(cal, skeleton)
    if cal.sacrum_height is None:
        cal.lack("sacrum_height", "needs both hips and the standing pose")
    for spec in CALIBRATION_STEPS:
        if spec.name not in cal.status:
            cal.status[spec.name] = (f"step '{spec.name}': not used"
                                     if spec.name in captures else
                                     _not_captured(spec))
    body = BodyModel(skeleton, tuple(capsules), tuple(spheres), tuple(meshes),
                     tuple(MissingPart(k, v) for k, v in sorted(cal.missing.items())))
    ok = sum(1 for v in cal.status.values() if v == "ok")
    metadata: dict[str, Any] = {"calibration": "self-touch (Appendix B)", "steps_ok": ok,
                                "steps_total": len(cal.status)}
    profile = UserProfile(body=body, trackers=tuple(mounts),
                          sacrum_height=cal.sacrum_height or float(skeleton.frame("pelvis")[2, 3]),
                          curls=tuple(cal.curls), name=name, metadata=metadata)
    order = {s.name: i for i, s in enumerate(CALIBRATION_STEPS)}
    steps = dict(sorted(cal.status.items(), key=lambda kv: (order.get(kv[0], len(order)),
                                                             kv[0])))
    return UserCalibration(profile, steps)


def _not_captured(spec: CalibrationStep) -> str:
    if spec.optional:
        return "ok"  # an optional step left out is interpolated, not missing
    return f"step '{spec.name}': was not captured; capture it: {spec.instruction}"


def calibrate_session(session_dir: str | os.PathLike[str],
                      name: str = "performer") -> UserCalibration:
    """Calibrate from the captures stored in ``SESSION/calibration/``."""
    return calibrate_user(load_session_captures(session_dir), name)


# --------------------------------------------------------------------------- comparison


@dataclass(frozen=True)
class ProfileErrors:
    """Errors (millimetres) of a calibrated profile against the true one: per joint (the
    largest over the tracker mounts that store it) and per surface element radius."""

    joints: Mapping[str, float]
    radii: Mapping[str, float]


def compare_profiles(calibrated: UserProfile, truth: UserProfile) -> ProfileErrors:
    """Joint positions compared in each tracker's frame; capsule radii at both ends (the larger
    error), the skull sphere's radius."""
    joints: dict[str, float] = {}
    for mount in truth.trackers:
        mine = calibrated.tracker(mount.role)
        if mine is None:
            continue
        for joint, p in mount.joints.items():
            q = mine.joints.get(joint)
            if q is None:
                continue
            error = 1000.0 * float(np.linalg.norm(np.asarray(q) - np.asarray(p)))
            joints[joint] = max(joints.get(joint, 0.0), error)
    radii: dict[str, float] = {}
    mine_caps = {c.name: c for c in calibrated.body.capsules}
    for c in truth.body.capsules:
        m = mine_caps.get(c.name)
        if m is not None:
            radii[c.name] = 1000.0 * max(abs(m.radius_head - c.radius_head),
                                         abs(m.radius_tail - c.radius_tail))
    mine_spheres = {s.name: s for s in calibrated.body.spheres}
    for s in truth.body.spheres:
        if s.name in mine_spheres:
            radii[s.name] = 1000.0 * abs(mine_spheres[s.name].radius - s.radius)
    order = {j: i for i, j in enumerate(truth.body.topology.joint_names)}
    return ProfileErrors(dict(sorted(joints.items(), key=lambda kv: order.get(kv[0], 0))), radii)


def report_json(calibration: UserCalibration,
                errors: ProfileErrors | None = None) -> dict[str, Any]:
    """The command line's JSON report: ``{"joints": {JOINT: MM}, "radii": {ELEMENT: MM},
    "steps": {STEP: "ok" | MESSAGE}}`` (joints and radii empty without a true profile)."""
    return {"joints": {k: round(v, 3) for k, v in (errors.joints if errors else {}).items()},
            "radii": {k: round(v, 3) for k, v in (errors.radii if errors else {}).items()},
            "steps": dict(calibration.steps)}


def report_text(calibration: UserCalibration, errors: ProfileErrors | None = None) -> str:
    """The command line's readable report: the steps, what is missing, and the errors against
    the true profile when given."""
    lines = calibration.summary_lines()
    if errors is not None:
        lines.append("")
        lines.append("joint errors (mm):")
        lines += [f"  {k:24s} {v:8.2f}" for k, v in errors.joints.items()]
        lines.append("radius errors (mm):")
        lines += [f"  {k:24s} {v:8.2f}" for k, v in errors.radii.items()]
    return "\n".join(lines)
