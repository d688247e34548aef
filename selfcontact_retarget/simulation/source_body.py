"""The body of a mocap clip's performer: the parametric body fitted to the clip's skeleton, or
a skinned character's own calibration (:func:`own_body_profile`).

A clip gives bone lengths and widths, not a skin. :func:`fit_source_body` measures the
skeleton (the median over the clip's frames, so a skeleton whose joints also translate is read
as it mostly is): the legs (hip to knee to ankle), the arms (shoulder to elbow to wrist), the
trunk (mid-hips to the head joint, which every convention places at the skull base), the
shoulder and hip widths and, when the clip has fingers, the hand (wrist to the middle finger's
base). Height follows from legs and trunk by the parametric body's own proportions; limb
radii, fingers, head, chest and belly come from it by the anthropometric ratios of that height
(``bodies.PerformerParameters``).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from ..core.formats.clip import ClipError, SkeletonClip
from ..core.formats.frame import TRACKER_BONES
from ..core.formats.joint_names import Part
from ..core.formats.profiles import AvatarProfile, UserProfile
from .bodies import HAND_LENGTH, Performer, PerformerParameters, performer_body
from .wearables import skeleton_mounts

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

# The parametric body's proportions at a height H (``bodies._build``): each leg segment is
# 0.245 H, the upper arm 0.186 H and the forearm 0.150 H; the shoulders are 0.37 H / 1.75 apart
# and the hips 0.176 H / 1.75; skull base to head top 0.185 H / 1.75 and the ankle 0.075 H /
# 1.75 above the floor, so hips to skull base is H (1 - 0.26 / 1.75) less the legs.
LEG_PER_HEIGHT = 0.49
ARM_PER_HEIGHT = 0.336
SHOULDERS_PER_SCALE = 0.37
HIPS_PER_SCALE = 0.176
LEGS_AND_TRUNK_PER_HEIGHT = 1.0 - 0.26 / 1.75

RATIO_RANGE = (0.6, 1.6)
"""The factors (limb lengths, widths, hand) a fitted body may take relative to an average body
of its height; a measure outside is clamped with a warning (a joint placed oddly by the rig)."""


@dataclass(frozen=True)
class SourceBodyFit:
    """The fitted body and what was measured on the clip (metres): ``legs`` and ``arms``
    (sum of both segments, mean of the sides), ``trunk``, ``shoulders`` and ``hips`` widths,
    ``hand`` (None without fingers)."""

    performer: Performer
    legs: float
    arms: float
    trunk: float
    shoulders: float
    hips: float
    hand: float | None

    def as_json(self) -> dict[str, float | str | None]:
        p = self.performer.parameters
        return {"body": "parametric body fitted to the clip's skeleton",
                "height_m": p.height, "legs_m": self.legs, "arms_m": self.arms,
                "trunk_m": self.trunk, "shoulders_m": self.shoulders, "hips_m": self.hips,
                "hand_m": self.hand}


def fit_source_body(clip: SkeletonClip, joints: Mapping[Part, int],
                    name: str = "clip") -> SourceBodyFit:
    """The parametric body of ``clip``'s skeleton (``joints`` its mapped parts);
    :class:`ClipError` when the skeleton measures outside what a human body can be."""
    pos = clip.positions

    def length(a: Part, b: Part) -> float:
        return float(np.median(np.linalg.norm(pos[:, joints[b]] - pos[:, joints[a]], axis=-1)))

    def side_mean(chain: tuple[str, ...]) -> float:
        return float(np.mean([sum(length((s, u), (s, v)) for u, v in pairwise(chain))
                              for s in ("l", "r")]))

    legs = side_mean(("thigh", "shin", "foot"))
    arms = side_mean(("upperarm", "forearm", "hand"))
    hips_mid = 0.5 * (pos[:, joints[("l", "thigh")]] + pos[:, joints[("r", "thigh")]])
    trunk = float(np.median(np.linalg.norm(pos[:, joints[(None, "head")]] - hips_mid, axis=-1)))
    shoulders = length(("l", "upperarm"), ("r", "upperarm"))
    hips = length(("l", "thigh"), ("r", "thigh"))
    height = (legs + trunk) / LEGS_AND_TRUNK_PER_HEIGHT
    if not 0.9 <= height <= 2.4:
        raise ClipError(f"{clip.source}: the skeleton measures {height:.3g} m tall (legs "
                        f"{legs:.3g} m, trunk {trunk:.3g} m, read in '{clip.units}'); expected "
                        "0.9 to 2.4 m: give its units")
    s = height / 1.75
    hand = None
    if all((side, "middle1") in joints for side in ("l", "r")):
        hand = float(np.mean([length((side, "hand"), (side, "middle1")) for side in "lr"]))

    def ratio(what: str, value: float) -> float:
        lo, hi = RATIO_RANGE
        if not lo <= value <= hi:
            log.warning("%s: the %s measure %.3g times an average body's of its height; "
                        "taken as %.3g", clip.source, what, value, min(hi, max(lo, value)))
        return float(min(hi, max(lo, value)))

    shoulder_ratio = ratio("shoulders", shoulders / (SHOULDERS_PER_SCALE * s))
    params = PerformerParameters(
        name=name, height=float(height),
        leg_ratio=ratio("legs", legs / (LEG_PER_HEIGHT * height)),
        arm_ratio=ratio("arms", arms / (ARM_PER_HEIGHT * height)),
        shoulder_ratio=shoulder_ratio,
        hip_ratio=ratio("hips", hips / (HIPS_PER_SCALE * s) / shoulder_ratio),
        hand_ratio=1.0 if hand is None else ratio("hand", hand / (HAND_LENGTH * s)))
    log.info("%s: fitted a %.2f m body (legs %.3f, arms %.3f, trunk %.3f, shoulders %.3f, "
             "hips %.3f m)", clip.source, height, legs, arms, trunk, shoulders, hips)
    return SourceBodyFit(performer_body(params), legs, arms, trunk, shoulders, hips, hand)


def own_body_profile(character: AvatarProfile) -> UserProfile:
    """A skinned clip character's own body as the source profile: its calibration as an avatar
    (skeleton, surface elements and all). A clip has no trackers; the profile's mounts sit at
    their bones' own frames, so the rig it builds is complete."""
    mounts = skeleton_mounts(character.body.skeleton, {role: np.eye(4)
                                                       for role in TRACKER_BONES})
    return UserProfile(character.body, mounts, character.sacrum_height, (),
                       name=character.name,
                       metadata={"source": "the clip character's own calibration",
                                 "armature": character.rig.armature})
