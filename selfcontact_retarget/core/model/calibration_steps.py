"""The catalogue of user-calibration steps (Appendix B): what the performer does in each, what it
measures and in which tracker's frame the result is stored.

Every step is captured raw first (a take file ``<step>.take`` with ``metadata["step"] = name``,
holding every tracker pose, fingertip marker and glove curl during the capture); the profile is
computed from the stored captures later, so the order below only has to be comfortable for the
performer: both hands first (all the touches on one hand's back, then the palm, so the hand is not
flipped over and over), then the feet, the limbs, the head and the trunk, and the glove holds last.

What a touch measures: the toucher is held on the target's skin point. For a fingertip toucher
(``index_tip_r``) its marker reports the very end of the fingertip, which rests on that skin point;
for a palm toucher (``palm_r``) the palm's centre rests on it. Diametric pairs (wrist top/bottom,
elbow, knee and ankle sides, shoulder and hip front/back, skull base left/right) lie on opposite
sides of their joint: their mean is the joint and half their distance the limb radius there.

Kinds: ``touch`` (a toucher still on one point), ``motion`` (a joint moved through a range, for a
circle or sphere fit; ``min_spread_deg`` is the angular range the fit needs) and ``hold`` (a
posture held still: standing straight, open hand, fist).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from .body_model import BELLY_CENTRE, JAW, TORSO, palm_layout, sole_layout
from .humanoid import FINGERS, SIDES, other_side

STEP_KINDS: tuple[str, ...] = ("touch", "motion", "hold")

TOUCH_FRAMES = 45
"""Frames of a still touch (half a second at 90 Hz): enough to average the tracker noise."""

HOLD_FRAMES = 90
FLEX_FRAMES = 150
"""Frames of an elbow or knee flexion: the 150-frame window of Appendix B."""

SWING_FRAMES = 180

PALM_POINTS: tuple[str, ...] = palm_layout("l").point_names
SOLE_POINTS: tuple[str, ...] = sole_layout("l").point_names
JAW_POINTS: tuple[str, ...] = JAW.point_names
SKULL_POINTS: tuple[str, ...] = ("top", "left", "right", "back")
TORSO_MEASURED: tuple[str, ...] = tuple(p for p in TORSO.point_names if p not in BELLY_CENTRE)
"""The ten torso points every calibration measures; the four belly-centre points are optional
(interpolated from the belly corners when absent)."""
TORSO_OPTIONAL: tuple[str, ...] = BELLY_CENTRE


@dataclass(frozen=True)
class CalibrationStep:
    """One calibration gesture.

    ``name`` is the capture's file stem; ``kind`` one of :data:`STEP_KINDS`; ``side`` "l", "r" or
    None; ``target`` what it measures: a joint (``wrist_l``), a crude-mesh point
    (``palm_l.centre``, ``torso.sternum``, ``jaw.chin``, ``sole_r.toe``) or an element
    (``skull``, ``palm_l``); ``toucher`` the marker or body part that touches (``index_tip_r``,
    ``palm_r``), None for motions and holds; ``frame_role`` the tracker whose frame the result is
    stored in; ``instruction`` what to tell the performer; ``min_frames`` the fewest frames a
    usable capture has; ``min_spread_deg`` the angular range a motion must cover (0 otherwise);
    ``optional`` whether a profile can be computed without it."""

    name: str
    kind: str
    side: str | None
    target: str
    toucher: str | None
    frame_role: str
    instruction: str
    min_frames: int
    min_spread_deg: float = 0.0
    optional: bool = False

    def __post_init__(self) -> None:
        if self.kind not in STEP_KINDS:
            raise ValueError(f"calibration step '{self.name}': kind must be one of "
                             f"{list(STEP_KINDS)}, got '{self.kind}'")
        if self.side not in (None, *SIDES):
            raise ValueError(f"calibration step '{self.name}': side must be 'l', 'r' or None, "
                             f"got {self.side!r}")
        if (self.toucher is None) != (self.kind != "touch"):
            raise ValueError(f"calibration step '{self.name}': a touch needs a toucher and "
                             f"only a touch has one (kind '{self.kind}', toucher "
                             f"{self.toucher!r})")
        if self.min_frames < 1:
            raise ValueError(f"calibration step '{self.name}': min_frames must be >= 1, got "
                             f"{self.min_frames}")

    @property
    def target_mesh_point(self) -> tuple[str, str] | None:
        """(mesh name, point name) when the target is a crude-mesh point, else None."""
        if "." not in self.target:
            return None
        mesh, point = self.target.split(".", 1)
        return mesh, point


_SIDE_WORD = {"l": "left", "r": "right"}


def _hand_steps(side: str) -> Iterator[CalibrationStep]:
    o, word, other = other_side(side), _SIDE_WORD[side], _SIDE_WORD[other_side(side)]
    toucher = f"index_tip_{o}"
    hand = f"hand_{side}"
    # The back of the hand first (wrist top, every knuckle), then turn it over once.
    yield CalibrationStep(f"wrist_top_{side}", "touch", side, f"wrist_{side}", toucher, hand,
                          f"Put your {other} index fingertip on top of your {word} wrist, in "
                          "the middle, and hold still.", TOUCH_FRAMES)
    for finger in FINGERS:
        yield CalibrationStep(f"finger_base_{finger}_{side}", "touch", side,
                              f"{finger}_base_{side}", toucher, hand,
                              f"Put your {other} index fingertip on the knuckle at the base of "
                              f"your {word} {finger}, and hold still.", TOUCH_FRAMES)
    yield CalibrationStep(f"wrist_bottom_{side}", "touch", side, f"wrist_{side}", toucher, hand,
                          f"Turn your {word} palm up and put your {other} index fingertip under "
                          f"the middle of your {word} wrist, and hold still.", TOUCH_FRAMES)
    for point in PALM_POINTS:
        yield CalibrationStep(f"palm_{point}_{side}", "touch", side, f"palm_{side}.{point}",
                              toucher, hand,
                              f"Put your {other} index fingertip on the {point.replace('_', ' ')}"
                              f" of your {word} palm, and hold still.", TOUCH_FRAMES)


def _foot_steps(side: str) -> Iterator[CalibrationStep]:
    o, word, other = other_side(side), _SIDE_WORD[side], _SIDE_WORD[other_side(side)]
    toucher = f"index_tip_{o}"
    foot = f"foot_{side}"
    for point in SOLE_POINTS:
        yield CalibrationStep(f"sole_{point}_{side}", "touch", side, f"sole_{side}.{point}",
                              toucher, foot,
                              f"Keep your {word} foot flat on the floor and put your {other} "
                              f"index fingertip on the floor at the {point.replace('_', ' ')} "
                              "edge of that foot.", TOUCH_FRAMES)
    for where in ("inner", "outer"):
        yield CalibrationStep(f"ankle_{where}_{side}", "touch", side, f"ankle_{side}", toucher,
                              foot, f"Put your {other} index fingertip on the {where} ankle bone "
                              f"of your {word} foot.", TOUCH_FRAMES)


def _limb_steps(side: str) -> Iterator[CalibrationStep]:
    o, word, other = other_side(side), _SIDE_WORD[side], _SIDE_WORD[other_side(side)]
    toucher = f"index_tip_{o}"
    yield CalibrationStep(f"elbow_flex_{side}", "motion", side, f"elbow_{side}", None,
                          f"hand_{side}",
                          f"Keep your {word} upper arm still and bend and straighten your {word} "
                          "elbow slowly, several times, as far as it goes.", FLEX_FRAMES, 60.0)
    for where in ("inner", "outer"):
        yield CalibrationStep(f"elbow_{where}_{side}", "touch", side, f"elbow_{side}", toucher,
                              f"upperarm_{side}",
                              f"Put your {other} index fingertip on the {where} side of your "
                              f"{word} elbow.", TOUCH_FRAMES)
    yield CalibrationStep(f"knee_flex_{side}", "motion", side, f"knee_{side}", None,
                          f"foot_{side}",
                          f"Stand on your {other} leg, keep your {word} thigh still and bend and "
                          f"straighten your {word} knee slowly, several times.", FLEX_FRAMES,
                          60.0)
    for where in ("inner", "outer"):
        yield CalibrationStep(f"knee_{where}_{side}", "touch", side, f"knee_{side}", toucher,
                              f"thigh_{side}",
                              f"Put your {other} index fingertip on the {where} side of your "
                              f"{word} knee.", TOUCH_FRAMES)
    yield CalibrationStep(f"shoulder_swing_{side}", "motion", side, f"shoulder_{side}", None,
                          f"upperarm_{side}",
                          f"Swing your {word} arm around in every direction, never above the "
                          "shoulder, keeping the shoulder blade still.", SWING_FRAMES, 40.0)
    for where in ("front", "back"):
        yield CalibrationStep(f"shoulder_{where}_{side}", "touch", side, f"shoulder_{side}",
                              toucher, f"upperarm_{side}",
                              f"Put your {other} index fingertip on the {where} of your {word} "
                              "shoulder joint.", TOUCH_FRAMES)
    yield CalibrationStep(f"hip_swing_{side}", "motion", side, f"hip_{side}", None,
                          f"thigh_{side}",
                          f"Stand on your {other} leg and swing your {word} leg in every "
                          "direction, keeping it below the horizontal.", SWING_FRAMES, 40.0)
    for where in ("front", "back"):
        yield CalibrationStep(f"hip_{where}_{side}", "touch", side, f"hip_{side}", toucher,
                              f"thigh_{side}",
                              f"Put your {other} index fingertip on the {where} of your {word} "
                              "hip joint.", TOUCH_FRAMES)


def _jaw_toucher(point: str) -> str:
    return "index_tip_l" if point.endswith("_l") else "index_tip_r"


def _head_steps() -> Iterator[CalibrationStep]:
    for point in JAW_POINTS:
        yield CalibrationStep(f"jaw_{point}", "touch", None, f"jaw.{point}", _jaw_toucher(point),
                              "hmd", f"Put an index fingertip on your {_readable(point)}.",
                              TOUCH_FRAMES)
    for point in SKULL_POINTS:
        toucher = "index_tip_l" if point == "left" else "index_tip_r"
        yield CalibrationStep(f"skull_{point}", "touch", None, "skull", toucher, "hmd",
                              f"Put an index fingertip on the {point} of your skull, behind the "
                              "headset.", TOUCH_FRAMES)
    for side in SIDES:
        yield CalibrationStep(f"skull_base_{side}", "touch", side, "skull_base",
                              f"index_tip_{side}", "hmd",
                              f"Put your {_SIDE_WORD[side]} index fingertip just behind your "
                              f"{_SIDE_WORD[side]} jaw, under the ear, where the neck meets the "
                              "skull.", TOUCH_FRAMES)


def _readable(point: str) -> str:
    words = {"ear_l": "left ear", "ear_r": "right ear", "jaw_l": "left jaw", "jaw_r": "right jaw",
             "upper_lip": "upper lip", "chin": "chin"}
    return words.get(point, point.replace("_", " "))


def _torso_toucher(point: str) -> str:
    # The opposite palm for the upper points of one side (it reaches across comfortably), the
    # same side's palm for the lower belly corners (the other would have to reach round a big
    # belly); the right palm for the middle.
    if point.startswith("belly_lower_"):
        return f"palm_{point[-1]}"
    return "palm_l" if point.endswith("_r") else "palm_r"


def _trunk_steps() -> Iterator[CalibrationStep]:
    yield CalibrationStep("stand_straight", "hold", None, "pelvis", None, "root",
                          "Stand straight, feet flat and hip-width apart, arms hanging, looking "
                          "ahead.", HOLD_FRAMES)
    for point in (*TORSO_MEASURED, *TORSO_OPTIONAL):
        yield CalibrationStep(f"torso_{point}", "touch", None, f"torso.{point}",
                              _torso_toucher(point), "root",
                              f"Put the middle of your palm flat on your "
                              f"{point.replace('_', ' ')}, and hold still.", TOUCH_FRAMES,
                              optional=point in TORSO_OPTIONAL)


def _glove_steps() -> Iterator[CalibrationStep]:
    yield CalibrationStep("glove_open", "hold", None, "hands", None, "hand_r",
                          "Open both hands flat, fingers straight, and hold.", HOLD_FRAMES)
    yield CalibrationStep("glove_fist", "hold", None, "hands", None, "hand_r",
                          "Close both hands into fists and hold.", HOLD_FRAMES)


def _all_steps() -> Iterator[CalibrationStep]:
    yield CalibrationStep("palms_together", "touch", None, "palm_l", "palm_r", "hand_l",
                          "Press your palms together in front of your chest, fingers straight "
                          "and touching, and hold.", HOLD_FRAMES)
    for side in SIDES:
        yield from _hand_steps(side)
    for side in SIDES:
        yield from _foot_steps(side)
    for side in SIDES:
        yield from _limb_steps(side)
    yield from _head_steps()
    yield from _trunk_steps()
    yield from _glove_steps()


CALIBRATION_STEPS: tuple[CalibrationStep, ...] = tuple(_all_steps())
"""Every calibration step, in the order a performer does them."""

STEPS_BY_NAME: Mapping[str, CalibrationStep] = MappingProxyType(
    {s.name: s for s in CALIBRATION_STEPS})


def step(name: str) -> CalibrationStep:
    """The calibration step called ``name``; a KeyError listing a few valid names otherwise."""
    try:
        return STEPS_BY_NAME[name]
    except KeyError:
        close = [n for n in STEPS_BY_NAME if n.split("_")[0] == name.split("_")[0]][:6]
        hint = f" (similar: {close})" if close else ""
        raise KeyError(f"'{name}' is not a calibration step{hint}; there are "
                       f"{len(STEPS_BY_NAME)} steps, see CALIBRATION_STEPS") from None


def required_steps() -> tuple[CalibrationStep, ...]:
    """The steps a complete calibration must capture (every step not marked optional)."""
    return tuple(s for s in CALIBRATION_STEPS if not s.optional)
