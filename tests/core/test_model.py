"""The canonical topology, the body model and forward kinematics."""

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.body_model import (
    BELLY_CENTRE,
    BELLY_CORNERS,
    MESH_LAYOUTS,
    TORSO,
    BodyModel,
    Capsule,
    belly_centre_from_corners,
    crude_mesh_from_world,
)
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, BoneKind, Topology
from selfcontact_retarget.core.model.pose import local_from_world, rest_pose, world_from_local
from tests.core.bodies import standing_body, standing_joints

RNG = np.random.default_rng(99)


def test_user_topology_is_complete() -> None:
    t = Topology()
    names = set(t.bone_names)
    assert len(t.spine_bone_names) == 12
    for side in SIDES:
        for base in ("clavicle", "upperarm", "forearm", "hand", "thigh", "shin", "foot"):
            assert f"{base}_{side}" in names
        for finger in FINGERS:
            for seg in ("metacarpal", "01", "02", "03"):
                assert f"{finger}_{seg}_{side}" in names
            assert f"{finger}_tip_{side}" in t.joint_names
    for joint in ("pelvis", "spine_root", "skull_base", "head_top", "shoulder_l", "elbow_r",
                  "wrist_l", "hip_r", "knee_l", "ankle_r", "toe_l"):
        assert joint in t.joint_names
    # parents come first and clavicles hang from the 5th vertebra
    for i, p in enumerate(t.parent_indices):
        assert p < i
    assert t.bone("clavicle_l").parent == "spine_05"
    assert t.bone("clavicle_l").head == "vertebra_05" == t.clavicle_root
    assert {s.tail for s in t.shortcut_bones} == {"hip_l", "hip_r", "vertebra_05", "skull_base"}


def test_avatar_topologies_vary_spine_and_fingers() -> None:
    short = Topology(vertebrae=3, clavicle_vertebra=3, fingers=False)
    assert short.spine_bone_names == ("spine_01", "spine_02", "spine_03")
    assert short.bone("spine_03").tail == "skull_base"
    assert not short.bones_of_kind(BoneKind.PHALANX)
    assert short.clavicle_root == "skull_base"
    assert len({s.name for s in short.shortcut_bones}) == 3
    with pytest.raises(ValueError, match="at least 1 vertebra"):
        Topology(vertebrae=0)
    with pytest.raises(ValueError, match="clavicle vertebra"):
        Topology(vertebrae=3, clavicle_vertebra=5)
    with pytest.raises(KeyError, match="not a bone"):
        short.bone("index_01_l")


def test_skeleton_from_joints_places_every_joint() -> None:
    t = Topology()
    joints = standing_joints(t)
    body = standing_body(t)
    rest = body.skeleton.joint_positions()
    for name, position in joints.items():
        np.testing.assert_allclose(rest[name], position, atol=1e-12)
    flex = body.flex_axes
    assert set(flex) == {b.name for b in t.bones if b.flexes}
    for name, axis in flex.items():
        z = body.skeleton.frame(name)[:3, 2]
        assert abs(np.dot(axis, z)) < 1e-12


def test_hinge_axes_bend_the_anatomical_way() -> None:
    body = standing_body()
    sk = body.skeleton
    # an elbow turned positively about its +X brings the hand forward (-Y) and up
    fore = sk.frame("forearm_l")
    bent = tf.axis_angle_matrix(fore[:3, 0], 0.5) @ fore[:3, 2]
    assert bent[1] < fore[1, 2] and bent[2] > fore[2, 2]
    shin = sk.frame("shin_r")
    bent = tf.axis_angle_matrix(shin[:3, 0], 0.5) @ shin[:3, 2]
    assert bent[1] > shin[1, 2]  # the foot goes backward (+Y)


def test_fk_identity_is_rest_and_round_trips_local_rotations() -> None:
    body = standing_body()
    sk = body.skeleton
    n = len(sk.topology.bones)
    ident = np.tile([1.0, 0, 0, 0], (n, 1))
    pose = world_from_local(sk, ident, sk.rest_frames[0, :3, 3])
    np.testing.assert_allclose(pose.frames, sk.rest_frames, atol=1e-12)
    q = tf.normalized(RNG.normal(size=(7, n, 4)))
    q *= np.sign(q[..., :1])
    root = RNG.normal(size=(7, 3))
    batch = world_from_local(sk, q, root)
    assert batch.frames.shape == (7, n, 4, 4)
    back_q, back_root = local_from_world(sk, batch)
    np.testing.assert_allclose(back_q, q, atol=1e-10)
    np.testing.assert_allclose(back_root, root, atol=1e-12)
    # the batch agrees with one frame at a time
    single = world_from_local(sk, q[3], root[3])
    np.testing.assert_allclose(single.frames, batch.frames[3], atol=1e-12)
    # bones stay rigid: every child's head sits at the parent's tail where they were joined
    fk_forearm = batch.joint("elbow_l")
    upper = batch.bone_frame("upperarm_l")
    np.testing.assert_allclose(fk_forearm, upper[:, :3, 3] + sk.lengths[
        sk.topology.bone_index["upperarm_l"]] * upper[:, :3, 2], atol=1e-12)


def test_pose_joint_positions_match_joint_lookup() -> None:
    pose = rest_pose(standing_body().skeleton)
    all_joints = pose.joint_positions()
    for k, name in enumerate(pose.topology.joint_names):
        np.testing.assert_allclose(all_joints[k], pose.joint(name))


def test_body_model_rejects_bad_elements() -> None:
    body = standing_body()
    with pytest.raises(ValueError, match="not a bone"):
        BodyModel(body.skeleton, (Capsule("ulna_l", 0.04, 0.03),))
    with pytest.raises(ValueError, match="positive finite"):
        BodyModel(body.skeleton, (Capsule("forearm_l", 0.04, float("nan")),))
    with pytest.raises(ValueError, match="unique"):
        BodyModel(body.skeleton, (Capsule("forearm_l", 0.04, 0.03),) * 2)


def test_mesh_layouts_and_belly_interpolation() -> None:
    assert len(TORSO.point_names) == 14
    assert set(MESH_LAYOUTS) == {"torso", "jaw", "palm_l", "palm_r", "sole_l", "sole_r"}
    assert len(MESH_LAYOUTS["jaw"].point_names) == 6
    for layout in MESH_LAYOUTS.values():
        used = {i for t in layout.triangles for i in t}
        assert used == set(range(len(layout.point_names))), layout.name
    corners = np.array([[-1.0, 0, 1], [1, 0, 1], [-1, 0, -1], [1, 0, -1]])
    centre = belly_centre_from_corners(corners)
    np.testing.assert_allclose(centre, [[-1 / 3, 0, 1 / 3], [1 / 3, 0, 1 / 3],
                                        [-1 / 3, 0, -1 / 3], [1 / 3, 0, -1 / 3]])
    assert TORSO.index(BELLY_CENTRE[0]) > TORSO.index(BELLY_CORNERS[-1])


def test_points_go_to_their_closest_bone_in_its_rest_frame() -> None:
    t = Topology()
    joints = standing_joints(t)
    skeleton = standing_body(t).skeleton
    spine = t.spine_bone_names
    for k, bone in enumerate(spine):
        head, tail = skeleton.joint_positions()[t.bone(bone).head], \
            skeleton.joint_positions()[t.bone(bone).tail]
        beside = 0.5 * (head + tail) + np.array([0.0, -0.12, 0.0])  # in front of its middle
        assert skeleton.closest_bone(beside, spine) == bone, k
    # Beyond the top of the spine, the last bone is the nearest (segments, not lines).
    above = joints["skull_base"] + np.array([0.0, 0.0, 0.5])
    assert skeleton.closest_bone(above, spine) == spine[-1]
    assert skeleton.closest_bone(above, ("thigh_l",)) == "thigh_l"
    layout = MESH_LAYOUTS["jaw"]
    world = {p: joints["skull_base"] + RNG.normal(scale=0.05, size=3) for p in layout.point_names}
    centre = joints["skull_base"]
    mesh = crude_mesh_from_world(skeleton, "jaw", world, ("head",), centre)
    assert [p.name for p in mesh.points] == list(layout.point_names)
    frame = skeleton.frame("head")
    for point in mesh.points:
        assert point.bone == "head"
        np.testing.assert_allclose(tf.transform_points(frame, point.position), world[point.name],
                                   atol=1e-12)
    positions = np.array([world[p] for p in layout.point_names])
    a, b, c = (positions[mesh.triangles[:, i]] for i in range(3))
    outward = np.sum(np.cross(b - a, c - a) * ((a + b + c) / 3 - centre), axis=-1)
    assert np.all(outward > 0)
