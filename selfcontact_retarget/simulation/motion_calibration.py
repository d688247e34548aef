"""The virtual performer's Appendix B calibration gestures: each step's touch, held posture or
motion as a :class:`~.motions.Clip`, the toucher on its target at every frame of a hold."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from ..core.model.calibration_steps import CalibrationStep
from ..core.model.humanoid import finger_bone_name, other_side
from .kinematics import (
    PoseBuilder,
    UnreachableError,
    hand_rotation_aligning,
    rotation_x,
)
from .motions import (
    CURL_FIST,
    CURL_OPEN,
    CURL_POINT,
    CURL_RELAXED,
    FORWARD,
    RATE,
    UP,
    Clip,
    Stage,
    palms_together,
    plant,
    side_sign,
    sway,
)
from .touch import (
    BonePoint,
    MeshTarget,
    Target,
    Toucher,
    sphere_point,
)

Array = NDArray[np.float64]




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
        offset = np.array([side_sign(side) * 0.05 * hs, 0.0, 0.0])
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
        turn = side_sign(toucher_side) * -0.35
        grid = [(b, d, 0.4 * b, t) for d in (0.25, 0.4, 0.5, 0.58) for b in (0.5, 0.8, 1.1, 1.4)
                for t in (turn, 0.0, 2 * turn)]
        return sorted(grid, key=lambda g: (abs(g[1]) + 0.3 * g[0]))
    if name.startswith(("knee_", "hip_")):
        turn = side_sign(toucher_side) * -0.3
        grid = [(b, d, 0.3 * b, t) for b in (0.1, 0.3, 0.5, 0.7, 0.9, 1.1, 1.3, 1.5)
                for d in (0.0, 0.05, 0.12, 0.2, 0.3, 0.4) for t in (0.0, turn, 2 * turn)]
        return sorted(grid, key=lambda g: (g[0] + 2 * g[1]))
    return [(0.0, 0.0, 0.0, 0.0), (0.15, 0.0, 0.0, 0.0), (0.3, 0.02, 0.1, 0.0),
            (0.2, 0.0, 0.0, -side_sign(toucher_side) * 0.3), (0.5, 0.04, 0.2, 0.0),
            (0.7, 0.06, 0.3, 0.0), (0.9, 0.08, 0.4, -side_sign(toucher_side) * 0.2)]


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
        palms_together(stage, b, 0.0, CURL_OPEN, twist=0.0)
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
        drift = drift + np.array([-side_sign(toucher.side) * 0.08 * stage.scale * lean, 0.0, 0.0])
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
        pole = np.array([side_sign(tside) * 1.0, 0.5, 0.0])
    elif name.startswith(("torso_belly_lower", "torso_belly_centre_lower")):
        direction = np.array([-0.5 * side_sign(tside), 0.0, -1.0])  # fingers down to the groin
    elif name.startswith("torso_"):
        direction = np.array([-side_sign(tside), 0.0, -0.4])
    elif name.startswith(("sole_", "ankle_", "knee_", "hip_")):
        pole = np.array([side_sign(tside) * 1.0, 0.3, 0.2])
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
    reach = ([-side_sign(side) * 0.38, -0.22, -0.02] if across
             else [-side_sign(side) * 0.08, -0.38, -0.05])
    wrist = shoulder + np.array(reach) * s
    hand = hand_rotation_aligning([0.0, 0.0, 1.0], np.broadcast_to(
        tf.normalized(np.array([-side_sign(side) * 0.5, -0.5, 0.7])), (b.count, 3)),
        [0.0, 1.0, 0.0], np.broadcast_to(FORWARD, (b.count, 3)))
    b.arm_ik(side, wrist, hand, np.array([side_sign(side) * 0.3, -0.2, -1.0]), frames)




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
        plant(stage, b, other_side(side))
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
        plant(stage, b, other_side(side))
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




def _swing(stage: Stage, b: PoseBuilder, bone: str, side: str, elevation: Array,
           azimuth: Array, leg: bool = False) -> None:
    """Point ``bone`` at ``elevation`` from straight down toward ``azimuth`` (0: forward,
    positive: outward), without twist about its own axis."""
    frames = b.frames()
    i = stage.rig.index(bone)
    rest = stage.performer.skeleton.rest_frames[i, :3, :3]
    outward = np.array([side_sign(side), 0.0, 0.0])
    horizontal = (np.cos(azimuth)[:, None] * FORWARD + np.sin(azimuth)[:, None] * outward)
    direction = (np.sin(elevation)[:, None] * horizontal - np.cos(elevation)[:, None] * UP)
    turn = tf.rotation_between(np.broadcast_to(rest[:, 2], direction.shape), direction)
    b.set_world_rotation(bone, turn @ rest, frames=frames)


