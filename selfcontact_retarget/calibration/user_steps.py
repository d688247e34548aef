"""The user calibration's shared ground: the step bookkeeping every body part's steps use
(captures, usable samples, touches, failures recorded per step), its result type and the
small fits they share. The steps themselves are in ``user_hands``, ``user_limbs`` and
``user_trunk``; ``user`` runs them and assembles the profile."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core.formats.profiles import CurlCalibration, UserProfile
from ..core.model.body_model import (
    MissingPart,
)
from ..core.model.calibration_steps import (
    CalibrationStep,
    step,
)
from ..core.model.humanoid import (
    FINGERS,
    SIDES,
    USER_TOPOLOGY,
    Topology,
    finger_joint_name,
    vertebra_joint_name,
)
from .captures import Capture, CaptureError, LoadedCaptures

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


def unit(v: Array) -> Array:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("cannot take the direction of a zero-length vector")
    return v / n


def similarity(source: Array, target: Array) -> tuple[float, Array, Array]:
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
    u = unit(direction)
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
class HandMeasure:
    origin: Array  # a point of the palm plane, hand frame
    volar: Array  # unit normal of the palm plane, pointing out of the palm
    radii: dict[str, float] = field(default_factory=dict)
    tips: dict[str, Array] = field(default_factory=dict)


@dataclass
class HingeMeasure:
    centre: Array  # on the flex axis, in the anchored tracker's frame
    axis: Array  # the flex axis (+X), anchored tracker's frame
    from_wrist: bool  # traced by the calibrated wrist/ankle (centre on the joint) or the tracker


class CalibratorBase:
    """Computes every step from the captures; failures are recorded, never raised."""

    def __init__(self, captures: LoadedCaptures) -> None:
        self.caps = captures
        self.status: dict[str, str] = {}
        # (role, joint) -> position (3,) in that tracker's frame
        self.joints: dict[tuple[str, str], Array] = {}
        self.missing: dict[str, str] = {}
        self.radii: dict[str, float] = {}  # "wrist_l", "elbow_l", ... limb radius at joints
        self.hands: dict[str, HandMeasure] = {}
        self.hinges: dict[str, HingeMeasure] = {}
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
