"""What the performer wears: trackers on the standard roles, optical fingertip markers and flex
sensor gloves, each with its error model.

- Trackers ride their bones (``core.frame.TRACKER_BONES``) at a mounting offset and orientation
  drawn per session: ``tracker = bone_frame @ tracker_in_bone``. Their readings add white
  position noise (``position_sigma``) and rotation noise, a slow soft-tissue wobble that grows
  with how fast the limb moves, and dropouts (the pose holds its last value, flagged invalid).
- Fingertip markers sit at the very end of each fingertip, with white noise and occlusions.
- Flex sensors read a curl per finger, 0..1023, through a slightly non-linear response
  (``CurlSensor``), with noise and rounding; splay optional.

``NoiseSettings.none()`` gives exact data: trackers exactly at their mounts, markers exactly at
the fingertips, curls exactly on the response curve.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import (
    FINGER_CHANNELS,
    FINGERTIP_MARKERS,
    MOUNT_JOINTS,
    STANDARD_ROLES,
    TRACKER_BONES,
)
from ..core.formats.profiles import CurlCalibration, TrackerMount
from ..core.geometry import transforms as tf
from ..core.model.body_model import Skeleton
from ..core.model.humanoid import FINGERS
from .bodies import Performer
from .kinematics import mean_flexion, rotvec_matrix
from .motions import CURL_FIST
from .touch import fingertip_marker

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NoiseSettings:
    """Every error of the simulated devices. Distances in metres, angles in degrees, rates in
    events per second, durations in seconds."""

    position_sigma: float = 0.001
    rotation_sigma_deg: float = 0.1
    wobble: float = 0.002
    """Soft-tissue wobble amplitude at rest (slow, about 1-3 Hz)."""
    wobble_per_speed: float = 0.004
    """Extra wobble amplitude per m/s of the tracker's speed."""
    wobble_max: float = 0.008
    dropout_rate: float = 0.05
    dropout_duration: float = 0.15
    marker_sigma: float = 0.0005
    occlusion_rate: float = 0.1
    occlusion_duration: float = 0.2
    curl_sigma: float = 3.0
    """Flex-sensor noise in sensor counts."""
    curl_rounding: bool = True

    @staticmethod
    def none() -> NoiseSettings:
        """Exact data: no noise, no wobble, no dropouts or occlusions, exact curls. (How the
        trackers sit on the body is not noise: it is drawn per session either way.)"""
        return NoiseSettings(position_sigma=0.0, rotation_sigma_deg=0.0, wobble=0.0,
                             wobble_per_speed=0.0, wobble_max=0.0, dropout_rate=0.0,
                             dropout_duration=0.0, marker_sigma=0.0, occlusion_rate=0.0,
                             occlusion_duration=0.0, curl_sigma=0.0, curl_rounding=False)

    @staticmethod
    def named(name: str) -> NoiseSettings:
        if name == "realistic":
            return NoiseSettings()
        if name == "none":
            return NoiseSettings.none()
        raise ValueError(f"unknown noise setting '{name}'; expected 'realistic' or 'none'")


@dataclass(frozen=True)
class CurlSensor:
    """A flex sensor: the reading for a curl fraction x in [0, 1] (0 open, 1 the fist) is
    ``open + (fist - open) * (x + bend * x * (1 - x))``, a slight bow away from linear."""

    open_value: float = 140.0
    fist_value: float = 890.0
    bend: float = 0.18
    fist_flexion: float = 1.5
    """Mean joint flexion (radians) of the finger in a full fist: the curl fraction is the
    finger's mean flexion over its three joints divided by this."""

    def reading(self, flexion: Array) -> Array:
        x = np.clip(np.asarray(flexion) / self.fist_flexion, 0.0, 1.0)
        return self.open_value + (self.fist_value - self.open_value) * (x + self.bend * x *
                                                                         (1 - x))


SPLAY_CENTRE = 512.0
SPLAY_PER_RADIAN = 600.0


@dataclass(frozen=True)
class Wearables:
    """The devices of one session: each role's mount ``tracker_in_bone`` (4, 4), the curl
    sensors per channel, and which devices are worn."""

    mounts: Mapping[str, Array]
    sensors: Mapping[str, CurlSensor]
    roles: tuple[str, ...] = STANDARD_ROLES
    markers: bool = True
    curls: bool = True
    splay: bool = False


# Nominal place of each tracker on its bone: (fraction along the bone, outward direction in the
# rest world frame, height of the tracker's centre above the skin).
_PLACES = {
    "hmd": (0.55, (0.0, -1.0, 0.2), 0.04),
    "root": (0.3, (0.0, 1.0, 0.0), 0.03),
    "upperarm": (0.5, ("out", 0.0, 0.0), 0.02),
    "forearm": (0.6, (0.0, 1.0, 0.0), 0.02),
    "hand": (0.45, (0.0, 1.0, 0.0), 0.02),
    "thigh": (0.5, ("out", -0.3, 0.0), 0.02),
    "shin": (0.5, (0.0, -1.0, 0.0), 0.02),
    "foot": (0.35, (0.0, 0.0, 1.0), 0.02),
}


MOUNT_POSITION_SIGMA = 0.01
"""Metres: spread of a tracker's mounting position around its nominal place on the limb."""
MOUNT_ROTATION_DEG = 15.0
"""Degrees: spread of a tracker's mounting orientation."""


def draw_wearables(performer: Performer, rng: np.random.Generator,
                   roles: tuple[str, ...] = STANDARD_ROLES, markers: bool = True,
                   curls: bool = True, splay: bool = False,
                   mount_position_sigma: float = MOUNT_POSITION_SIGMA,
                   mount_rotation_deg: float = MOUNT_ROTATION_DEG) -> Wearables:
    """Mount every tracker of ``roles`` at its nominal place with a random offset and
    orientation (this session's fitting), and pick each flex sensor's response."""
    sk = performer.skeleton
    mounts = {}
    for role in roles:
        bone = TRACKER_BONES[role]
        i = sk.topology.bone_index[bone]
        kind = role.rsplit("_", 1)[0] if "_" in role else role
        fraction, outward, height = _PLACES[kind]
        side = role[-1] if "_" in role else None
        out = np.array([(1.0 if side == "l" else -1.0) if v == "out" else v for v in outward],
                       dtype=np.float64)
        frame = sk.rest_frames[i]
        out_local = frame[:3, :3].T @ tf.normalized(out)
        axis = np.array([0.0, 0.0, 1.0])
        out_local = tf.normalized(out_local - np.dot(out_local, axis) * axis)
        radius = _skin_radius(performer, bone, fraction)
        position = axis * fraction * sk.lengths[i] + out_local * (radius + height)
        position = position + rng.normal(scale=mount_position_sigma, size=3) * \
            np.array([1.0, 1.0, 0.5])
        # The tracker's own axes: z out of the skin, x along the bone, then a random turn.
        rotation = tf.rotation_from_axes_zx(out_local, axis)
        turn = rotvec_matrix(rng.normal(scale=np.radians(mount_rotation_deg), size=3))
        mounts[role] = tf.rigid_from_rotation_translation(rotation @ turn, position)
    sensors = {}
    for channel in FINGER_CHANNELS:
        finger = channel.split("_")[0]
        fist = mean_flexion(finger, float(CURL_FIST[FINGERS.index(finger)]))
        sensors[channel] = CurlSensor(open_value=140.0 + rng.uniform(-30, 30),
                                      fist_value=890.0 + rng.uniform(-60, 60),
                                      bend=0.18 + rng.uniform(-0.05, 0.05), fist_flexion=fist)
    return Wearables(MappingProxyType(mounts), MappingProxyType(sensors), tuple(roles),
                     markers, curls, splay)


def _skin_radius(performer: Performer, bone: str, fraction: float) -> float:
    body = performer.body
    try:
        c = body.capsule(bone)
        return c.radius_head + fraction * (c.radius_tail - c.radius_head)
    except KeyError:
        pass
    if bone == "head":
        return body.sphere("skull").radius * 0.6
    if bone.startswith("hand"):
        return 0.015
    if bone.startswith("foot"):
        return 0.03
    return 0.06  # the pelvis: from the sacrum to the skin of the lower back


def tracker_mounts(performer: Performer, wearables: Wearables) -> tuple[TrackerMount, ...]:
    """The exact profile mounts: each role's ``bone_in_tracker`` and the joints of
    ``MOUNT_JOINTS`` in the tracker's frame (rest pose, fingers extended)."""
    return skeleton_mounts(performer.skeleton, {r: wearables.mounts[r] for r in wearables.roles})


def skeleton_mounts(sk: Skeleton, tracker_in_bone: Mapping[str, Array]
                    ) -> tuple[TrackerMount, ...]:
    """The profile mounts of trackers on ``sk``: each role's (4, 4) tracker frame in its
    bone's (``TRACKER_BONES``), and the joints of ``MOUNT_JOINTS`` in the tracker's frame in
    the skeleton's rest pose."""
    joints = sk.joint_positions()
    out = []
    for role, mount in tracker_in_bone.items():
        bone = TRACKER_BONES[role]
        bone_in_tracker = tf.rigid_inverse(mount)
        world_tracker = sk.frame(bone) @ mount
        inverse = tf.rigid_inverse(world_tracker)
        local = {j: tf.transform_points(inverse, joints[j]) for j in MOUNT_JOINTS[role]}
        out.append(TrackerMount(role, bone, bone_in_tracker, local))
    return tuple(out)


def curl_calibrations(wearables: Wearables) -> tuple[CurlCalibration, ...]:
    """The true open and fist readings of every flex sensor."""
    return tuple(CurlCalibration(channel, s.reading(np.array(0.0)).item(),
                                 s.reading(np.array(s.fist_flexion)).item(), s.fist_flexion)
                 for channel, s in wearables.sensors.items())


@dataclass(frozen=True, eq=False)
class DeviceStreams:
    """F frames of device readings: ``poses`` (F, R, 4, 4), ``pose_valid`` (F, R), ``markers``
    (F, M, 3), ``marker_valid`` (F, M), ``curls`` (F, C), ``splays`` (F, C) or (F, 0)."""

    roles: tuple[str, ...]
    marker_names: tuple[str, ...]
    curl_names: tuple[str, ...]
    splay_names: tuple[str, ...]
    poses: Array
    pose_valid: NDArray[np.bool_]
    markers: Array
    marker_valid: NDArray[np.bool_]
    curls: Array
    splays: Array


def exact_tracker_poses(performer: Performer, wearables: Wearables, frames: Array) -> Array:
    """Tracker world frames (F, R, 4, 4) exactly at their mounts on posed bone ``frames``
    (F, B, 4, 4)."""
    index = performer.topology.bone_index
    return np.stack([frames[:, index[TRACKER_BONES[role]]] @ wearables.mounts[role]
                     for role in wearables.roles], axis=1)


def finger_flexion(performer: Performer, local: Array) -> Array:
    """Mean flexion (F, 10) of each finger's three joints, channels in ``FINGER_CHANNELS``
    order, from local rotations (F, B, 3, 3) (the angle about each phalanx's +X)."""
    index = performer.topology.bone_index
    out = []
    for channel in FINGER_CHANNELS:
        finger, side = channel.split("_")
        angles = []
        for seg in ("01", "02", "03"):
            r = local[:, index[f"{finger}_{seg}_{side}"]]
            angles.append(np.arctan2(r[:, 2, 1], r[:, 2, 2]))
        out.append(np.mean(angles, axis=0))
    return np.stack(out, axis=-1)


def finger_splay(performer: Performer, local: Array) -> Array:
    index = performer.topology.bone_index
    out = []
    for channel in FINGER_CHANNELS:
        finger, side = channel.split("_")
        r = local[:, index[f"{finger}_01_{side}"]]
        out.append(np.arctan2(r[:, 0, 2], r[:, 0, 0]))
    return np.stack(out, axis=-1)


def read_devices(performer: Performer, wearables: Wearables, frames: Array, local: Array,
                 rate: float, noise: NoiseSettings, rng: np.random.Generator) -> DeviceStreams:
    """Device readings for posed bone ``frames`` (F, B, 4, 4) with local rotations
    (F, B, 3, 3), at ``rate`` Hz, with ``noise`` drawn from ``rng``."""
    f = frames.shape[0]
    poses = exact_tracker_poses(performer, wearables, frames)
    r = poses.shape[1]
    dt = 1.0 / rate
    # Wobble: smooth noise (a sum of slow sines with random phases) scaled by the speed.
    if noise.wobble > 0 or noise.wobble_per_speed > 0:
        velocity = np.gradient(poses[:, :, :3, 3], dt, axis=0) if f > 1 else np.zeros((f, r, 3))
        speed = np.linalg.norm(velocity, axis=-1)
        kernel = np.ones(min(f, 9)) / min(f, 9)
        speed = np.stack([np.convolve(speed[:, k], kernel, mode="same") for k in range(r)],
                         axis=1)
        amplitude = np.minimum(noise.wobble + noise.wobble_per_speed * speed, noise.wobble_max)
        t = np.arange(f) * dt
        freqs = rng.uniform(0.8, 3.0, size=(r, 3, 3))
        phases = rng.uniform(0, 2 * np.pi, size=(r, 3, 3))
        waves = np.sin(2 * np.pi * freqs[None] * t[:, None, None, None] + phases[None])
        wobble = waves.mean(axis=-1) * np.sqrt(2.0)  # (F, R, 3), unit-ish amplitude
        poses[:, :, :3, 3] += amplitude[..., None] * wobble
        tilt = rotvec_matrix(amplitude[..., None] * wobble[..., ::-1] * 3.0)  # ~0.5 deg/mm
        poses[:, :, :3, :3] = tilt @ poses[:, :, :3, :3]
    if noise.position_sigma > 0:
        poses[:, :, :3, 3] += rng.normal(scale=noise.position_sigma, size=(f, r, 3))
    if noise.rotation_sigma_deg > 0:
        jitter = rotvec_matrix(rng.normal(scale=np.radians(noise.rotation_sigma_deg),
                                          size=(f, r, 3)))
        poses[:, :, :3, :3] = jitter @ poses[:, :, :3, :3]
    pose_valid = _gaps(rng, f, r, noise.dropout_rate, noise.dropout_duration, rate)
    poses = _hold_invalid(poses, pose_valid)

    marker_names: tuple[str, ...] = ()
    markers = np.zeros((f, 0, 3))
    marker_valid = np.zeros((f, 0), dtype=bool)
    if wearables.markers:
        marker_names = FINGERTIP_MARKERS
        points = []
        for name in marker_names:
            finger, _, side = name.split("_")
            points.append(fingertip_marker(performer.body, frames, finger, side)[0])
        markers = np.stack(points, axis=1)
        if noise.marker_sigma > 0:
            markers = markers + rng.normal(scale=noise.marker_sigma, size=markers.shape)
        marker_valid = _gaps(rng, f, len(marker_names), noise.occlusion_rate,
                             noise.occlusion_duration, rate)
        markers = _hold_invalid(markers, marker_valid)

    curl_names: tuple[str, ...] = ()
    curls = np.zeros((f, 0))
    splay_names: tuple[str, ...] = ()
    splays = np.zeros((f, 0))
    if wearables.curls:
        curl_names = FINGER_CHANNELS
        flexion = finger_flexion(performer, local)
        curls = np.stack([wearables.sensors[c].reading(flexion[:, k])
                          for k, c in enumerate(curl_names)], axis=-1)
        if noise.curl_sigma > 0:
            curls = curls + rng.normal(scale=noise.curl_sigma, size=curls.shape)
        if noise.curl_rounding:
            curls = np.round(curls)
        curls = np.clip(curls, 0.0, 1023.0)
        if wearables.splay:
            splay_names = FINGER_CHANNELS
            splays = np.clip(SPLAY_CENTRE + SPLAY_PER_RADIAN * finger_splay(performer, local),
                             0.0, 1023.0)
            if noise.curl_rounding:
                splays = np.round(splays)
    return DeviceStreams(tuple(wearables.roles), marker_names, curl_names, splay_names, poses,
                         pose_valid, markers, marker_valid, curls, splays)


def _gaps(rng: np.random.Generator, frames: int, channels: int, rate: float,
          duration: float, frame_rate: float) -> NDArray[np.bool_]:
    """Valid flags (F, K): gaps start at ``rate`` per second and last about ``duration``."""
    valid = np.ones((frames, channels), dtype=bool)
    if rate <= 0 or duration <= 0:
        return valid
    starts = rng.random((frames, channels)) < rate / frame_rate
    lengths = np.maximum(1, rng.exponential(duration * frame_rate, size=(frames, channels))
                         .astype(np.int64))
    for i, k in zip(*np.nonzero(starts), strict=True):
        valid[i: i + lengths[i, k], k] = False
    return valid


def _hold_invalid(values: Array, valid: NDArray[np.bool_]) -> Array:
    """Where a channel is invalid, hold its last valid value (the first valid one before it
    has been seen), as a device driver does."""
    out = values.copy()
    k = valid.shape[1]
    for c in range(k):
        bad = np.flatnonzero(~valid[:, c])
        if bad.size == 0:
            continue
        good = np.flatnonzero(valid[:, c])
        if good.size == 0:
            continue
        source = np.searchsorted(good, bad, side="right") - 1
        source = np.where(source < 0, 0, source)
        out[bad, c] = values[good[source], c]
    return out


