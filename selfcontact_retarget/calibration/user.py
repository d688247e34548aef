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

import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.formats.frame import MOUNT_JOINTS, TRACKER_BONES
from ..core.formats.profiles import TrackerMount, UserProfile
from ..core.geometry import transforms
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
    TORSO_MEASURED,
    CalibrationStep,
)
from ..core.model.humanoid import (
    FINGERS,
    SIDES,
    USER_TOPOLOGY,
    BoneKind,
    Topology,
    finger_bone_name,
    finger_joint_name,
    vertebra_joint_name,
)
from .captures import LoadedCaptures, load_session_captures
from .user_hands import HandSteps
from .user_limbs import LimbSteps
from .user_steps import (
    UserCalibration,
    generic_standing_joints,
    similarity,
    unit,
)
from .user_trunk import TrunkSteps

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


class _Calibrator(HandSteps, LimbSteps, TrunkSteps):
    """Computes every step from the captures; failures are recorded, never raised."""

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
            scale, rotation, shift = similarity(np.array([generic[j] for j in names]),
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
                return unit(v)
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
            across = unit(across) - unit(w[finger_joint_name("thumb", "tip", s)]
                                           - w[finger_joint_name("thumb", "base", s)])
            if np.linalg.norm(across) > 1e-9:
                volar = unit(volar + unit(across))
        # +X = Z x volar: a positive turn about it curls the finger toward the palm.
        x = np.cross(z, volar)
        return x if np.linalg.norm(x) > 1e-9 else fallback

    def skeleton(self) -> Skeleton:
        hints = self.x_hints()
        for bone in self.topology.bones:
            # A hint along the bone fixes no turn about it (a joint placed from the generic
            # body can line up with one): fall back to any direction across the bone.
            z = unit(self.world[bone.tail] - self.world[bone.head])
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
