"""The targets of the egocentric coordinates: the table of target points on the bones
(:data:`TARGETS`, each with the limb it belongs to), the limb a bone is part of, and a target
table as arrays for one body, placed at a pose by the kernels (:class:`TargetArrays`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..kernels import egocentric as kernels
from ..kernels.arrays import contiguous
from ..model.body_model import BodyModel
from ..model.humanoid import FINGERS, SIDES, BoneKind, Topology, finger_bone_name
from ..model.pose import BodyPose

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class TargetSpec:
    """One retargeted point: on ``bone``, at ``along`` bone lengths along its +Z and ``across``
    bone lengths along its +X, in that bone's frame. ``limb`` names the limb it belongs to
    ("arm_l", "leg_r", ...): the target ignores every element on that limb."""

    name: str
    bone: str
    along: float
    across: float
    limb: str


def _targets() -> tuple[TargetSpec, ...]:
    out: list[TargetSpec] = []
    for s in SIDES:
        # Three points of the hand's rigid frame (seed Figure 18): the wrist, the end of the
        # hand bone, and a point across the hand, so that its orientation is retargeted too.
        out += [TargetSpec(f"wrist_{s}", f"hand_{s}", 0.0, 0.0, f"arm_{s}"),
                TargetSpec(f"hand_end_{s}", f"hand_{s}", 1.0, 0.0, f"arm_{s}"),
                TargetSpec(f"hand_side_{s}", f"hand_{s}", 0.5, 0.5, f"arm_{s}")]
    for s in SIDES:
        out += [TargetSpec(f"ankle_{s}", f"foot_{s}", 0.0, 0.0, f"leg_{s}"),
                TargetSpec(f"toe_{s}", f"foot_{s}", 1.0, 0.0, f"leg_{s}"),
                TargetSpec(f"foot_side_{s}", f"foot_{s}", 0.5, 0.35, f"leg_{s}")]
    for s in SIDES:
        out += [TargetSpec(f"{f}_tip_{s}", finger_bone_name(f, "03", s), 1.0, 0.0, f"arm_{s}")
                for f in FINGERS]
    for s in SIDES:
        out.append(TargetSpec(f"elbow_{s}", f"forearm_{s}", 0.0, 0.0, f"arm_{s}"))
        out.append(TargetSpec(f"knee_{s}", f"shin_{s}", 0.0, 0.0, f"leg_{s}"))
    return tuple(out)


TARGETS: tuple[TargetSpec, ...] = _targets()
"""Every retargeted point (DESIGN section 5): three per hand, three per foot, the ten
fingertips, both elbows and both knees."""

_ARM_KINDS = frozenset({BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.HAND,
                        BoneKind.METACARPAL, BoneKind.PHALANX})
_LEG_KINDS = frozenset({BoneKind.THIGH, BoneKind.SHIN, BoneKind.FOOT})


def limb_of_bone(topology: Topology, bone: str) -> str | None:
    """The limb ("arm_l", "leg_r") a bone belongs to, None for the trunk and head.

    The exclusion rule: a target does not see the elements whose bone is on its own limb (a
    wrist target ignores its own arm, palm and fingers; a fingertip its own hand; a foot target
    its own leg and sole), so that only other body parts pull it. The floor is seen by all."""
    b = topology.bone(bone)
    if b.kind in _ARM_KINDS:
        return f"arm_{b.side}"
    if b.kind in _LEG_KINDS:
        return f"leg_{b.side}"
    return None


def available_targets(body: BodyModel) -> tuple[TargetSpec, ...]:
    """The targets a body can carry (fingertips only with fingers)."""
    index = body.topology.bone_index
    return tuple(t for t in TARGETS if t.bone in index)


@dataclass(frozen=True, eq=False)
class TargetArrays:
    """A target table as arrays for one body: ``bones`` (P,) bone indices, ``offsets`` (P, 2)
    (along, across) in bone lengths."""

    bones: IntArray
    offsets: Array

    @cached_property
    def last_bone(self) -> int:
        """The highest bone index the targets read (-1 for none): a pose for the compiled
        path needs more bones than this (the kernel does not check its indices)."""
        return int(self.bones.max(initial=-1))

    @classmethod
    def build(cls, topology: Topology, targets: Sequence[TargetSpec]) -> TargetArrays:
        return cls(np.array([topology.bone_index[t.bone] for t in targets], dtype=np.int64),
                   np.array([[t.along, t.across] for t in targets], dtype=np.float64)
                   .reshape(-1, 2))

    def positions(self, pose: BodyPose) -> Array:
        """World target positions (..., P, 3) at ``pose``."""
        frames = pose.frames
        if frames.ndim < 3 or frames.shape[-2:] != (4, 4) or frames.shape[-3] <= self.last_bone:
            raise ValueError(f"expected bone frames (..., B, 4, 4) with B > {self.last_bone}, "
                             f"got an array of shape {frames.shape}")
        lengths = pose.lengths
        if lengths.shape != frames.shape[:-2]:
            lengths = np.broadcast_to(lengths, frames.shape[:-2])
        out = np.empty((*frames.shape[:-3], self.bones.size, 3))
        # one call, along one frame axis, not a dozen numpy operations
        kernels.target_positions(contiguous(frames.reshape(-1, *frames.shape[-3:])),
                                 contiguous(lengths.reshape(-1, lengths.shape[-1])),
                                 self.bones, self.offsets, out.reshape(-1, self.bones.size, 3))
        return out
