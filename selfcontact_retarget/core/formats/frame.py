"""TrackerFrame: what every device source yields and every consumer reads.

One frame is one instant of the whole tracking setup: rigid poses by role (hmd, root, upperarm_l,
...), optical marker points by name (fingertips), glove curl and splay values by channel
("index_l", ...), and the names of the buttons held down. Poses are world frames (Blender axes:
Z up, metres); sources convert their own axes before building a frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import ORTHONORMAL_TOLERANCE
from ..geometry import transforms
from ..model.humanoid import FINGERS, SIDES

Array = NDArray[np.float64]

TRACKER_ROLES: tuple[str, ...] = (
    "hmd", "root", "upperarm_l", "upperarm_r", "thigh_l", "thigh_r",
    "hand_l", "hand_r", "foot_l", "foot_r", "forearm_l", "forearm_r", "shin_l", "shin_r",
)
"""Every rigid-body role a tracking setup may fill. The first ten are the standard full-body
set; forearm and shin trackers are optional extras that give the elbow and knee a second
estimate (Appendix D)."""

STANDARD_ROLES: tuple[str, ...] = TRACKER_ROLES[:10]
"""The full-body set every setup is expected to have: HMD, back, upper arms, thighs, hands,
feet."""

TRACKER_BONES: Mapping[str, str] = MappingProxyType({
    "hmd": "head", "root": "pelvis",
    **{f"{part}_{side}": f"{part}_{side}" for side in SIDES
       for part in ("upperarm", "thigh", "hand", "foot", "forearm", "shin")},
})
"""The canonical bone each tracker role rides on."""

MOUNT_JOINTS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "hmd": ("skull_base", "head_top"),
    "root": ("pelvis", "spine_root", "hip_l", "hip_r"),
    **{f"upperarm_{s}": (f"shoulder_{s}", f"elbow_{s}") for s in SIDES},
    **{f"forearm_{s}": (f"elbow_{s}", f"wrist_{s}") for s in SIDES},
    **{f"hand_{s}": (f"wrist_{s}", f"hand_end_{s}",
                     *(f"{finger}_{j}_{s}" for finger in FINGERS
                       for j in ("base", "j1", "j2", "tip"))) for s in SIDES},
    **{f"thigh_{s}": (f"hip_{s}", f"knee_{s}") for s in SIDES},
    **{f"shin_{s}": (f"knee_{s}", f"ankle_{s}") for s in SIDES},
    **{f"foot_{s}": (f"ankle_{s}", f"toe_{s}") for s in SIDES},
})
"""The joints whose positions a calibrated profile stores in each tracker's frame
(``TrackerMount.joints``): what reconstruction needs to place the skeleton from that tracker.
Finger joints are stored with the fingers extended, as measured from the palms-together pose."""

FINGER_CHANNELS: tuple[str, ...] = tuple(f"{finger}_{side}" for side in SIDES for finger in FINGERS)
"""Glove channel names: one curl (and optionally one splay) value per finger, ``index_l``."""

FINGERTIP_MARKERS: tuple[str, ...] = tuple(f"{finger}_tip_{side}" for side in SIDES
                                           for finger in FINGERS)
"""Optical marker names for fingertips, matching the fingertip joint names."""


@dataclass(frozen=True, eq=False)
class RigidPose:
    """A tracked rigid body: ``matrix`` (4, 4) world-from-tracker, and whether it is valid now.

    An invalid pose keeps the last matrix the source had (or the identity) so consumers can hold
    it; only ``valid`` says whether it is current."""

    matrix: Array
    valid: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "matrix", np.asarray(self.matrix, dtype=np.float64))
        if self.matrix.shape != (4, 4):
            raise ValueError(f"a rigid pose is a (4, 4) matrix, got {self.matrix.shape}")

    @property
    def position(self) -> Array:
        return self.matrix[:3, 3]

    @property
    def rotation(self) -> Array:
        return self.matrix[:3, :3]

    @staticmethod
    def from_position_quat_wxyz(position: ArrayLike, quat_wxyz: ArrayLike,
                                valid: bool = True) -> RigidPose:
        return RigidPose(transforms.rigid_from_position_quat_wxyz(position, quat_wxyz), valid)


@dataclass(frozen=True, eq=False)
class MarkerPoint:
    """An optical marker: world ``position`` (3,) and whether it is seen now."""

    position: Array
    valid: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=np.float64))
        if self.position.shape != (3,):
            raise ValueError(f"a marker position is (3,), got {self.position.shape}")


def _frozen(mapping: Mapping | None) -> Mapping:
    return MappingProxyType(dict(mapping or {}))


@dataclass(frozen=True, eq=False)
class TrackerFrame:
    """One instant of tracking data. ``time`` in seconds (monotonic within a stream)."""

    time: float
    poses: Mapping[str, RigidPose] = field(default_factory=dict)
    markers: Mapping[str, MarkerPoint] = field(default_factory=dict)
    curls: Mapping[str, float] = field(default_factory=dict)
    splays: Mapping[str, float] = field(default_factory=dict)
    buttons: frozenset[str] = frozenset()
    stale: bool = False
    """True when the source has had no new data for a while (device unplugged, sender gone):
    the frame repeats the last one received, its poses and markers marked invalid."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", float(self.time))
        object.__setattr__(self, "stale", bool(self.stale))
        object.__setattr__(self, "poses", _frozen(self.poses))
        object.__setattr__(self, "markers", _frozen(self.markers))
        object.__setattr__(self, "curls", _frozen({k: float(v) for k, v in self.curls.items()}))
        object.__setattr__(self, "splays", _frozen({k: float(v) for k, v in self.splays.items()}))
        object.__setattr__(self, "buttons", frozenset(self.buttons))

    def valid_pose(self, role: str) -> Array | None:
        """The (4, 4) world pose of ``role`` if present and valid now, else None."""
        pose = self.poses.get(role)
        return pose.matrix if pose is not None and pose.valid else None


def pose_problem(matrix: ArrayLike) -> str | None:
    """Why ``matrix`` is not an acceptable tracker pose (NaN, infinite, not a proper rigid
    transform), or None when it is."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        return f"expected a (4, 4) matrix, got shape {m.shape}"
    if not np.all(np.isfinite(m)):
        return "contains NaN or infinite values"
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        return f"bottom row must be [0, 0, 0, 1], got {m[3].tolist()}"
    if not transforms.is_rotation(m[:3, :3], 1e3 * ORTHONORMAL_TOLERANCE):
        return "rotation part is not orthonormal with determinant +1"
    return None
