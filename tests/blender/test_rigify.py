"""Retargeting onto a generated Rigify rig keys its controls (FK arms, legs, spine, neck, head,
fingers, ``torso`` for the root) and sets its IK/FK switches to FK: checked on the evaluated
mesh, whose hands land on the solver's hand targets at every scripted contact; the live writer
moves the same controls."""

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    open_avatar_file,
    stored_avatar_profile,
)
from selfcontact_retarget.blender.batch import retarget_file  # noqa: E402
from selfcontact_retarget.blender.control_rig import (  # noqa: E402
    ControlRigPoseWriter,
    control_rig_solver,
)
from selfcontact_retarget.blender.scene_arrays import (  # noqa: E402
    evaluated_meshes,
    matrix_array,
    skinned_meshes,
)
from selfcontact_retarget.core.formats.profiles import save_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import Take, TakeHeader, write_take  # noqa: E402
from selfcontact_retarget.core.model.pose import world_from_local  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402
from selfcontact_retarget.simulation.session import RATE  # noqa: E402

from .bake_support import AVATARS, _session  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]

RIGIFY = AVATARS / "mpfb_female_average_rigify.blend"
ARMATURE = "Human.rigify"
STEP = 6
"""The contact script at 15 Hz (every 6th frame of 90): every hold keeps 15 frames."""


def _contact_take() -> tuple[object, Take, list[tuple[str, int]]]:
    """The performer, the contact script every ``STEP`` frames, and each hold's middle frame
    (an index into the take) by contact name."""
    session = _session()
    rec = session.performance
    s = rec.streams
    keep = np.arange(0, len(rec.times), STEP)
    header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                        splays=s.splay_names, rate=RATE / STEP, metadata={"script": "contacts"})
    take = Take(header, rec.times[keep].copy(), s.poses[keep].copy(), s.pose_valid[keep].copy(),
                s.markers[keep].copy(), s.marker_valid[keep].copy(), s.curls[keep].copy(),
                s.splays[keep].copy(), np.zeros(len(keep), dtype=np.uint64))
    holds = [(c.name, int((c.hold_start + c.hold_end) // 2 // STEP)) for c in rec.contacts]
    return session.profile, take, holds


def _hand_vertices(mesh: bpy.types.Object, side: str) -> np.ndarray:
    """Indices of the vertices that move (nearly) rigidly with the hand of ``side``: weighted
    to its hand and palm bones (which hang from the hand, unkeyed) at 0.9 or more."""
    x = side.upper()
    groups = {g.index for g in mesh.vertex_groups
              if g.name == f"DEF-hand.{x}" or (g.name.startswith("DEF-palm.")
                                                and g.name.endswith(f".{x}"))}
    return np.array([v.index for v in mesh.data.vertices
                     if sum(g.weight for g in v.groups if g.group in groups) >= 0.9])


@pytest.fixture(scope="module")
def retargeted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rigify")
    user, take, holds = _contact_take()
    save_profile(user, tmp / "user.json")
    write_take(tmp / "contacts.take", take.header, take.frames())
    doc = retarget_file(tmp / "user.json", str(RIGIFY), tmp / "contacts.take",
                        tmp / "out.blend")
    return tmp, user, take, holds, doc


def test_the_evaluated_mesh_puts_the_hands_on_the_solver_targets_at_every_contact(retargeted):
    _, user, take, holds, doc = retargeted
    open_avatar_file(Path(doc["out"]))
    scene = bpy.context.scene
    armature = bpy.data.objects[ARMATURE]
    profile = stored_avatar_profile(armature)
    solved = build_solver(user, profile).solve(take)
    world = world_from_local(profile.body.skeleton, solved.local_quats, solved.root).frames
    rest_frames = profile.body.skeleton.rest_frames
    topo = profile.body.topology
    mesh = skinned_meshes(armature)[0]
    rest_world = np.array([mesh.matrix_world @ v.co for v in mesh.data.vertices])
    fps = scene.render.fps / scene.render.fps_base
    worst = {}
    for side in ("l", "r"):
        hand = topo.bone_index[f"hand_{side}"]
        vertices = _hand_vertices(mesh, side)
        assert len(vertices) > 50
        for name, k in holds:
            f = doc["frame_start"] + (take.times[k] - take.times[0]) * fps
            scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
            got = evaluated_meshes([mesh]).vertices[vertices].mean(axis=0)
            motion = world[k, hand] @ np.linalg.inv(rest_frames[hand])
            want = (rest_world[vertices] @ motion[:3, :3].T + motion[:3, 3]).mean(axis=0)
            worst[(name, side)] = float(np.linalg.norm(got - want))
    print("hand centroid error at the contacts, mm: median "
          f"{1000 * np.median(list(worst.values())):.2f}, max {1000 * max(worst.values()):.2f}")
    assert max(worst.values()) < 0.01, sorted(worst.items(), key=lambda kv: -kv[1])[:3]
    # the IK/FK switches play FK
    assert armature.pose.bones["upper_arm_parent.L"]["IK_FK"] == pytest.approx(1.0)


def test_the_take_keys_the_controls_not_the_deform_bones(retargeted):
    _, _, _, _, doc = retargeted
    open_avatar_file(Path(doc["out"]))
    action = bpy.data.actions[doc["action"]]
    bag = action.layers[0].strips[0].channelbag(action.slots[0])
    bones = {fc.data_path.split('"')[1] for fc in bag.fcurves}
    assert {"torso", "spine_fk.002", "neck", "head", "upper_arm_fk.L", "forearm_fk.R",
            "hand_fk.L", "thigh_fk.R", "f_index.02.L", "thumb.01.R"} <= bones
    assert not [b for b in bones if b.startswith(("DEF-", "ORG-", "MCH-"))]
    assert 'pose.bones["upper_arm_parent.R"]["IK_FK"]' in {fc.data_path for fc in bag.fcurves}


def test_live_writes_the_same_controls(retargeted):
    _, user, take, holds, doc = retargeted
    open_avatar_file(Path(doc["out"]))
    armature = bpy.data.objects[ARMATURE]
    armature.animation_data.action = None
    for track in armature.animation_data.nla_tracks:
        track.mute = True
    armature.pose.bones["upper_arm_parent.L"]["IK_FK"] = 0.0  # the rig as generated: IK
    profile = stored_avatar_profile(armature)
    solved = build_solver(user, profile).solve(take)
    writer = ControlRigPoseWriter(armature, control_rig_solver(armature, profile))
    assert armature.pose.bones["upper_arm_parent.L"]["IK_FK"] == pytest.approx(1.0)
    _, k = holds[0]
    writer(solved.local_quats[k], solved.root[k])
    world = world_from_local(profile.body.skeleton, solved.local_quats, solved.root).frames
    hand = profile.body.topology.bone_index["hand_l"]
    want = world[k, hand, :3, 3]
    evaluated = armature.evaluated_get(bpy.context.evaluated_depsgraph_get())
    a = matrix_array(armature.matrix_world)
    got = (a @ np.array(evaluated.pose.bones["DEF-hand.L"].matrix))[:3, 3]
    assert np.linalg.norm(got - want) < 1e-3
    writer.restore()
    assert armature.pose.bones["upper_arm_parent.L"]["IK_FK"] == pytest.approx(0.0)


def _apart_mm(meter, shown, world) -> np.ndarray:
    """How far (mm) the profile's skin at canonical world frames (F, B, 4, 4) is from the
    meshes Blender showed there (F, V, 3), per pose and skin vertex (one skinning of them all:
    the skin rig's cost is per call)."""
    return 1000.0 * np.linalg.norm(np.asarray(shown) - meter.vertices(world), axis=-1)


def test_the_skin_is_the_mesh_blender_shows_at_the_contacts_and_at_random_poses(retargeted):
    """The profile's skin (its B-bones and the bones Rigify's constraints drive included)
    against the evaluated mesh, each pose written to the controls as the live writer writes it:
    the contact script's holds, and seeded random poses with the pelvis turned and moved."""
    from selfcontact_retarget.calibration.avatar_skin import sample_poses
    from selfcontact_retarget.core.retarget.skin_metrics import SkinMeter

    _, user, take, holds, doc = retargeted
    open_avatar_file(Path(doc["out"]))
    armature = bpy.data.objects[ARMATURE]
    armature.animation_data.action = None
    for track in armature.animation_data.nla_tracks:
        track.mute = True
    profile = stored_avatar_profile(armature)
    skin = profile.skin
    assert skin.rig is not None and len(skin.rig.bbones) >= 20
    static = len(profile.body.topology.bones)
    assert not np.any((skin.skin.bones == static) & (skin.skin.weights > 0))
    skeleton = profile.body.skeleton
    solved = build_solver(user, profile).solve(take)
    world = world_from_local(skeleton, solved.local_quats, solved.root).frames
    quats, roots, random_world = sample_poses(skeleton, 4, seed=11, scale=0.7,
                                              root_motion=True)
    meter = SkinMeter(skin, profile.body.topology, skeleton.rest_frames)
    meshes = skinned_meshes(armature)
    writer = ControlRigPoseWriter(armature, control_rig_solver(armature, profile))
    rows = [k for _, k in holds]
    poses = {"holds": (solved.local_quats[rows], solved.root[rows], world[rows]),
             "random": (quats, roots, random_world)}
    figures = {}
    try:
        for name, (q, root, w) in poses.items():
            shown = []
            for k in range(len(q)):
                writer(q[k], root[k])
                shown.append(evaluated_meshes(meshes).vertices[skin.source_vertices])
            figures[name] = np.percentile(_apart_mm(meter, shown, w), [50, 95, 100])
    finally:
        writer.restore()
    for name in poses:
        print(f"Rigify skin against the shown mesh ({name}), mm: median "
              f"{figures[name][0]:.3f}, p95 {figures[name][1]:.3f}, max {figures[name][2]:.3f}")
    # four canonical bones per vertex had left 0.87 mm median, 20 mm p95 and 97 mm at worst
    # (the B-bones' twist over the upper arms and thighs, the spine's curve)
    assert figures["holds"][2] < 1.0 and figures["random"][2] < 1.0, figures


def test_the_baked_take_moves_the_skin_as_the_profile_says(retargeted):
    """The baked take played back: the profile's skin at the solved poses against the mesh
    Blender shows at the holds' times (what is left is the bake's: its reduced keys and
    their interpolation between frames)."""
    from selfcontact_retarget.core.retarget.skin_metrics import SkinMeter

    _, user, take, holds, doc = retargeted
    open_avatar_file(Path(doc["out"]))
    scene = bpy.context.scene
    armature = bpy.data.objects[ARMATURE]
    profile = stored_avatar_profile(armature)
    solved = build_solver(user, profile).solve(take)
    world = world_from_local(profile.body.skeleton, solved.local_quats, solved.root).frames
    meter = SkinMeter(profile.skin, profile.body.topology, profile.body.skeleton.rest_frames)
    meshes = skinned_meshes(armature)
    fps = scene.render.fps / scene.render.fps_base
    shown = []
    for _, k in holds:
        f = doc["frame_start"] + (take.times[k] - take.times[0]) * fps
        scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
        shown.append(evaluated_meshes(meshes).vertices[profile.skin.source_vertices])
    apart = _apart_mm(meter, shown, world[[k for _, k in holds]])
    median, p95, worst = np.percentile(apart, [50, 95, 100])
    print(f"Rigify skin against the baked take at the holds, mm: median {median:.2f}, p95 "
          f"{p95:.2f}, max {worst:.2f}")
    assert median < 1.0 and p95 < 3.0 and worst < 10.0, (median, p95, worst)
