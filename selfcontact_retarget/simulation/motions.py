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
from ..core.model.calibration_steps import CalibrationStep
from ..core.model.humanoid import finger_bone_name, other_side
from .bodies import Performer
from .kinematics import (
    PoseBuilder,
    Rig,
    UnreachableError,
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
    capsule_point,
    place_toucher,
    sphere_point,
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


def _sx(side: str) -> float:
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
            wrist = shoulder + np.array([_sx(side) * 0.09, -0.10 - forward, -0.52 + forward]) * s
            hand = hand_rotation_aligning([0.0, 0.0, 1.0], tf.normalized(
                np.array([_sx(side) * 0.1, -0.25 - forward, -1.0 + forward])),
                [0.0, -1.0, 0.0], np.array([-_sx(side), -0.3, 0.0]))
            b.arm_ik(side, wrist, hand, np.array([_sx(side) * 0.6, 1.0, -0.3]), frames)

    def present_hand(self, b: PoseBuilder, side: str, palm_up: bool,
                     height: float = 1.0) -> None:
        """Hold hand ``side`` in front of the belly, fingers forward, palm down or up."""
        s = self.scale
        frames = b.frames()
        pelvis = frames[:, 0, :3, 3]
        wrist = pelvis + np.array([_sx(side) * 0.10, -0.30, (height - 0.93) + 0.05]) * s
        fingers = tf.normalized(np.array([-_sx(side) * 0.35, -1.0, 0.05]))
        back = -UP if palm_up else UP
        hand = hand_rotation_aligning([0.0, 1.0, 0.0], np.broadcast_to(back, (b.count, 3)),
                                      [0.0, 0.0, 1.0], np.broadcast_to(fingers, (b.count, 3)))
        b.arm_ik(side, wrist, hand, np.array([_sx(side) * 1.0, 0.5, -0.6]), frames)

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
            pole = np.array([_sx(toucher.side) * 0.8, 0.4, -1.0])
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


# ------------------------------------------------------------------------- calibration steps


def _frames_for(step: CalibrationStep) -> int:
    return int(np.ceil(max(step.min_frames, 1) * 4 / 3))


def _target_of(stage: Stage, step: CalibrationStep) -> Target:
    body = stage.body
    name = step.name
    side = step.side
    if name.startswith("wrist_"):
        r = body.capsule(f"forearm_{side}").radius_tail
        sign = 1.0 if name.startswith("wrist_top") else -1.0
        return stage.joint_side(f"hand_{side}", (0.0, sign, 0.0), r, False, name)
    if name.startswith("finger_base_"):
        finger = name.split("_")[2]
        base = stage.rest_joints[f"{finger}_base_{side}"]
        local = stage.local_point(f"hand_{side}", base)
        r = body.capsule(finger_bone_name(finger, "01", side)).radius_head
        top = local + np.array([0.0, r, 0.0])
        return BonePoint(f"hand_{side}", tuple(top), (0.0, 1.0, 0.0), "", name)
    if name.startswith("palm_"):
        return MeshTarget(f"palm_{side}", (step.target.split(".")[1],), (1.0,), name)
    if name.startswith("sole_"):
        mesh = body.mesh(f"sole_{side}")
        point = mesh.point(step.target.split(".")[1])
        frame = stage.performer.skeleton.frame(f"foot_{side}")
        # The fingertip comes down onto the floor at the foot's edge from the front and above,
        # as a crouching person reaches it (calibration projects it onto the floor).
        approach = frame[:3, :3].T @ tf.normalized(UP + 0.9 * FORWARD)
        return BonePoint(f"foot_{side}", tuple(point.position), tuple(approach),
                         f"sole_{side}", name)
    if name.startswith("ankle_"):
        r = body.capsule(f"shin_{side}").radius_tail
        outer = 1.0 if side == "l" else -1.0  # the foot's +X is the character's left
        sign = outer if "outer" in name else -outer
        point = stage.joint_side(f"foot_{side}", (sign, 0.0, 0.0), r, False, name)
        # Reached from above and in front rather than level with the floor.
        frame = stage.performer.skeleton.frame(f"foot_{side}")
        tilt = tf.normalized(np.array(point.normal) + frame[:3, :3].T @ (UP + 0.5 * FORWARD))
        return BonePoint(point.bone, point.point, tuple(tilt), "", name)
    if name.startswith("elbow_"):
        r = body.capsule(f"forearm_{side}").radius_head
        inner = 1.0 if side == "l" else -1.0  # the arm's +X is the character's right
        sign = inner if "inner" in name else -inner
        point = stage.joint_side(f"upperarm_{side}", (sign, 0.0, 0.0), r, True, name,
                                 f"upperarm_{side}")
        return _tilted(point, (0.0, 0.0, 0.0), 0.0)
    if name.startswith("knee_"):
        r = body.capsule(f"shin_{side}").radius_head
        outer = 1.0 if side == "l" else -1.0  # the leg's +X is the character's left
        sign = outer if "outer" in name else -outer
        point = stage.joint_side(f"thigh_{side}", (sign, 0.0, 0.0), r, True, name,
                                 f"thigh_{side}")
        return _tilted(point, (0.0, 1.0, 0.0), 2.5)  # reached from the front (leg +Y)
    if name.startswith("shoulder_"):
        r = body.capsule(f"upperarm_{side}").radius_head
        sign = -1.0 if "front" in name else 1.0  # the arm's +Y is backward at rest
        point = stage.joint_side(f"upperarm_{side}", (0.0, sign, 0.0), r, False, name,
                                 f"upperarm_{side}")
        return _tilted(point, (0.0, 0.0, -1.0), 1.5)  # reached from above (arm -Z)
    if name.startswith("hip_"):
        r = body.capsule(f"thigh_{side}").radius_head
        sign = 1.0 if "front" in name else -1.0  # the leg's +Y is forward at rest
        point = stage.joint_side(f"thigh_{side}", (0.0, sign, 0.0), r, False, name,
                                 f"thigh_{side}")
        return _tilted(point, (0.0, 0.0, -1.0), 1.5)  # reached from above (leg -Z)
    if name.startswith("jaw_"):
        return MeshTarget("jaw", (step.target.split(".")[1],), (1.0,), name)
    if name.startswith("skull_base_"):
        hs = body.sphere("skull").radius / 0.095
        offset = np.array([_sx(side) * 0.05 * hs, 0.0, 0.0])
        d = stage.performer.skeleton.frame("head")[:3, :3].T @ tf.normalized(offset)
        return stage.joint_side("head", tuple(d), 0.05 * hs, False, name)
    if name.startswith("skull_"):
        direction = {"top": UP, "left": np.array([1.0, 0.0, 0.0]),
                     "right": np.array([-1.0, 0.0, 0.0]), "back": np.array([0.0, 1.0, 0.0])}
        point = sphere_point(body, "skull", direction[name.split("_")[1]], name)
        if name == "skull_top":
            # Reached from the front and above, the hand not held high over the head.
            toward = stage.performer.skeleton.frame("head")[:3, :3].T @ FORWARD
            return _tilted(point, tuple(toward), 3.0)
        return point
    if name.startswith("torso_"):
        return MeshTarget("torso", (step.target.split(".")[1],), (1.0,), name)
    if name == "palms_together":
        return MeshTarget("palm_l", ("centre",), (1.0,), name)
    raise ValueError(f"calibration step '{name}' has no scripted touch target")


def _tilted(point: BonePoint, toward_local: tuple[float, float, float],
            amount: float) -> BonePoint:
    """The same skin point approached from a direction tilted toward ``toward_local``."""
    n = tf.normalized(np.array(point.normal) + amount * np.array(toward_local))
    return BonePoint(point.bone, point.point, tuple(n), point.element, point.label)


def _toucher_of(step: CalibrationStep) -> Toucher:
    assert step.toucher is not None
    if step.toucher.startswith("palm_"):
        return Toucher(step.toucher[-1])
    finger, _, side = step.toucher.split("_")
    return Toucher(side, finger)


def _postures(name: str, toucher_side: str) -> list[tuple[float, float, float, float]]:
    """(bend, drop, pelvis pitch, twist) postures tried in turn until the toucher reaches:
    upright first, then bending and crouching further, turning toward the touched side."""
    if name.startswith(("sole_", "ankle_")):
        # The trunk turns toward the touched foot (away from the toucher's side).
        turn = _sx(toucher_side) * -0.35
        grid = [(b, d, 0.4 * b, t) for d in (0.25, 0.4, 0.5, 0.58) for b in (0.5, 0.8, 1.1, 1.4)
                for t in (turn, 0.0, 2 * turn)]
        return sorted(grid, key=lambda g: (abs(g[1]) + 0.3 * g[0]))
    if name.startswith(("knee_", "hip_")):
        turn = _sx(toucher_side) * -0.3
        grid = [(b, d, 0.3 * b, t) for b in (0.1, 0.3, 0.5, 0.7, 0.9, 1.1, 1.3, 1.5)
                for d in (0.0, 0.05, 0.12, 0.2, 0.3, 0.4) for t in (0.0, turn, 2 * turn)]
        return sorted(grid, key=lambda g: (g[0] + 2 * g[1]))
    return [(0.0, 0.0, 0.0, 0.0), (0.15, 0.0, 0.0, 0.0), (0.3, 0.02, 0.1, 0.0),
            (0.2, 0.0, 0.0, -_sx(toucher_side) * 0.3), (0.5, 0.04, 0.2, 0.0),
            (0.7, 0.06, 0.3, 0.0), (0.9, 0.08, 0.4, -_sx(toucher_side) * 0.2)]


REACH_SLACK = 0.03
"""Metres of reach a posture must leave spare (the body sways while holding)."""


def calibration_clip(stage: Stage, step: CalibrationStep, phase: float = 0.0) -> Clip:
    """The performer doing ``step``, for as many frames as a good capture has (a third more
    than the step's minimum)."""
    frames = _frames_for(step)
    if step.kind == "motion":
        return _motion_clip(stage, step, frames, phase)
    if step.kind == "hold":
        return _hold_clip(stage, step, frames, phase)
    if step.name == "palms_together":
        b = stage.builder(frames)
        stage.stand(b, sway(frames, phase=phase))
        _palms_together(stage, b, 0.0, CURL_OPEN, twist=0.0)
        return stage.finish(b, step.name)
    target = _target_of(stage, step)
    toucher = _toucher_of(step)
    last_error: UnreachableError | None = None
    postures = _postures(step.name, toucher.side)
    # Neighbouring steps need similar postures: try the one that worked last for this group
    # first (the order of the rest is unchanged, so the same steps give the same clips).
    group = (step.name.split("_")[0], toucher.side)
    remembered = stage.posture_memo.get(group)
    if remembered in postures:
        postures.remove(remembered)
        postures.insert(0, remembered)
    for posture in postures:
        try:
            # A quick check on one still frame with some reach to spare, then for real.
            _touch_posture(stage, step, target, toucher, posture, None)
            clip = _touch_posture(stage, step, target, toucher, posture, (frames, phase))
            stage.posture_memo[group] = posture
            return clip
        except UnreachableError as exc:
            last_error = exc
    raise ValueError(f"the performer cannot reach calibration point '{step.name}': "
                     f"{last_error}")


def _touch_posture(stage: Stage, step: CalibrationStep, target: Target, toucher: Toucher,
                   posture: tuple[float, float, float, float],
                   run: tuple[int, float] | None) -> Clip:
    name = step.name
    bend, drop, pitch, twist = posture
    frames, phase = (1, 0.0) if run is None else run
    b = stage.builder(frames)
    drift = sway(frames, phase=phase) if run is not None else np.zeros((1, 3))
    if name.startswith(("sole_", "ankle_", "knee_")):
        # Crouch over the touched foot.
        lean = min(1.0, drop / 0.1)  # only a crouch frees the hips to move sideways
        drift = drift + np.array([-_sx(toucher.side) * 0.08 * stage.scale * lean, 0.0, 0.0])
    stage.stand(b, drift, bend=bend, drop=drop * stage.scale, pelvis_pitch=pitch, twist=twist)
    tside = toucher.side
    other = other_side(tside)
    # The arm that is not touching presents its hand, holds its elbow out, or hangs.
    if name.startswith(("wrist_", "finger_base_", "palm_")):
        stage.present_hand(b, other, name.startswith(("wrist_bottom", "palm_")))
    elif name.startswith("elbow_"):
        _elbow_out(stage, b, other, across="outer" in name)
    else:
        stage.arms_down(b, (other,))
    b.set_fingers(other, CURL_RELAXED)
    direction = None
    pole = None
    if name.startswith("torso_back"):
        direction = np.array([0.0, 0.0, -1.0])
        pole = np.array([_sx(tside) * 1.0, 0.5, 0.0])
    elif name.startswith(("torso_belly_lower", "torso_belly_centre_lower")):
        direction = np.array([-0.5 * _sx(tside), 0.0, -1.0])  # fingers down to the groin
    elif name.startswith("torso_"):
        direction = np.array([-_sx(tside), 0.0, -0.4])
    elif name.startswith(("sole_", "ankle_", "knee_", "hip_")):
        pole = np.array([_sx(tside) * 1.0, 0.3, 0.2])
    curl = CURL_OPEN if toucher.finger is None else CURL_POINT
    if run is None:
        # Reach check with slack: the same touch from a little further out must also work.
        stage.touch(b, toucher, target, standoff=REACH_SLACK, direction=direction, pole=pole,
                    curl=curl)
    stage.touch(b, toucher, target, direction=direction, pole=pole, curl=curl)
    return stage.finish(b, name)


def _elbow_out(stage: Stage, b: PoseBuilder, side: str, across: bool = False) -> None:
    """The arm held in front, elbow bent, so the inner side of the elbow can be reached (or,
    ``across``, folded across the chest so its outer side can)."""
    frames = b.frames()
    shoulder = frames[:, stage.rig.index(f"upperarm_{side}"), :3, 3]
    s = stage.scale
    reach = [-_sx(side) * 0.38, -0.22, -0.02] if across else [-_sx(side) * 0.08, -0.38, -0.05]
    wrist = shoulder + np.array(reach) * s
    hand = hand_rotation_aligning([0.0, 0.0, 1.0], np.broadcast_to(
        tf.normalized(np.array([-_sx(side) * 0.5, -0.5, 0.7])), (b.count, 3)),
        [0.0, 1.0, 0.0], np.broadcast_to(FORWARD, (b.count, 3)))
    b.arm_ik(side, wrist, hand, np.array([_sx(side) * 0.3, -0.2, -1.0]), frames)


def _palms_together(stage: Stage, b: PoseBuilder, standoff: Array | float, curl: Array,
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


def _hold_clip(stage: Stage, step: CalibrationStep, frames: int, phase: float) -> Clip:
    b = stage.builder(frames)
    stage.stand(b, sway(frames, phase=phase))
    if step.name == "stand_straight":
        stage.arms_down(b)
        for side in ("l", "r"):
            b.set_fingers(side, CURL_RELAXED)
    else:
        for side in ("l", "r"):
            stage.present_hand(b, side, palm_up=False, height=1.05)
            b.set_fingers(side, CURL_FIST if step.name == "glove_fist" else CURL_OPEN)
    return stage.finish(b, step.name)


def _motion_clip(stage: Stage, step: CalibrationStep, frames: int, phase: float) -> Clip:
    side = step.side
    assert side is not None
    t = np.arange(frames) / RATE
    duration = frames / RATE
    b = stage.builder(frames)
    name = step.name
    if name.startswith("elbow_flex"):
        stage.stand(b, sway(frames, phase=phase))
        stage.arms_down(b, (other_side(side),))
        # Upper arm and wrist still; the elbow bends from nearly straight to 130 degrees and
        # back, three times.
        cycles = 3.0
        angle = 0.08 + 2.2 * 0.5 * (1 - np.cos(2 * np.pi * cycles * t / duration))
        b.set_local(f"forearm_{side}", rotation_x(angle))
        b.set_fingers(side, CURL_RELAXED)
    elif name.startswith("knee_flex"):
        stage.stand(b, sway(frames, phase=phase), feet=False)
        _plant(stage, b, other_side(side))
        cycles = 3.0
        angle = 0.08 + 1.7 * 0.5 * (1 - np.cos(2 * np.pi * cycles * t / duration))
        b.set_local(f"thigh_{side}", rotation_x(np.full(frames, -0.45)))
        b.set_local(f"shin_{side}", rotation_x(angle))
        stage.arms_down(b)
    elif name.startswith("shoulder_swing"):
        stage.stand(b, sway(frames, phase=phase))
        stage.arms_down(b, (other_side(side),))
        # The upper arm sweeps a wide band under the horizontal, in front and to the side.
        elevation = np.radians(45.0 + 35.0 * np.sin(2 * np.pi * 1.7 * t / duration))
        azimuth = np.radians(-35.0 + 85.0 * np.sin(2 * np.pi * 1.0 * t / duration + 0.5))
        _swing(stage, b, f"upperarm_{side}", side, elevation, azimuth)
        b.set_local(f"forearm_{side}", rotation_x(np.full(frames, 0.3)))
    elif name.startswith("hip_swing"):
        stage.stand(b, sway(frames, phase=phase), feet=False)
        _plant(stage, b, other_side(side))
        elevation = np.radians(28.0 + 14.0 * np.sin(2 * np.pi * 1.7 * t / duration))
        azimuth = np.radians(-20.0 + 70.0 * np.sin(2 * np.pi * 1.0 * t / duration + 0.5))
        _swing(stage, b, f"thigh_{side}", side, elevation, azimuth, leg=True)
        b.set_local(f"shin_{side}", rotation_x(np.full(frames, 0.25)))
        stage.arms_down(b)
    else:
        raise ValueError(f"calibration step '{name}' is not a scripted motion")
    for s in ("l", "r"):
        if not name.startswith("elbow_flex") or s != side:
            b.set_fingers(s, CURL_RELAXED)
    return stage.finish(b, name)


def _plant(stage: Stage, b: PoseBuilder, side: str) -> None:
    frames = b.frames()
    rest = stage.performer.skeleton.rest_frames
    i = stage.rig.index(f"foot_{side}")
    forward = frames[:, 0, :3, :3] @ FORWARD
    b.leg_ik(side, rest[i, :3, 3], rest[i, :3, :3], forward + np.array([0.0, -0.5, 0.0]), frames,
             strict=False)


def _swing(stage: Stage, b: PoseBuilder, bone: str, side: str, elevation: Array,
           azimuth: Array, leg: bool = False) -> None:
    """Point ``bone`` at ``elevation`` from straight down toward ``azimuth`` (0: forward,
    positive: outward), without twist about its own axis."""
    frames = b.frames()
    i = stage.rig.index(bone)
    rest = stage.performer.skeleton.rest_frames[i, :3, :3]
    outward = np.array([_sx(side), 0.0, 0.0])
    horizontal = (np.cos(azimuth)[:, None] * FORWARD + np.sin(azimuth)[:, None] * outward)
    direction = (np.sin(elevation)[:, None] * horizontal - np.cos(elevation)[:, None] * UP)
    turn = tf.rotation_between(np.broadcast_to(rest[:, 2], direction.shape), direction)
    b.set_world_rotation(bone, turn @ rest, frames=frames)


# ------------------------------------------------------------------------------ contacts


ContactSetup = Callable[[Stage, PoseBuilder, Array], tuple[tuple[str, str, Target, float], ...]]
"""Poses the performer for stand-offs (F,) (0 while holding) and returns, per contact,
(name, toucher name, target, toucher radius)."""

APPROACH = 0.06
"""Metres of stand-off along the surface normal at the start of an approach."""


def _hands_relaxed(b: PoseBuilder, sides: Sequence[str] = ("l", "r")) -> None:
    for side in sides:
        b.set_fingers(side, CURL_RELAXED)


def _clap(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=0.3))
    _palms_together(stage, b, off, CURL_OPEN, twist=0.0)
    return (("clap", "palm_r", MeshTarget("palm_l", ("centre",), (1.0,), "clap"), 0.0),)


def _clasp(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=0.9))
    _palms_together(stage, b, off, CURL_CLASP, twist=1.2)
    return (("hands_clasped", "palm_r", MeshTarget("palm_l", ("centre",), (1.0,),
                                                    "hands_clasped"), 0.0),)


def _belly(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=1.7))
    stage.arms_down(b, ("l",))
    _hands_relaxed(b, ("l",))
    target = MeshTarget("torso", ("belly_lower_r", "belly_centre_lower_r",
                                  "belly_centre_upper_r"), (0.2, 0.4, 0.4), "belly")
    stage.touch(b, Toucher("r"), target, off, direction=np.array([1.0, 0.0, -0.5]),
                curl=CURL_RELAXED * 0.3)
    return (("right_hand_on_belly", "palm_r", target, 0.0),)


def _head_top(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=2.3))
    stage.arms_down(b, ("r",))
    _hands_relaxed(b, ("r",))
    target = sphere_point(stage.body, "skull", np.array([0.15, 0.1, 1.0]), "head_top")
    stage.touch(b, Toucher("l"), target, off, direction=np.array([-0.3, -1.0, 0.0]),
                pole=np.array([1.0, 0.2, 0.0]), curl=CURL_RELAXED * 0.3)
    return (("left_hand_on_head", "palm_l", target, 0.0),)


def _chin(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=2.9))
    stage.arms_down(b, ("l",))
    _hands_relaxed(b, ("l",))
    target = MeshTarget("jaw", ("chin",), (1.0,), "chin")
    stage.touch(b, Toucher("r", "index"), target, off, pole=np.array([-1.0, 0.0, -1.0]))
    return (("index_on_chin", "index_tip_r", target, 0.0),)


def _opposite_shoulder(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=3.1))
    stage.arms_down(b, ("l",))
    _hands_relaxed(b, ("l",))
    target = _capsule_target(stage, "upperarm_l", 0.12, UP + np.array([0.3, 0.0, 0.0]),
                             "opposite_shoulder")
    stage.touch(b, Toucher("r"), target, off, direction=np.array([0.2, 1.0, -0.3]),
                pole=np.array([-0.3, -0.2, -1.0]), curl=CURL_RELAXED * 0.5)
    return (("hand_on_opposite_shoulder", "palm_r", target, 0.0),)


def _capsule_target(stage: Stage, bone: str, t: float, direction: Array,
                    label: str) -> BonePoint:
    return capsule_point(stage.body, bone, t, direction, label)


def _arms_crossed(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=3.7))
    stage.arms_down(b)
    left_target = _capsule_target(stage, "upperarm_l", 0.35, np.array([1.0, -0.6, 0.0]),
                                  "left_upper_arm")
    right_target = _capsule_target(stage, "upperarm_r", 0.75, np.array([-1.0, -0.6, 0.0]),
                                   "right_upper_arm")
    # Each hand holds the other arm: iterate the two touches until neither moves the other.
    for _ in range(14):
        stage.touch(b, Toucher("r"), left_target, off, direction=np.array([0.0, 0.3, -1.0]),
                    pole=np.array([-1.0, 0.0, -0.8]), curl=np.array([1.1, 0.66, 0.66, 0.66, 0.66]))
        stage.touch(b, Toucher("l"), right_target, off, direction=np.array([0.0, 0.3, -1.0]),
                    pole=np.array([1.0, 0.0, -0.8]), curl=np.array([1.1, 0.66, 0.66, 0.66, 0.66]))
    return (("arms_crossed_right_hand", "palm_r", left_target, 0.0),
            ("arms_crossed_left_hand", "palm_l", right_target, 0.0))


def _hips(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=4.1))
    out = []
    for side in ("l", "r"):
        target = MeshTarget("torso", (f"belly_upper_{side}", f"belly_lower_{side}",
                                      "back_lower"), (0.45, 0.35, 0.2), f"hip_{side}")
        stage.touch(b, Toucher(side), target, off, direction=np.array([0.0, -1.0, -0.6]),
                    pole=np.array([_sx(side) * 1.0, 0.2, 0.0]), curl=CURL_RELAXED * 0.4)
        out.append((f"hands_on_hips_{side}", f"palm_{side}", target, 0.0))
    return tuple(out)


def _knee(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=4.7), bend=1.15, drop=0.2 * stage.scale,
                pelvis_pitch=0.45, twist=-0.2)
    stage.arms_down(b, ("l",))
    _hands_relaxed(b, ("l",))
    target = _capsule_target(stage, "thigh_r", 0.9, FORWARD, "right_knee")
    stage.touch(b, Toucher("r"), target, off, direction=np.array([0.0, -0.3, -1.0]),
                pole=np.array([-1.0, 0.3, 0.0]), curl=CURL_RELAXED * 0.5)
    return (("hand_on_knee", "palm_r", target, 0.0),)


def _fingertips(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=5.3))
    s = stage.scale
    frames = b.frames()
    pelvis = frames[:, 0, :3, 3]
    b.set_fingers("l", CURL_POINT)
    # Left index pointing right in front of the chest; right index tip onto it.
    marker_local, axis_local = Toucher("l", "index").in_hand(stage.body, b.frames())
    right = np.broadcast_to([-1.0, 0.0, 0.0], (b.count, 3))
    rot = hand_rotation_aligning(axis_local[0], right, [0.0, 1.0, 0.0],
                                 np.broadcast_to(UP, (b.count, 3)))
    tip = pelvis + np.array([0.02, -0.32, 0.28]) * s
    wrist = tip - tf.rotate_vectors(rot, marker_local)
    b.arm_ik("l", wrist, rot, np.array([1.0, 0.3, -1.0]))
    bone = finger_bone_name("index", "03", "l")
    length = stage.performer.skeleton.lengths[stage.rig.index(bone)]
    radius = stage.body.capsule(bone).radius_tail
    target = BonePoint(bone, (0.0, 0.0, length + radius), (0.0, 0.0, 1.0), bone, "fingertip")
    stage.touch(b, Toucher("r", "index"), target, off, direction=np.array([1.0, 0.0, 0.0]),
                pole=np.array([-1.0, 0.3, -1.0]))
    return (("index_to_index", "index_tip_r", target, 0.0),)


def _thumb_palm(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=5.9))
    stage.present_hand(b, "l", palm_up=True, height=1.08)
    b.set_fingers("l", CURL_OPEN)
    target = MeshTarget("palm_l", ("centre", "thenar", "heel"), (0.6, 0.2, 0.2), "palm")
    stage.touch(b, Toucher("r", "thumb"), target, off, direction=np.array([1.0, -0.5, 0.0]),
                pole=np.array([-1.0, 0.3, -1.0]), curl=CURL_THUMB)
    return (("thumb_on_palm", "thumb_tip_r", target, 0.0),)


def _elbow_knee(stage: Stage, b: PoseBuilder, off: Array):
    """Right elbow onto the raised left knee: the left knee is lifted, the trunk bends and
    twists left until the right upper arm, hanging from its shoulder, puts the elbow's skin on
    the knee's (solved by bisection on the bend, per frame)."""
    f = b.count
    s = stage.scale
    body = stage.body
    r_elbow = body.capsule("forearm_r").radius_head
    target = _capsule_target(stage, "thigh_l", 0.93, FORWARD, "left_knee")
    upper = stage.performer.skeleton.lengths[stage.rig.index("upperarm_r")]
    drift = sway(f, phase=6.1)

    def pose(bend: Array) -> tuple[Array, Array, Array]:
        stage.stand(b, drift, bend=1.5 * bend, pelvis_pitch=0.4 * bend, twist=0.5 * bend,
                    feet=False)
        _plant(stage, b, "r")
        b.set_local("thigh_l", rotation_x(np.full(f, -1.45)))
        b.set_local("shin_l", rotation_x(np.full(f, 1.7)))
        frames = b.frames()
        q, n = target.world(body, frames)
        elbow = q + (r_elbow + off)[:, None] * n
        shoulder = frames[:, stage.rig.index("upperarm_r"), :3, 3]
        return elbow, shoulder, frames

    lo, hi = np.zeros(f), np.full(f, 2.2)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        elbow, shoulder, _ = pose(mid)
        too_far = np.linalg.norm(elbow - shoulder, axis=-1) > upper
        lo = np.where(too_far, mid, lo)
        hi = np.where(too_far, hi, mid)
    elbow, shoulder, frames = pose(0.5 * (lo + hi))
    gap = np.abs(np.linalg.norm(elbow - shoulder, axis=-1) - upper)
    if np.max(gap) > 1e-5 * s:
        raise UnreachableError(f"elbow to knee: the elbow misses the knee by {np.max(gap):.4f} m")
    z_upper = tf.normalized(elbow - shoulder)
    up_perp = UP - np.sum(UP * z_upper, axis=-1, keepdims=True) * z_upper
    y_upper = -tf.normalized(up_perp)  # flexion (toward -Y) lifts the forearm
    x_upper = np.cross(y_upper, z_upper)
    upper_world = np.stack([x_upper, y_upper, z_upper], axis=-1)
    b.set_world_rotation("upperarm_r", upper_world, frames=frames)
    b.set_local("forearm_r", rotation_x(np.full(f, 2.3)))
    b.set_local("hand_r", np.eye(3))
    stage.arms_down(b, ("l",))
    _hands_relaxed(b)
    return (("elbow_to_opposite_knee", "elbow_r", target, r_elbow),)


CONTACT_SCRIPTS: tuple[tuple[str, ContactSetup], ...] = (
    ("clap", _clap), ("hands_clasped", _clasp), ("right_hand_on_belly", _belly),
    ("left_hand_on_head", _head_top), ("index_on_chin", _chin),
    ("hand_on_opposite_shoulder", _opposite_shoulder), ("arms_crossed", _arms_crossed),
    ("hands_on_hips", _hips), ("hand_on_knee", _knee),
    ("elbow_to_opposite_knee", _elbow_knee), ("index_to_index", _fingertips),
    ("thumb_on_palm", _thumb_palm),
)
"""The scripted self-contacts, in performance order."""


def contact_clip(stage: Stage, name: str, setup: ContactSetup, hold: float = 1.0,
                 approach: float = 0.35) -> Clip:
    """Approach (the stand-off falls from :data:`APPROACH` to 0 as a quarter cosine, so it
    lands with some speed rather than creeping), hold, release."""
    n_a = round(approach * RATE)
    n_h = round(hold * RATE)
    u = np.arange(1, n_a + 1) / n_a
    down = APPROACH * np.cos(0.5 * np.pi * u)
    down[-1] = 0.0
    off = np.concatenate([[APPROACH], down[:-1], np.zeros(n_h + 1), down[::-1][1:],
                          [APPROACH]])
    b = stage.builder(len(off))
    contacts = setup(stage, b, off)
    start = n_a
    end = n_a + n_h
    specs = tuple(ContactSpec(c_name, toucher, target, start, end, radius)
                  for c_name, toucher, target, radius in contacts)
    return stage.finish(b, name, specs)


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
    _hands_relaxed(b)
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
    _hands_relaxed(b)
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
    _hands_relaxed(b)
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


