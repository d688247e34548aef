"""Avatar calibration geometry (calibration/avatar*.py) on an analytic avatar: a rig whose joints
are known and a body made of capsules and ellipsoids whose ray hits are exact. The truth is
known everywhere: limb and finger radii, which surface each point must lie on, which way each
joint bends."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pytest

from selfcontact_retarget.calibration.avatar import calibrate_avatar
from selfcontact_retarget.calibration.avatar_rays import measure_capsule
from selfcontact_retarget.calibration.avatar_skeleton import RigRest
from selfcontact_retarget.core.formats.profiles import AvatarProfile, dumps_profile, loads_profile
from selfcontact_retarget.core.geometry import transforms
from selfcontact_retarget.core.model.body_model import TORSO
from selfcontact_retarget.core.model.rig_bones import RigBones
from selfcontact_retarget.core.model.rig_matching import detect_rig
from tests.core.bodies import palm_outward_normal

# ------------------------------------------------------------------------- analytic shapes


@dataclass(frozen=True)
class CapsuleShape:
    a: np.ndarray
    b: np.ndarray
    radius: float


@dataclass(frozen=True)
class EllipsoidShape:
    centre: np.ndarray
    axes: np.ndarray  # (3, 3) columns: unit directions
    radii: np.ndarray  # (3,)


def _roots(a, b, c):
    """Both real roots (N, 2) of a t^2 + b t + c (NaN where none)."""
    disc = b * b - 4 * a * c
    ok = disc >= 0
    s = np.sqrt(np.where(ok, disc, 0.0))
    t = np.stack([(-b - s) / (2 * a), (-b + s) / (2 * a)], axis=-1)
    return np.where(ok[:, None], t, np.nan)


def _hits_capsule(o, d, cap: CapsuleShape):
    axis = cap.b - cap.a
    length = np.linalg.norm(axis)
    u = axis / length
    # Infinite cylinder, kept where the hit projects inside the segment.
    oc = o - cap.a
    d_perp = d - (d @ u)[:, None] * u
    o_perp = oc - (oc @ u)[:, None] * u
    t = _roots(np.einsum("ij,ij->i", d_perp, d_perp), 2 * np.einsum("ij,ij->i", d_perp, o_perp),
               np.einsum("ij,ij->i", o_perp, o_perp) - cap.radius ** 2)
    s = np.einsum("ij,j->i", oc, u)[:, None] + t * (d @ u)[:, None]
    t = np.where((s >= 0) & (s <= length), t, np.nan)
    out = [t]
    for end, outside in ((cap.a, lambda s: s < 0), (cap.b, lambda s: s > length)):
        oe = o - end
        ts = _roots(np.ones(len(o)), 2 * np.einsum("ij,ij->i", d, oe),
                    np.einsum("ij,ij->i", oe, oe) - cap.radius ** 2)
        s = np.einsum("ij,j->i", o - cap.a, u)[:, None] + ts * (d @ u)[:, None]
        out.append(np.where(outside(s), ts, np.nan))
    return np.concatenate(out, axis=1)


def _hits_ellipsoid(o, d, e: EllipsoidShape):
    lo = ((o - e.centre) @ e.axes) / e.radii
    ld = (d @ e.axes) / e.radii
    return _roots(np.einsum("ij,ij->i", ld, ld), 2 * np.einsum("ij,ij->i", ld, lo),
                  np.einsum("ij,ij->i", lo, lo) - 1.0)


def _inside(points, shape, margin=1e-9):
    """Whether ``points`` (..., 3) lie strictly inside ``shape``."""
    if isinstance(shape, CapsuleShape):
        u = shape.b - shape.a
        t = np.clip((points - shape.a) @ u / (u @ u), 0, 1)
        return np.linalg.norm(points - (shape.a + t[..., None] * u), axis=-1) < \
            shape.radius - margin
    q = ((points - shape.centre) @ shape.axes) / shape.radii
    return np.linalg.norm(q, axis=-1) < 1.0 - margin


def ray_cast_on(shapes):
    """A ray cast on the skin of the union of ``shapes`` (as a skinned mesh is one skin): the
    nearest crossing ahead of each origin that is not buried inside another shape."""

    def cast(origins, directions):
        ts, owner = [], []
        for k, shape in enumerate(shapes):
            with np.errstate(invalid="ignore", divide="ignore"):
                hits = (_hits_capsule(origins, directions, shape)
                        if isinstance(shape, CapsuleShape)
                        else _hits_ellipsoid(origins, directions, shape))
            ts.append(hits)
            owner += [k] * hits.shape[1]
        t = np.concatenate(ts, axis=1)
        t = np.where(np.isfinite(t) & (t > 1e-9), t, np.inf)
        owner = np.array(owner)
        rows = np.arange(len(origins))
        while True:
            k = np.argmin(t, axis=1)
            best = t[rows, k]
            live = np.isfinite(best)
            points = origins + np.where(live, best, 0.0)[:, None] * directions
            buried = np.zeros(len(origins), dtype=bool)
            for index, shape in enumerate(shapes):
                buried |= _inside(points, shape) & (owner[k] != index)
            buried &= live
            if not buried.any():
                break
            t[rows[buried], k[buried]] = np.inf
        return points, live

    return cast


def surface_residual(p, shapes):
    """Distance-like residual of point ``p`` (3,) to the nearest shape surface (0 on one)."""
    out = []
    for s in shapes:
        if isinstance(s, CapsuleShape):
            u = s.b - s.a
            t = np.clip((p - s.a) @ u / (u @ u), 0, 1)
            out.append(abs(np.linalg.norm(p - (s.a + t * u)) - s.radius))
        else:
            q = ((p - s.centre) @ s.axes) / s.radii
            out.append(abs(np.linalg.norm(q) - 1.0) * s.radii.min())
    return min(out)


# ---------------------------------------------------------------------------- the avatar

ARM_R, LEG_R, FINGER_R = 0.045, 0.07, 0.008
FOREARM_R, SHIN_R = 0.035, 0.05
HEAD_R = 0.095


def _chain(start, step, n):
    return [start + k * step for k in range(n)]


def avatar_joints(straight_arms=False, hyperextended_knees=False):
    """Rig joint positions (world, facing -Y, left at +X) of a 1.75 m avatar in an A-pose."""
    j = {}
    j["pelvis_bone"] = np.array([0.0, 0.0, 0.90])
    j["hip_mid"] = np.array([0.0, 0.0, 0.95])
    spine = _chain(np.array([0.0, 0.03, 1.02]), np.array([0.0, 0.0, 0.13]), 5)
    for k, p in enumerate(spine[:4]):
        j[f"spine_{k + 1}"] = p
    j["head"] = spine[4] + np.array([0.0, 0.0, 0.03])  # skull base at 1.57
    for s, x in (("l", 1.0), ("r", -1.0)):
        j[f"clavicle_{s}"] = np.array([0.02 * x, 0.0, 1.42])
        j[f"shoulder_{s}"] = np.array([0.20 * x, 0.02, 1.42])
        j[f"elbow_{s}"] = np.array([0.32 * x, 0.04, 1.16])
        wrist = np.array([0.42 * x, 0.04 if straight_arms else -0.04, 0.90])
        if straight_arms:
            wrist = j[f"shoulder_{s}"] + 1.9 * (j[f"elbow_{s}"] - j[f"shoulder_{s}"])
        j[f"wrist_{s}"] = wrist
        # Palm toward the body (-x on the left hand), fingers down, index in front (-y),
        # curled slightly toward the palm; the thumb in front and on the palm side.
        down = np.array([0.0, 0.0, -1.0])
        palm = np.array([-x, 0.0, 0.0])
        for f_index, finger in enumerate(("thumb", "index", "middle", "ring", "pinky")):
            if finger == "thumb":
                base = wrist + np.array([0.0, -0.045, -0.03]) + 0.012 * palm
                seg = [np.array([0.0, -0.012, -0.018]) + 0.006 * palm,
                       np.array([0.0, -0.008, -0.016]) + 0.008 * palm,
                       np.array([0.0, -0.004, -0.014]) + 0.009 * palm]
            else:
                base = wrist + 0.09 * down + np.array([0.0, -0.03 + 0.02 * (f_index - 1), 0.0])
                seg = [0.03 * down + 0.002 * palm, 0.025 * down + 0.005 * palm,
                       0.02 * down + 0.008 * palm]
            pts = [base]
            for v in seg:
                pts.append(pts[-1] + v)
            for name, p in zip(("base", "j1", "j2", "tip"), pts, strict=True):
                j[f"{finger}_{name}_{s}"] = p
        j[f"hip_{s}"] = np.array([0.09 * x, 0.0, 0.95])
        knee_y = 0.03 if hyperextended_knees else -0.02
        j[f"knee_{s}"] = np.array([0.10 * x, knee_y, 0.50])
        j[f"ankle_{s}"] = np.array([0.10 * x, 0.02, 0.08])
        j[f"toe_{s}"] = np.array([0.11 * x, -0.12, 0.02])
    return j


def avatar_rig(j):
    """UE-named rig bones (names, parents, heads, tails) from the joints."""
    bones = [("pelvis", None, j["pelvis_bone"], j["spine_1"])]
    names = ["spine_01", "spine_02", "spine_03", "neck_01"]
    parent = "pelvis"
    for k, name in enumerate(names):
        tail = j[f"spine_{k + 2}"] if k < 3 else j["head"]
        bones.append((name, parent, j[f"spine_{k + 1}"], tail))
        parent = name
    bones.append(("head", "neck_01", j["head"], j["head"] + np.array([0.0, 0.0, 0.2])))
    for s in ("l", "r"):
        bones += [(f"clavicle_{s}", "spine_03", j[f"clavicle_{s}"], j[f"shoulder_{s}"]),
                  (f"upperarm_{s}", f"clavicle_{s}", j[f"shoulder_{s}"], j[f"elbow_{s}"]),
                  (f"lowerarm_{s}", f"upperarm_{s}", j[f"elbow_{s}"], j[f"wrist_{s}"]),
                  (f"hand_{s}", f"lowerarm_{s}", j[f"wrist_{s}"], j[f"middle_base_{s}"])]
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            parent = f"hand_{s}"
            for k, (a, b) in enumerate((("base", "j1"), ("j1", "j2"), ("j2", "tip")), start=1):
                name = f"{finger}_0{k}_{s}"
                # Leaf tails are set long, as a glTF import guesses them: never trusted.
                tail = j[f"{finger}_{b}_{s}"] if b != "tip" else \
                    j[f"{finger}_j2_{s}"] + 3 * (j[f"{finger}_tip_{s}"] - j[f"{finger}_j2_{s}"])
                bones.append((name, parent, j[f"{finger}_{a}_{s}"], tail))
                parent = name
        bones += [(f"thigh_{s}", "pelvis", j[f"hip_{s}"], j[f"knee_{s}"]),
                  (f"calf_{s}", f"thigh_{s}", j[f"knee_{s}"], j[f"ankle_{s}"]),
                  (f"foot_{s}", f"calf_{s}", j[f"ankle_{s}"], j[f"toe_{s}"]),
                  (f"ball_{s}", f"foot_{s}", j[f"toe_{s}"], j[f"toe_{s}"] + [0, -0.05, 0])]
    return bones


def avatar_shapes(j):
    shapes = []
    for s in ("l", "r"):
        shapes += [CapsuleShape(j[f"shoulder_{s}"], j[f"elbow_{s}"], ARM_R),
                   CapsuleShape(j[f"elbow_{s}"], j[f"wrist_{s}"], FOREARM_R),
                   CapsuleShape(j[f"hip_{s}"], j[f"knee_{s}"], LEG_R),
                   CapsuleShape(j[f"knee_{s}"], j[f"ankle_{s}"], SHIN_R)]
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            pts = [j[f"{finger}_{n}_{s}"] for n in ("base", "j1", "j2", "tip")]
            shapes += [CapsuleShape(a, b, FINGER_R) for a, b in itertools.pairwise(pts)]
        wrist, middle = j[f"wrist_{s}"], j[f"middle_base_{s}"]
        along = transforms.normalized(middle - wrist)
        across = np.array([0.0, 1.0, 0.0])
        thick = np.cross(along, across)
        shapes.append(EllipsoidShape(0.5 * (wrist + middle),
                                     np.stack([across, along, thick], axis=1),
                                     np.array([0.035, 0.5 * np.linalg.norm(middle - wrist),
                                               0.016])))
        ankle, toe = j[f"ankle_{s}"], j[f"toe_{s}"]
        centre = 0.5 * (ankle + toe) + np.array([0.0, 0.01, 0.0])
        centre[2] = 0.045
        along = transforms.normalized((toe - ankle) * [1, 1, 0])
        shapes.append(EllipsoidShape(centre, np.stack([np.cross(along, [0, 0, 1.0]), along,
                                                       [0, 0, 1.0]], axis=1),
                                     np.array([0.045, 0.14, 0.045])))
    # The trunk stops above the hips so the thighs' capsules stay clear of it.
    shapes.append(EllipsoidShape(np.array([0.0, 0.0, 1.28]), np.eye(3),
                                 np.array([0.16, 0.12, 0.30])))
    shapes.append(CapsuleShape(j["spine_4"], j["head"], 0.05))
    head_centre = j["head"] + np.array([0.0, -0.01, 0.09])
    shapes.append(EllipsoidShape(head_centre, np.eye(3), np.array([HEAD_R, HEAD_R, HEAD_R])))
    shapes.append(EllipsoidShape(head_centre + np.array([0.0, -0.095, -0.01]), np.eye(3),
                                 np.array([0.012, 0.02, 0.02])))  # the nose
    return shapes


def build(straight_arms=False, hyperextended_knees=False, world=None):
    """(RigRest, RigMapping, ray cast, shapes, joints) of the analytic avatar; ``world`` (4, 4)
    places the armature (the body turns and moves with it)."""
    world = np.eye(4) if world is None else world
    j = avatar_joints(straight_arms, hyperextended_knees)
    bones = avatar_rig(j)
    names = tuple(b[0] for b in bones)
    heads = np.array([b[2] for b in bones], dtype=float)
    tails = np.array([b[3] for b in bones], dtype=float)
    z = transforms.normalized(tails - heads)
    rot = transforms.rotation_from_axes_zx(z, np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0, 0]],
                                                       [[0, 1.0, 0]]))
    # Blender bones run along +Y: permute (x, y, z) -> (x, z, -y) columns.
    blender = np.stack([rot[..., 0], rot[..., 2], -rot[..., 1]], axis=-1)
    matrices = transforms.rigid_from_rotation_translation(blender, heads)
    rig = RigRest(names, heads, tails, matrices, world)
    mapping = detect_rig(RigBones.from_parent_names((b[0], b[1]) for b in bones))
    shapes = avatar_shapes(j)
    placed = []
    for s in shapes:
        if isinstance(s, CapsuleShape):
            placed.append(CapsuleShape(transforms.transform_points(world, s.a),
                                       transforms.transform_points(world, s.b), s.radius))
        else:
            placed.append(EllipsoidShape(transforms.transform_points(world, s.centre),
                                         world[:3, :3] @ s.axes, s.radii))
    return rig, mapping, ray_cast_on(placed), placed, j


@pytest.fixture(scope="module")
def calibrated():
    rig, mapping, cast, shapes, _ = build()
    return calibrate_avatar(rig, mapping, cast, name="analytic", armature="Analytic"), shapes


# ------------------------------------------------------------------------------------ tests


def test_capsule_radii_are_the_shapes_radii(calibrated):
    calibration, _ = calibrated
    body = calibration.profile.body
    expected = {"upperarm": ARM_R, "forearm": FOREARM_R, "thigh": LEG_R, "shin": SHIN_R}
    for capsule in body.capsules:
        kind = capsule.name.split("_")[0]
        truth = expected.get(kind, FINGER_R)
        # A last phalanx runs to the fingertip the rays found, not quite along the true
        # segment, so its rings are slightly oblique.
        tolerance = 0.08 if capsule.name.split("_")[1] == "03" else 0.03
        for r in (capsule.radius_head, capsule.radius_tail):
            assert r == pytest.approx(truth, rel=tolerance), capsule.name


def test_every_limb_and_finger_segment_has_a_capsule(calibrated):
    calibration, _ = calibrated
    names = {c.name for c in calibration.profile.body.capsules}
    assert {"upperarm_l", "forearm_r", "thigh_l", "shin_r", "index_01_l", "thumb_03_r"} <= names
    assert len(names) == 8 + 30


def test_every_crude_mesh_point_lies_on_the_surface(calibrated):
    calibration, shapes = calibrated
    body = calibration.profile.body
    sk = body.skeleton
    assert {m.name for m in body.meshes} == {"torso", "jaw", "palm_l", "palm_r", "sole_l",
                                            "sole_r"}
    for mesh in body.meshes:
        for p in mesh.points:
            world = transforms.transform_points(sk.frame(p.bone), p.position)
            assert surface_residual(world, shapes) < 1e-6, f"{mesh.name}.{p.name}"
    assert not [w for w in calibration.warnings if "missed" in w]


def _world_points(body, mesh_name):
    sk = body.skeleton
    return {p.name: transforms.transform_points(sk.frame(p.bone), p.position)
            for p in body.mesh(mesh_name).points}


def test_torso_points_sit_where_their_names_say(calibrated):
    calibration, _ = calibrated
    body = calibration.profile.body
    pts = _world_points(body, "torso")
    assert set(pts) == set(TORSO.point_names)
    for name, p in pts.items():
        front = not name.startswith("back")
        assert (p[1] < 0) == front, name
        if name.endswith("_l"):
            assert p[0] > 0.01, name
        elif name.endswith("_r"):
            assert p[0] < -0.01, name
    assert pts["clavicle_front_l"][2] > pts["sternum"][2] > pts["belly_upper_l"][2]
    assert pts["belly_upper_l"][2] > pts["belly_centre_upper_l"][2] > \
        pts["belly_centre_lower_l"][2] > pts["belly_lower_l"][2]
    # Torso points ride the trunk bones (so the crude mesh bends with the spine).
    assert {p.bone for p in body.mesh("torso").points} <= {"pelvis", "spine_01", "spine_02",
                                                           "spine_03", "spine_04"}
    # Triangles face outward: away from the spine.
    mesh = body.mesh("torso")
    names = [p.name for p in mesh.points]
    centre = np.array([0.0, 0.0, 1.28])
    for tri in mesh.triangles:
        a, b, c = (pts[names[i]] for i in tri)
        normal = np.cross(b - a, c - a)
        assert normal @ ((a + b + c) / 3 - centre) > 0


def test_jaw_points_and_skull(calibrated):
    calibration, _ = calibrated
    body = calibration.profile.body
    pts = _world_points(body, "jaw")
    assert pts["ear_l"][0] > 0.05 and pts["ear_r"][0] < -0.05
    assert pts["upper_lip"][2] > pts["chin"][2]
    assert pts["chin"][1] < -0.03 and pts["upper_lip"][1] < -0.03
    assert pts["jaw_l"][0] > 0 > pts["jaw_r"][0]
    assert {p.bone for p in body.mesh("jaw").points} == {"head"}
    skull = body.sphere("skull")
    centre = transforms.transform_points(body.skeleton.frame("head"), skull.center)
    truth = avatar_joints()["head"] + np.array([0.0, -0.01, 0.09])
    # The back of the head is a sphere here: the fit finds it.
    assert np.linalg.norm(centre - truth) < 1e-6
    assert skull.radius == pytest.approx(HEAD_R, rel=1e-6)


def test_palms_and_soles(calibrated):
    calibration, _ = calibrated
    body = calibration.profile.body
    for s, x in (("l", 1.0), ("r", -1.0)):
        palm = _world_points(body, f"palm_{s}")
        wrist = body.skeleton.joint_positions()[f"wrist_{s}"]
        # On the palm side (toward the body), between the wrist and the knuckles.
        for name, p in palm.items():
            assert (p[0] - wrist[0]) * x < -0.002, name
        assert palm["index_knuckle"][1] < palm["pinky_knuckle"][1]
        assert palm["heel"][2] > palm["centre"][2] > palm["index_knuckle"][2] - 0.02
        sole = _world_points(body, f"sole_{s}")
        for name, p in sole.items():
            assert p[2] < 0.02, name  # the underside of the foot
        assert sole["toe"][1] < sole["ball_outer"][1] < sole["heel_outer"][1]
        assert (sole["heel_outer"][0] - sole["heel_inner"][0]) * x > 0
        assert (sole["ball_outer"][0] - sole["ball_inner"][0]) * x > 0


def _flex_motion(body, bone_name, degrees=20.0):
    """How the tail of ``bone_name`` moves (3,) when it turns ``degrees`` about its +X."""
    sk = body.skeleton
    frame = sk.frame(bone_name)
    i = sk.topology.bone_index[bone_name]
    head, z = frame[:3, 3], frame[:3, 2]
    tail = head + sk.lengths[i] * z
    rot = transforms.axis_angle_matrix(frame[:3, 0], np.radians(degrees))
    return head + rot @ (tail - head) - tail


FORWARD = np.array([0.0, -1.0, 0.0])
UP = np.array([0.0, 0.0, 1.0])


def assert_anatomical_flexion(body, forward=FORWARD, up=UP):
    sk = body.skeleton
    joints = sk.joint_positions()
    for i, bone in enumerate(sk.topology.bones):
        x, z = sk.rest_frames[i, :3, 0], sk.rest_frames[i, :3, 2]
        assert abs(x @ z) < 1e-9, bone.name
        if not bone.flexes:
            continue
        moved = _flex_motion(body, bone.name)
        if bone.kind.value == "shin":
            assert moved @ forward < -0.02, f"{bone.name}: the foot must go backward"
        elif bone.kind.value == "forearm":
            assert moved @ forward > 0.02, f"{bone.name}: the hand must come forward"
            assert moved @ up > 0.0, f"{bone.name}: and up"
        elif bone.finger == "thumb":
            palm = body.mesh(f"palm_{bone.side}").point("centre")
            centre = transforms.transform_points(sk.frame(palm.bone), palm.position)
            tail = joints[bone.tail]
            assert np.linalg.norm(tail + moved - centre) < np.linalg.norm(tail - centre), \
                bone.name
        else:
            wrist = joints[f"wrist_{bone.side}"]
            palm_pts = _world_points(body, f"palm_{bone.side}")
            normal = transforms.normalized(palm_pts["centre"] - wrist
                                           - ((palm_pts["centre"] - wrist)
                                              @ transforms.normalized(
                                                  joints[f"middle_base_{bone.side}"] - wrist))
                                           * transforms.normalized(
                                               joints[f"middle_base_{bone.side}"] - wrist))
            assert moved @ normal > 0, f"{bone.name}: the finger must curl toward the palm"


def test_flex_axes_bend_every_hinge_the_anatomical_way(calibrated):
    calibration, _ = calibrated
    assert_anatomical_flexion(calibration.profile.body)


def test_straight_arms_get_the_anatomical_elbow_axis():
    rig, mapping, cast, _, _ = build(straight_arms=True)
    calibration = calibrate_avatar(rig, mapping, cast)
    assert any("elbow_l: straight" in w for w in calibration.warnings)
    body = calibration.profile.body
    assert_anatomical_flexion(body)
    # The straight arm's elbow axis is horizontal, across the arm's swing plane.
    x = body.skeleton.frame("forearm_l")[:3, 0]
    assert abs(x[1]) < 1e-9 and x[0] < 0


def test_a_rig_with_knees_bent_the_wrong_way_still_flexes_anatomically():
    rig, mapping, cast, _, _ = build(hyperextended_knees=True)
    body = calibrate_avatar(rig, mapping, cast).profile.body
    assert_anatomical_flexion(body)


def test_an_avatar_turned_and_moved_in_the_world_calibrates_the_same():
    turn = transforms.rigid_from_rotation_translation(
        transforms.axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.radians(90.0)),
        np.array([2.0, -1.0, 0.0]))
    rig, mapping, cast, _, _ = build(world=turn)
    turned = calibrate_avatar(rig, mapping, cast).profile
    rig0, mapping0, cast0, _, _ = build()
    straight = calibrate_avatar(rig0, mapping0, cast0).profile
    for a, b in zip(turned.body.capsules, straight.body.capsules, strict=True):
        assert a.radius_head == pytest.approx(b.radius_head, abs=1e-5)
    # Mesh points stored in bone frames do not depend on where the avatar stands.
    for ma, mb in zip(turned.body.meshes, straight.body.meshes, strict=True):
        for pa, pb in zip(ma.points, mb.points, strict=True):
            assert pa.bone == pb.bone
            np.testing.assert_allclose(pa.position, pb.position, atol=1e-6)
    # And flexion follows the character: its forward is the turned -Y.
    forward = turn[:3, :3] @ np.array([0.0, -1.0, 0.0])
    assert_anatomical_flexion(turned.body, forward=forward)
    np.testing.assert_allclose(turned.rig.armature_matrix, turn)


def test_the_profile_records_the_rig_and_round_trips(calibrated):
    calibration, _ = calibrated
    profile = calibration.profile
    assert profile.rig.preset == "mpfb"
    assert profile.rig.bone_map["shin_l"] == "calf_l"
    assert set(profile.rig.rig_rest) == set(profile.rig.bone_map.values())
    assert profile.sacrum_height == pytest.approx(0.95)
    assert profile.body.topology.vertebrae == 4
    assert calibration.rays > 1000
    text = dumps_profile(profile)
    again = loads_profile(text, expect=AvatarProfile)
    assert dumps_profile(again) == text


def test_measure_capsule_on_a_cone():
    """Radii that change along the bone are measured at both ends."""
    a, b = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.3])

    def cone(origins, directions):
        # Surface r(z) = 0.05 - 0.1 z (0.05 at the head, 0.02 at the tail), rays horizontal.
        r = 0.05 - 0.1 * origins[:, 2]
        return origins + r[:, None] * directions, np.ones(len(origins), dtype=bool)

    r_head, r_tail = measure_capsule(a, b, cone)
    assert (r_head, r_tail) == (pytest.approx(0.05), pytest.approx(0.02))


def test_a_ray_cast_of_the_wrong_shape_is_refused():
    rig, mapping, _, _, _ = build()

    def broken(origins, directions):
        return origins[:1], np.ones(1, dtype=bool)

    with pytest.raises(ValueError, match=r"ray cast returned hits \(1, 3\)"):
        calibrate_avatar(rig, mapping, broken)


def test_an_incomplete_mapping_is_refused_naming_the_bone():
    rig, _, cast, _, _ = build()
    bones = [(n if n != "hand_r" else "bone_17", None) for n in rig.names]
    mapping = detect_rig(RigBones.from_parent_names(
        (n, p) for n, p in zip((b[0] for b in bones),
                               [None] * len(bones), strict=True)))
    with pytest.raises(ValueError, match=r"cannot calibrate 'Analytic'.*required bones"):
        calibrate_avatar(rig, mapping, cast, armature="Analytic")


def test_a_point_whose_outside_ray_misses_is_found_from_inside():
    rig, mapping, cast, shapes, _ = build()

    def nothing_from_below(origins, directions):
        hits, mask = cast(origins, directions)
        return hits, mask & ~(origins[:, 2] < -0.1)

    calibration = calibrate_avatar(rig, mapping, nothing_from_below)
    body = calibration.profile.body
    for p in body.mesh("sole_l").points:
        world = transforms.transform_points(body.skeleton.frame(p.bone), p.position)
        assert surface_residual(world, shapes) < 1e-6, p.name
    assert not [w for w in calibration.warnings if "sole" in w]


def test_rays_that_miss_leave_warnings_and_a_usable_profile():
    rig, mapping, cast, _, _ = build()

    def no_vertical_rays(origins, directions):
        hits, mask = cast(origins, directions)
        return hits, mask & ~(np.abs(directions[:, 2]) > 0.99)

    calibration = calibrate_avatar(rig, mapping, no_vertical_rays)
    warnings = "\n".join(calibration.warnings)
    assert "sole_l point heel_inner: the ray missed the mesh" in warnings
    assert "head_top: the ray up from the skull base missed" in warnings
    # Still a complete profile, which survives its own file format.
    text = dumps_profile(calibration.profile)
    assert dumps_profile(loads_profile(text, expect=AvatarProfile)) == text


def test_bone_frames_follow_the_project_conventions(calibrated):
    """+X of every non-hinge bone: the fingers' curl axis for hands and metacarpals (a positive
    turn curls toward the palm), the character's left for the trunk, head and feet, forward for
    the clavicles; the upper arm and the thigh share their hinge's axis."""
    calibration, _ = calibrated
    body = calibration.profile.body
    sk = body.skeleton
    for i, bone in enumerate(sk.topology.bones):
        x = sk.rest_frames[i, :3, 0]
        kind = bone.kind.value
        if kind in ("hand", "metacarpal"):
            curl = np.cross(x, sk.rest_frames[i, :3, 2])
            assert curl @ palm_outward_normal(body, bone.side) > 0.7, bone.name
        elif kind in ("pelvis", "spine", "head", "foot"):
            assert x[0] > 0.5, bone.name
        elif kind == "clavicle":
            assert x[1] < -0.5, bone.name
        elif kind == "upper_arm":
            assert x @ sk.frame(bone.name.replace("upperarm", "forearm"))[:3, 0] > 0.95
        elif kind == "thigh":
            assert x @ sk.frame(bone.name.replace("thigh", "shin"))[:3, 0] > 0.95


def test_a_finger_whose_rays_all_miss_is_an_error_and_is_left_out():
    rig, mapping, cast, _, _ = build()
    last = rig.index(mapping.bone_map["index_03_l"])
    a, b = rig.heads[last], rig.tails[last]

    def index_l_missing(origins, directions):
        """No hit for a ray starting near the left index's last phalanx or beyond its tip."""
        hits, mask = cast(origins, directions)
        t = np.clip((origins - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, None)
        near = np.linalg.norm(origins - (a + t[:, None] * (b - a)), axis=-1) < 0.01
        return hits, mask & ~near

    calibration = calibrate_avatar(rig, mapping, index_l_missing)
    assert len(calibration.errors) == 1 and "finger index l" in calibration.errors[0]
    body = calibration.profile.body
    assert "index_l" in {m.name for m in body.missing}
    bones = {c.bone for c in body.capsules}
    assert not bones & {"index_01_l", "index_02_l", "index_03_l"}
    assert {"index_01_r", "middle_03_l"} <= bones
    assert not [w for w in calibration.warnings if "fingertip" in w]
