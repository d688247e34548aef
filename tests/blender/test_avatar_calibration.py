"""Avatar calibration on the four bundled CC0 avatars, from .blend and from .glb: the rig preset
detected without help, crude-mesh points on the skin, capsule radii against the mean distance
from each bone axis to the mesh, flex axes that bend every hinge the anatomical way. Each of the
eight files is loaded and calibrated once for the whole module."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402
from mathutils.bvhtree import BVHTree  # noqa: E402

from selfcontact_retarget.blender.avatar_ops import calibrate_armature, open_avatar_file  # noqa: E402
from selfcontact_retarget.blender.scene_arrays import rest_pose, skinned_meshes  # noqa: E402
from selfcontact_retarget.core.formats.profiles import AvatarProfile  # noqa: E402
from selfcontact_retarget.core.geometry import transforms  # noqa: E402
from tests.core.bodies import palm_outward_normal  # noqa: E402

from .bake_support import AVATARS  # noqa: E402

pytestmark = pytest.mark.blender

STEMS = {
    "mpfb_child_game_engine": "mpfb",
    "mpfb_female_average_game_engine": "mpfb",
    "mpfb_male_short_heavy_game_engine": "mpfb",
    "mpfb_female_average_mixamo": "mixamo",
}
FILES = [f"{stem}{suffix}" for stem in STEMS for suffix in (".blend", ".glb")]


@dataclass
class Calibrated:
    file: str
    profile: AvatarProfile
    preset: str
    warnings: tuple
    tree: BVHTree  # the skin in its rest pose, built by Blender from the evaluated object


@pytest.fixture(scope="module")
def calibrated(registered):
    out = {}
    for name in FILES:
        open_avatar_file(AVATARS / name)
        armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
        calibration, mapping = calibrate_armature(armature)
        (mesh,) = skinned_meshes(armature)
        assert np.allclose(np.array(mesh.matrix_world), np.eye(4))
        with rest_pose(armature):
            tree = BVHTree.FromObject(mesh, bpy.context.evaluated_depsgraph_get())
        out[name] = Calibrated(name, calibration.profile, mapping.preset, calibration.warnings,
                               tree)
    return out


def world_point(body, point):
    return transforms.transform_points(body.skeleton.frame(point.bone), point.position)


@pytest.mark.parametrize("name", FILES)
def test_the_rig_preset_is_detected_without_help(calibrated, name):
    result = calibrated[name]
    assert result.preset == STEMS[Path(name).stem]
    topo = result.profile.body.topology
    assert (topo.vertebrae, topo.clavicle_vertebra, topo.fingers) == (4, 3, True)
    assert result.profile.rig.preset == result.preset
    assert not result.profile.body.missing


@pytest.mark.parametrize("name", FILES)
def test_every_crude_mesh_point_is_within_2_mm_of_the_skin(calibrated, name):
    result = calibrated[name]
    body = result.profile.body
    count = 0
    for mesh in body.meshes:
        for point in mesh.points:
            _, _, _, distance = result.tree.find_nearest(Vector(world_point(body, point)))
            assert distance < 0.002, f"{mesh.name}.{point.name}: {distance * 1000:.2f} mm"
            count += 1
    assert count == 14 + 6 + 2 * 6 + 2 * 5
    assert not [w for w in result.warnings if "missed" in w]


def mean_axis_distance(tree, head, tail, fraction, rays=72):
    """Mean distance from the axis point at ``fraction`` to the skin, over ``rays`` directions
    around the axis (rays that escape past 3 x the median, into another body part, are out)."""
    axis = tail - head
    a = axis / np.linalg.norm(axis)
    u = np.cross(a, [0.3, 0.5, 0.8])
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    origin = head + fraction * axis
    distances = []
    for theta in np.linspace(0.0, 2 * np.pi, rays, endpoint=False) + 0.01:
        d = np.cos(theta) * u + np.sin(theta) * v
        hit = tree.ray_cast(Vector(origin), Vector(d))[0]
        if hit is not None:
            distances.append(float((np.array(hit) - origin) @ d))
    distances = np.array(distances)
    return float(distances[distances < 3 * np.median(distances)].mean())


@pytest.mark.parametrize("name", FILES)
def test_capsule_radii_are_within_15_percent_of_the_mean_distance_to_the_skin(calibrated,
                                                                             name):
    result = calibrated[name]
    body = result.profile.body
    joints = body.skeleton.joint_positions()
    assert len(body.capsules) == 8 + 30
    worst = []
    for capsule in body.capsules:
        bone = body.topology.bone(capsule.name)
        head, tail = joints[bone.head], joints[bone.tail]
        fractions = (0.25, 0.4, 0.5, 0.6, 0.75)
        truth = np.mean([mean_axis_distance(result.tree, head, tail, f) for f in fractions])
        model = np.mean([capsule.radius_head + f * (capsule.radius_tail - capsule.radius_head)
                         for f in fractions])
        worst.append((abs(model / truth - 1), capsule.name))
    error, capsule = max(worst)
    assert error < 0.15, f"{capsule}: {100 * error:.1f} % off"


def flex_motion(body, bone_name, degrees=20.0):
    sk = body.skeleton
    i = sk.topology.bone_index[bone_name]
    frame = sk.rest_frames[i]
    head, z = frame[:3, 3], frame[:3, 2]
    tail = head + sk.lengths[i] * z
    rotation = transforms.axis_angle_matrix(frame[:3, 0], np.radians(degrees))
    return head + rotation @ (tail - head) - tail


@pytest.mark.parametrize("name", FILES)
def test_flex_axes_are_orthogonal_and_bend_each_hinge_the_anatomical_way(calibrated, name):
    body = calibrated[name].profile.body
    sk = body.skeleton
    joints = sk.joint_positions()
    forward, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    hinges = 0
    for i, bone in enumerate(sk.topology.bones):
        x, z = sk.rest_frames[i, :3, 0], sk.rest_frames[i, :3, 2]
        assert abs(x @ z) < 1e-9, bone.name
        if not bone.flexes:
            continue
        hinges += 1
        moved = flex_motion(body, bone.name)
        if bone.kind.value == "shin":
            assert moved @ forward < -0.05, f"{bone.name}: the foot must go backward"
        elif bone.kind.value == "forearm":
            assert moved @ forward > 0.02 and moved @ up > 0.02, \
                f"{bone.name}: the hand must come forward and up"
        elif bone.finger == "thumb":
            centre = world_point(body, body.mesh(f"palm_{bone.side}").point("centre"))
            tail = joints[bone.tail]
            assert np.linalg.norm(tail + moved - centre) < np.linalg.norm(tail - centre), \
                f"{bone.name}: the thumb must curl toward the palm"
        else:
            # These avatars stand in an A-pose with their palms toward the body.
            inward = np.array([-1.0 if bone.side == "l" else 1.0, 0.0, 0.0])
            palm_side = world_point(body, body.mesh(f"palm_{bone.side}").point("centre")) - \
                joints[f"middle_base_{bone.side}"]
            assert moved @ inward > 0, f"{bone.name}: the finger must curl toward the palm"
            assert moved @ palm_side > 0, f"{bone.name}: the finger must curl toward the palm"
    assert hinges == 2 + 2 + 30


def test_blend_and_glb_calibrate_alike(calibrated):
    """The same avatar from either format gives the same profile (glTF has no bone tails and
    splits vertices at seams; neither may matter)."""
    for stem in STEMS:
        a = calibrated[f"{stem}.blend"].profile.body
        b = calibrated[f"{stem}.glb"].profile.body
        np.testing.assert_allclose(a.skeleton.rest_frames, b.skeleton.rest_frames, atol=2e-4)
        for ca, cb in zip(a.capsules, b.capsules, strict=True):
            assert ca.radius_head == pytest.approx(cb.radius_head, abs=5e-4), ca.name
        for ma, mb in zip(a.meshes, b.meshes, strict=True):
            for pa, pb in zip(ma.points, mb.points, strict=True):
                np.testing.assert_allclose(pa.position, pb.position, atol=1e-3,
                                           err_msg=f"{stem} {ma.name}.{pa.name}")


def test_bodies_differ_as_the_avatars_do(calibrated):
    child = calibrated["mpfb_child_game_engine.blend"].profile
    woman = calibrated["mpfb_female_average_game_engine.blend"].profile
    heavy = calibrated["mpfb_male_short_heavy_game_engine.blend"].profile
    assert child.sacrum_height < heavy.sacrum_height < woman.sacrum_height
    waist = {p.name: p for p in heavy.body.mesh("torso").points}
    assert heavy.body.capsule("forearm_l").radius_tail > woman.body.capsule(
        "forearm_l").radius_tail
    # The heavy man's belly stands further forward of his spine than the woman's.
    def belly_depth(profile):
        body = profile.body
        p = world_point(body, body.mesh("torso").point("belly_centre_lower_l"))
        spine = body.skeleton.joint_positions()["spine_root"]
        return spine[1] - p[1]

    assert "belly_centre_lower_l" in waist
    assert belly_depth(heavy) > belly_depth(woman)


@pytest.mark.parametrize("name", FILES)
def test_crude_mesh_triangles_face_out_of_the_body(calibrated, name):
    """The torso's triangles face away from the spine, the jaw's away from the head, the
    palms' toward the palm side and the soles' toward the floor."""
    body = calibrated[name].profile.body
    joints = body.skeleton.joint_positions()
    spine_y = 0.5 * (joints["spine_root"][1] + joints["skull_base"][1])
    for mesh in body.meshes:
        pts = np.array([world_point(body, p) for p in mesh.points])
        for tri in mesh.triangles:
            a, b, c = pts[tri]
            normal = np.cross(b - a, c - a)
            centre = (a + b + c) / 3
            if mesh.name == "torso":
                inside = np.array([0.0, spine_y, centre[2]])
            elif mesh.name == "jaw":
                inside = joints["skull_base"] + np.array([0.0, 0.0, 0.05])
            elif mesh.name.startswith("palm"):
                side = mesh.name[-1]
                inside = 0.5 * (joints[f"wrist_{side}"] + joints[f"middle_base_{side}"])
            else:
                inside = centre + np.array([0.0, 0.0, 1.0])
            assert normal @ (centre - inside) > 0, f"{mesh.name} {tri}"


@pytest.mark.parametrize("name", FILES)
def test_non_hinge_bone_frames_follow_the_conventions(calibrated, name):
    body = calibrated[name].profile.body
    sk = body.skeleton
    for i, bone in enumerate(sk.topology.bones):
        x = sk.rest_frames[i, :3, 0]
        kind = bone.kind.value
        if kind in ("hand", "metacarpal"):
            # Anatomical whatever the rest pose: a positive turn about +X curls toward the palm.
            volar = palm_outward_normal(body, bone.side)
            curl = np.cross(x, sk.rest_frames[i, :3, 2])
            assert curl @ volar > 0.7, f"{bone.name}: +X curls it toward the palm"
        elif kind in ("upper_arm", "forearm"):
            assert x[0] < 0, f"{bone.name}: +X is the character's right"
        elif kind in ("pelvis", "spine", "head", "thigh", "shin", "foot"):
            assert x[0] > 0, f"{bone.name}: +X is the character's left"
        elif kind == "clavicle":
            assert x[1] < 0, f"{bone.name}: +X is forward"
