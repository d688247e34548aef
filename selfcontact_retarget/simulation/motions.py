"""What the performer does: every Appendix B calibration gesture, scripted self-contacts with a
hold of about a second, and free motion without contact.

Everything is built as :class:`Clip` s: local rotations ``(F, B, 3, 3)`` and root positions
``(F, 3)`` of the true skeleton at a fixed rate, with, for self-contacts, the frames of each hold.
Touches are solved per frame (the body sways a few millimetres while holding still, and the
toucher follows the skin it is on), so a toucher is on its target at every frame of a hold and
at a known stand-off along the surface normal during its approach and release.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from .bodies import Performer
from .kinematics import (
    PoseBuilder,
    Rig,
    hand_rotation_aligning,
    rotation_x,
    rotvec_matrix,
    smoothstep,
)
from .touch import (
    BonePoint,
    MeshTarget,
    Target,
    Toucher,
    place_toucher,
)

Array = NDArray[np.float64]

RATE = 90.0
"""Frames per second of every generated clip."""

UP = np.array([0.0, 0.0, 1.0])
FORWARD = np.array([0.0, -1.0, 0.0])

CURL_OPEN = np.zeros(5)
CURL_RELAXED = np.array([0.25, 0.3, 0.35, 0.4, 0.45])
CURL_POINT = np.array([0.9, 0.0, 1.5, 1.5, 1.5])
"""Index straight, the other fingers in the fist: the pointing hand that touches."""
CURL_FIST = np.array([0.8, 1.5, 1.5, 1.5, 1.5])
CURL_CLASP = np.array([0.5, 1.1, 1.1, 1.1, 1.1])
CURL_THUMB = np.array([0.0, 1.5, 1.5, 1.5, 1.5])


@dataclass(frozen=True)
class ContactSpec:
    """One scripted self-contact: ``toucher`` held on ``target`` over frames
    ``hold_start..hold_end`` (inclusive) of its clip; ``toucher_radius`` is how far the
    touching skin is from the toucher point (0 for markers and the palm, the elbow's radius for
    an elbow joint)."""

    name: str
    toucher: str
    target: Target
    hold_start: int
    hold_end: int
    toucher_radius: float = 0.0


@dataclass(frozen=True, eq=False)
class Clip:
    """F frames of the performer: ``local`` (F, B, 3, 3), ``root`` (F, 3); ``contacts`` with
    frame indices into this clip."""

    name: str
    local: Array
    root: Array
    contacts: tuple[ContactSpec, ...] = field(default=())

    def __len__(self) -> int:
        return len(self.root)


# ---------------------------------------------------------------------------------- helpers


def side_sign(side: str) -> float:
    """+1 for the left side (world +X), -1 for the right."""
    return 1.0 if side == "l" else -1.0


def sway(frames: int, amplitude: float = 0.003, phase: float = 0.0) -> Array:
    """A slow standing sway of the root (F, 3): a few millimetres at 0.2 to 0.4 Hz."""
    t = np.arange(frames) / RATE
    return amplitude * np.stack([np.sin(2 * np.pi * 0.31 * t + phase),
                                 0.7 * np.sin(2 * np.pi * 0.23 * t + 1.3 * phase + 0.4),
                                 0.2 * np.sin(2 * np.pi * 0.41 * t + phase + 1.0)], axis=-1)


class Stage:
    """Builds the poses of one performer; holds the rig and a few reference points."""

    def __init__(self, performer: Performer) -> None:
        self.performer = performer
        self.body = performer.body
        self.rig = Rig(performer.skeleton)
        self.scale = performer.parameters.height / 1.75
        self.rest_root = performer.skeleton.rest_frames[0, :3, 3].copy()
        joints = performer.skeleton.joint_positions()
        self.rest_joints = joints
        self.posture_memo: dict[tuple[str, str], tuple[float, float, float, float]] = {}
        """The posture that last let a calibration touch reach, per kind of step and hand."""

    def builder(self, frames: int) -> PoseBuilder:
        return PoseBuilder(self.rig, frames)

    def stand(self, b: PoseBuilder, drift: Array | None = None, bend: float | Array = 0.0,
              drop: float | Array = 0.0, pelvis_pitch: float | Array = 0.0,
              twist: float | Array = 0.0, neck: Array | None = None,
              feet: bool = True) -> None:
        """Trunk and legs: the root ``drop`` metres down and moved by ``drift`` (F, 3), the
        pelvis pitched forward, the spine bent forward by ``bend`` and twisted to the left by
        ``twist`` radians, feet planted."""
        f = b.count
        drift = np.zeros((f, 3)) if drift is None else drift
        # Crouching moves the hips back over the heels, as it does to keep balance.
        lower = np.asarray(drop, dtype=np.float64)[..., None]
        root = self.rest_root + drift - lower * UP - 0.45 * lower * FORWARD
        pitch = np.broadcast_to(np.asarray(pelvis_pitch, dtype=np.float64), (f,))
        bend_v = np.broadcast_to(np.asarray(bend, dtype=np.float64), (f,))
        twist_v = np.broadcast_to(np.asarray(twist, dtype=np.float64), (f,))
        spine = np.stack([bend_v, np.zeros(f), twist_v], axis=-1)
        b.set_trunk(root=root, pelvis=rotation_x(pitch), spine=spine,
                    neck=np.zeros((f, 3)) if neck is None else neck)
        if feet:
            # Not strict: a sway of a millimetre on straight legs may lift a heel by as much.
            b.plant_feet(strict=False)

    def arms_down(self, b: PoseBuilder, sides: Sequence[str] = ("l", "r"),
                  forward: float = 0.0) -> None:
        """Arms hanging, elbows a little bent; ``forward`` lifts the hands toward the front."""
        frames = b.frames()
        for side in sides:
            shoulder = frames[:, self.rig.index(f"upperarm_{side}"), :3, 3]
            s = self.scale
            wrist = shoulder + np.array([side_sign(side) * 0.09, -0.10 - forward,
                                         -0.52 + forward]) * s
            hand = hand_rotation_aligning([0.0, 0.0, 1.0], tf.normalized(
                np.array([side_sign(side) * 0.1, -0.25 - forward, -1.0 + forward])),
                [0.0, -1.0, 0.0], np.array([-side_sign(side), -0.3, 0.0]))
            b.arm_ik(side, wrist, hand, np.array([side_sign(side) * 0.6, 1.0, -0.3]), frames)

    def present_hand(self, b: PoseBuilder, side: str, palm_up: bool,
                     height: float = 1.0) -> None:
        """Hold hand ``side`` in front of the belly, fingers forward, palm down or up."""
        s = self.scale
        frames = b.frames()
        pelvis = frames[:, 0, :3, 3]
        wrist = pelvis + np.array([side_sign(side) * 0.10, -0.30, (height - 0.93) + 0.05]) * s
        fingers = tf.normalized(np.array([-side_sign(side) * 0.35, -1.0, 0.05]))
        back = -UP if palm_up else UP
        hand = hand_rotation_aligning([0.0, 1.0, 0.0], np.broadcast_to(back, (b.count, 3)),
                                      [0.0, 0.0, 1.0], np.broadcast_to(fingers, (b.count, 3)))
        b.arm_ik(side, wrist, hand, np.array([side_sign(side) * 1.0, 0.5, -0.6]), frames)

    def hand_direction(self, b: PoseBuilder, side: str, target: Target) -> Array:
        """A comfortable direction for hand ``side``'s fingers when it reaches ``target``:
        onward from the shoulder toward it."""
        frames = b.frames()
        shoulder = frames[:, self.rig.index(f"upperarm_{side}"), :3, 3]
        q, _ = target.world(self.body, frames)
        return tf.normalized(q - shoulder + np.array([0.0, 0.0, -0.05]))

    def touch(self, b: PoseBuilder, toucher: Toucher, target: Target,
              standoff: Array | float = 0.0, direction: Array | None = None,
              pole: Array | None = None, curl: Array | None = None,
              strict: bool = True) -> None:
        b.set_fingers(toucher.side, CURL_POINT if curl is None else curl)
        if direction is None:
            direction = self.hand_direction(b, toucher.side, target)
        if pole is None:
            pole = np.array([side_sign(toucher.side) * 0.8, 0.4, -1.0])
        place_toucher(b, self.body, toucher, target, np.broadcast_to(direction, (b.count, 3)),
                      np.broadcast_to(pole, (b.count, 3)), standoff, strict)

    def finish(self, b: PoseBuilder, name: str,
               contacts: tuple[ContactSpec, ...] = ()) -> Clip:
        return Clip(name, b.local.copy(), b.root.copy(), contacts)

    # ------------------------------------------------------------------------- body points

    def joint_side(self, bone: str, direction_local: Sequence[float], radius: float,
                   at_tail: bool, label: str, element: str = "") -> BonePoint:
        i = self.rig.index(bone)
        base = np.array([0.0, 0.0, self.performer.skeleton.lengths[i] if at_tail else 0.0])
        d = np.asarray(direction_local, dtype=np.float64)
        return BonePoint(bone, tuple(base + radius * d), tuple(d), element, label)

    def local_point(self, bone: str, world_rest: Array) -> Array:
        frame = self.performer.skeleton.frame(bone)
        return frame[:3, :3].T @ (np.asarray(world_rest) - frame[:3, 3])


# ------------------------------------------------------------------------- postures

def palms_together(stage: Stage, b: PoseBuilder, standoff: Array | float, curl: Array,
                    twist: float) -> None:
    """Left palm facing right in front of the chest, right palm on it (``twist`` radians
    turned about the palm normal: 0 for palms pressed, about 1.3 for clasped hands)."""
    s = stage.scale
    frames = b.frames()
    pelvis = frames[:, 0, :3, 3]
    centre = pelvis + np.array([0.0, -0.30, 0.25]) * s
    fingers = np.broadcast_to(tf.normalized(np.array([0.0, -0.6, 1.0])), (b.count, 3))
    left = hand_rotation_aligning([0.0, -1.0, 0.0],
                                  np.broadcast_to([-1.0, 0.0, 0.0], (b.count, 3)),
                                  [0.0, 0.0, 1.0], fingers)
    palm = stage.body.mesh("palm_l").point("centre").position
    off = 0.5 * np.asarray(standoff, dtype=np.float64)
    wrist = centre + off[..., None] * np.array([1.0, 0.0, 0.0]) - tf.rotate_vectors(left, palm)
    b.arm_ik("l", wrist, left, np.array([1.0, 0.3, -1.0]), frames)
    b.set_fingers("l", curl)
    turned = tf.rotate_vectors(rotvec_matrix(np.array([-twist, 0.0, 0.0])), fingers)
    target = MeshTarget("palm_l", ("centre",), (1.0,), "palm_l")
    stage.touch(b, Toucher("r"), target, standoff=standoff,
                direction=turned, pole=np.array([-1.0, 0.3, -1.0]), curl=curl)

def plant(stage: Stage, b: PoseBuilder, side: str) -> None:
    frames = b.frames()
    rest = stage.performer.skeleton.rest_frames
    i = stage.rig.index(f"foot_{side}")
    forward = frames[:, 0, :3, :3] @ FORWARD
    b.leg_ik(side, rest[i, :3, 3], rest[i, :3, :3], forward + np.array([0.0, -0.5, 0.0]), frames,
             strict=False)

def hands_relaxed(b: PoseBuilder, sides: Sequence[str] = ("l", "r")) -> None:
    for side in sides:
        b.set_fingers(side, CURL_RELAXED)


# ---------------------------------------------------------------------------- free motion


def _free_reach(stage: Stage, t: Array) -> PoseBuilder:
    f = len(t)
    s = stage.scale
    b = stage.builder(f)
    u = smoothstep(np.clip(t / 1.2, 0, 1)) - smoothstep(np.clip((t - 1.8) / 1.2, 0, 1))
    stage.stand(b, sway(f), bend=0.25 * u, pelvis_pitch=0.1 * u)
    stage.arms_down(b)
    frames = b.frames()
    shoulder = frames[:, stage.rig.index("upperarm_r"), :3, 3]
    rest = shoulder + np.array([-0.09, -0.10, -0.52]) * s
    far = shoulder + np.array([0.05, -0.55, 0.15]) * s
    wrist = rest + u[:, None] * (far - rest)
    hand = hand_rotation_aligning([0.0, 0.0, 1.0], tf.normalized(wrist - shoulder),
                                  [0.0, -1.0, 0.0], np.broadcast_to([0.0, 0.0, -1.0], (f, 3)))
    b.arm_ik("r", wrist, hand, np.array([-1.0, 0.5, -1.0]), frames, strict=False)
    b.set_fingers("r", CURL_RELAXED * (1 - u[:, None]))
    b.set_fingers("l", CURL_RELAXED)
    return b


def _free_squat(stage: Stage, t: Array) -> PoseBuilder:
    f = len(t)
    b = stage.builder(f)
    u = 0.5 * (1 - np.cos(2 * np.pi * t / 2.5))
    stage.stand(b, sway(f), bend=0.35 * u, drop=0.30 * stage.scale * u, pelvis_pitch=0.3 * u)
    stage.arms_down(b, forward=0.35)
    hands_relaxed(b)
    return b


def _free_walk(stage: Stage, t: Array) -> PoseBuilder:
    f = len(t)
    b = stage.builder(f)
    phase = 2 * np.pi * t / 1.1
    lift_l = np.maximum(np.sin(phase), 0.0)
    lift_r = np.maximum(-np.sin(phase), 0.0)
    drift = sway(f) + np.stack([0.015 * np.sin(phase), np.zeros(f),
                                0.01 * np.abs(np.sin(phase))], axis=-1) * stage.scale
    stage.stand(b, drift, feet=False)
    for side, lift in (("l", lift_l), ("r", lift_r)):
        b.set_local(f"thigh_{side}", rotation_x(-0.9 * lift))
        b.set_local(f"shin_{side}", rotation_x(1.3 * lift))
    # The supporting foot stays on the floor: plant whichever foot is down.
    frames = b.frames()
    rest = stage.performer.skeleton.rest_frames
    for side, lift in (("l", lift_l), ("r", lift_r)):
        down = lift < 1e-9
        if np.any(down):
            i = stage.rig.index(f"foot_{side}")
            sub = PoseBuilder.from_arrays(stage.rig, b.local[down], b.root[down])
            sub.leg_ik(side, rest[i, :3, 3], rest[i, :3, :3],
                       frames[down, 0, :3, :3] @ FORWARD + [0.0, -0.5, 0.0], strict=False)
            b.local[down] = sub.local
    for side, swing in (("l", -np.sin(phase)), ("r", np.sin(phase))):
        bone = f"upperarm_{side}"
        b.set_local(bone, rotation_x(0.35 * swing))
        b.set_local(f"forearm_{side}", rotation_x(np.full(f, 0.4)))
    hands_relaxed(b)
    return b


def _free_wave(stage: Stage, t: Array) -> PoseBuilder:
    f = len(t)
    s = stage.scale
    b = stage.builder(f)
    stage.stand(b, sway(f))
    stage.arms_down(b, ("l",))
    frames = b.frames()
    shoulder = frames[:, stage.rig.index("upperarm_r"), :3, 3]
    up = smoothstep(np.clip(t / 0.8, 0, 1)) - smoothstep(np.clip((t - 2.6) / 0.6, 0, 1))
    wave = np.sin(2 * np.pi * t / 0.7) * up
    rest = shoulder + np.array([-0.09, -0.10, -0.52]) * s
    raised = shoulder + np.array([-0.30, -0.12, 0.12]) * s
    wrist = rest + up[:, None] * (raised - rest) + (0.08 * s * wave)[:, None] * \
        np.array([1.0, 0.0, 0.0])
    fingers = tf.normalized(np.stack([-0.2 + 0.5 * wave, np.full(f, -0.1), 0.2 + 0.8 * up],
                                     axis=-1))
    hand = hand_rotation_aligning([0.0, 0.0, 1.0], fingers, [0.0, -1.0, 0.0],
                                  np.broadcast_to(FORWARD, (f, 3)))
    b.arm_ik("r", wrist, hand, np.array([-1.0, 0.3, -1.0]), frames, strict=False)
    b.set_fingers("r", CURL_RELAXED * (1 - up[:, None]))
    b.set_fingers("l", CURL_RELAXED)
    return b


FREE_SCRIPTS: tuple[tuple[str, Callable[[Stage, Array], PoseBuilder], float], ...] = (
    ("reach", _free_reach, 3.2), ("squat", _free_squat, 5.0), ("walk_in_place", _free_walk, 4.4),
    ("wave", _free_wave, 3.4),
)
"""Free motion without scripted contact: name, builder, seconds."""


def free_clip(stage: Stage, name: str, build: Callable[[Stage, Array], PoseBuilder],
              seconds: float) -> Clip:
    t = np.arange(round(seconds * RATE)) / RATE
    return stage.finish(build(stage, t), name)


def neutral_clip(stage: Stage, frames: int, phase: float = 0.0) -> Clip:
    """Standing at ease, arms hanging, hands relaxed."""
    b = stage.builder(frames)
    stage.stand(b, sway(frames, phase=phase))
    stage.arms_down(b)
    hands_relaxed(b)
    return stage.finish(b, "neutral")


# ---------------------------------------------------------------------------- sequencing


def transition(a: Clip, b: Clip, frames: int) -> Clip:
    """Frames easing from the last frame of ``a`` to the first of ``b`` (exclusive of both):
    quaternion slerp per bone, eased in and out."""
    u = smoothstep(np.arange(1, frames + 1) / (frames + 1))
    qa = tf.quat_wxyz_from_matrix(a.local[-1])
    qb = tf.quat_wxyz_from_matrix(b.local[0])
    dot = np.sum(qa * qb, axis=-1, keepdims=True)
    qb = np.where(dot < 0, -qb, qb)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))[None]  # (1, B, 1)
    sin = np.sin(theta)
    uu = u[:, None, None]
    small = sin < 1e-9
    wa = np.where(small, 1 - uu, np.sin((1 - uu) * theta) / np.where(small, 1.0, sin))
    wb = np.where(small, uu, np.sin(uu * theta) / np.where(small, 1.0, sin))
    q = wa * qa[None] + wb * qb[None]
    local = tf.matrix_from_quat_wxyz(q)
    root = a.root[-1] + u[:, None] * (b.root[0] - a.root[-1])
    return Clip("transition", local, root)


def sequence(clips: Sequence[Clip], gap_frames: int = 36) -> Clip:
    """Clips joined by eased transitions of ``gap_frames``; contact frames re-indexed."""
    parts: list[Clip] = []
    contacts: list[ContactSpec] = []
    offset = 0
    for k, clip in enumerate(clips):
        if k:
            bridge = transition(parts[-1], clip, gap_frames)
            parts.append(bridge)
            offset += len(bridge)
        for c in clip.contacts:
            contacts.append(ContactSpec(c.name, c.toucher, c.target, c.hold_start + offset,
                                        c.hold_end + offset, c.toucher_radius))
        parts.append(clip)
        offset += len(clip)
    return Clip("+".join(c.name for c in clips),
                np.concatenate([p.local for p in parts]), np.concatenate([p.root for p in parts]),
                tuple(contacts))


