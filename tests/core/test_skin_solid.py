"""The skin solid (core/retarget/skin_solid.py): balls fitted inside analytic skins, their
kernels against the numpy reference (tests/core/reference/skin_solid.py), and the solver keeping
a hand and a forearm out of a skin its elements do not know about, measured on that skin by the
quality report's winding numbers."""

import dataclasses
import itertools

import numpy as np
import pytest

from selfcontact_retarget.core.formats.avatar_skin import AvatarSkin
from selfcontact_retarget.core.formats.profiles import AvatarProfile
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.geometry.skin import Skin
from selfcontact_retarget.core.model.humanoid import SIDES
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.skin_regions import REGION_INDEX, REGIONS, region_limbs
from selfcontact_retarget.core.retarget import skin_solid
from selfcontact_retarget.core.retarget.skin_metrics import SkinMeter
from selfcontact_retarget.core.retarget.skin_solid import (
    CARRY_TIME,
    PASSES,
    POLE_REACH,
    RESUME_GAP,
    RESUME_JUMP,
    SKIN_SINK,
    SWING_CHANGE_COST,
    SWING_RATE,
    SWIVEL_TRIES,
    TOUCH_COST,
    TOUCH_END,
    TOUCH_REACH,
    SkinSolid,
    rigid_arms,
    vertex_normals,
)
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from tests.core.meshes import _rings, uv_sphere
from tests.core.reference import skin_solid as reference
from tests.core.test_solver_fixtures import avatar_profile, performer, tracker_arrays

RNG = np.random.default_rng(5)


def _part(vertices, triangles, bone: int, region: str):
    return vertices, triangles, bone, REGION_INDEX[region]


def _skin(parts) -> AvatarSkin:
    """One skin of rigid parts (vertices (V, 3), triangles, bone, region), each on one bone."""
    rest, tri, bones, labels, count = [], [], [], [], 0
    for v, t, bone, region in parts:
        rest.append(v)
        tri.append(t + count)
        bones.append(np.full(len(v), bone))
        labels.append(np.full(len(v), region))
        count += len(v)
    influence = np.zeros((count, 4), dtype=np.int64)
    influence[:, 0] = np.concatenate(bones)
    weights = np.zeros((count, 4))
    weights[:, 0] = 1.0
    skin = Skin(np.concatenate(rest), influence, weights, np.concatenate(tri),
                np.concatenate(labels))
    return AvatarSkin(skin, influence[:, 0], np.arange(count))


def _along(body, bone: str, radius: float):
    """A closed tube (vertices (V, 3), triangles) round bone ``bone`` of ``body`` in rest, from
    joint to joint with round ends, a ring of vertices every centimetre or so along it (the
    skin measure takes vertices)."""
    b = body.topology.bone_index[bone]
    length = float(body.skeleton.lengths[b])
    polar = np.linspace(np.pi, np.pi / 2, 5)
    cap = [(radius * np.sin(a), radius * np.cos(a)) for a in polar]
    middle = [(radius, z) for z in np.linspace(0.0, length, max(3, int(length / 0.01)))[1:-1]]
    top = [(r, length - z) for r, z in reversed(cap)]
    v, t = _rings(cap + middle + top, 16)
    v[0, :2] = v[-1, :2] = 0.0
    frame = body.skeleton.rest_frames[b]
    return v @ frame[:3, :3].T + frame[:3, 3], t


@pytest.fixture(scope="module")
def user_and_offsets():
    return performer(np.random.default_rng(8))


def test_the_balls_of_a_sphere_are_the_sphere(user_and_offsets):
    user, _ = user_and_offsets
    body = user.body
    pelvis = body.topology.bone_index["pelvis"]
    v, t = uv_sphere(0.1, centre=(0.0, 0.3, 1.0), rings=24, segments=32)
    solid = SkinSolid.of(_skin([_part(v, t, pelvis, "torso")]), body.topology,
                         body.skeleton.rest_frames)
    # every ball lies inside the sphere (a vertex normal off the radius shrinks its ball),
    # and most are the sphere itself
    inner = 0.1 - np.linalg.norm(solid.centres - [0.0, 0.3, 1.0], axis=-1)
    assert np.all(solid.radii <= inner + 1e-4)  # (between vertices, by their sag)
    assert np.mean(solid.radii > 0.098) > 0.25
    posed = solid.at(body.skeleton.rest_frames[None])
    groups = solid.groups_for("l", False)
    points = np.array([[[0.0, 0.3, 1.0 + 0.05], [0.03, 0.3, 1.0], [0.0, 0.45, 1.0]]])
    depth, way = posed.depths(points, groups)
    np.testing.assert_allclose(depth[0], [0.05, 0.07, 0.0], atol=0.003)
    np.testing.assert_allclose(way[0, :2], [[0, 0, 1], [1, 0, 0]], atol=0.05)
    out = posed.pushed_out(points, np.full((1, 3), SKIN_SINK), groups)
    np.testing.assert_allclose(np.linalg.norm(out[0] - [0.0, 0.3, 1.0], axis=-1),
                               [0.1 - SKIN_SINK, 0.1 - SKIN_SINK, 0.15], atol=0.003)


def test_vertex_normals_of_a_sphere_point_out():
    v, t = uv_sphere(1.0, rings=12, segments=16)
    n = vertex_normals(v, t)
    np.testing.assert_allclose(np.einsum("vi,vi->v", n, v), 1.0, atol=0.02)


def test_the_kernels_agree_with_the_numpy_reference():
    rest = RNG.normal(size=(60, 3)) * 0.1
    normals = RNG.normal(size=(60, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    samples = np.arange(0, 60, 3, dtype=np.int64)
    radii = np.empty(len(samples))
    skin_solid.kernels.shrinking_radii_kernel(rest, np.ascontiguousarray(normals), samples,
                                              0.15, radii)
    np.testing.assert_allclose(radii, reference.shrinking_radii(rest, normals, samples, 0.15),
                               atol=1e-12)
    n, b, f = 40, 5, 3
    centres = RNG.normal(size=(n, 3)) * 0.1
    starts = np.array([0, 7, 20, 31, n], dtype=np.int64)
    group_bones = np.array([1, 4, 0, 2], dtype=np.int64)
    ball_radii = 0.03 + 0.05 * RNG.random(n)
    rest_centre = np.stack([centres[a:z].mean(axis=0) for a, z in itertools.pairwise(starts)])
    reach = np.array([(np.linalg.norm(centres[a:z] - c, axis=1) + ball_radii[a:z]).max()
                      for a, z, c in zip(starts[:-1], starts[1:], rest_centre, strict=True)])
    matrices = np.tile(np.eye(4), (f, b, 1, 1))
    matrices[..., :3, :3] = tf.axis_angle_matrix(tf.normalized(RNG.normal(size=(f, b, 3))),
                                                 RNG.random((f, b)))
    matrices[..., :3, 3] = RNG.normal(size=(f, b, 3)) * 0.02
    # the bones' motions from their rest (the last bone, static, by the identity)
    frames = RNG.normal(size=(f, b - 1, 4, 4))
    rest_inverse = RNG.normal(size=(b - 1, 4, 4))
    motions = np.empty((f, b, 4, 4))
    gc, gr = np.empty((f, 4, 3)), np.empty((f, 4))
    skin_solid.kernels.pose_groups_kernel(rest_centre, group_bones, reach, frames, rest_inverse,
                                          motions, gc, gr)
    np.testing.assert_allclose(motions, reference.bone_motions(frames, rest_inverse),
                               atol=1e-12)
    # bones at rest moved by ``matrices`` (the static one, group 1's, not at all)
    frames = np.ascontiguousarray(matrices[:, :-1])
    rest_inverse = np.ascontiguousarray(np.broadcast_to(np.eye(4), (b - 1, 4, 4)))
    matrices[:, -1] = np.eye(4)
    skin_solid.kernels.pose_groups_kernel(rest_centre, group_bones, reach, frames, rest_inverse,
                                          motions, gc, gr)
    want_centres, want_gc, want_gr = reference.placed_balls(centres, group_bones, starts,
                                                           rest_centre, reach, matrices)
    np.testing.assert_allclose(gc, want_gc, atol=1e-12)
    np.testing.assert_allclose(gr, want_gr, atol=1e-12)

    def lazy():
        """The balls to be placed as the queries come near (a fresh set each kernel)."""
        return (centres, group_bones, matrices, np.zeros((f, 4), dtype=np.bool_))

    placed = np.empty((f, n, 3))
    skin_solid.kernels.place_balls_kernel(starts, placed, lazy())
    np.testing.assert_allclose(placed, want_centres, atol=1e-12)
    groups = np.array([0, 2, 3], dtype=np.int64)

    def balls():
        return (np.empty((f, n, 3)), ball_radii, starts, gc, gr, lazy(), groups)

    points = RNG.normal(size=(f, 25, 3)) * 0.1
    depth, way = np.empty((f, 25)), np.empty((f, 25, 3))
    skin_solid.kernels.deepest_kernel(points, *balls(), depth, way)
    want_depth, want_way = reference.deepest(points, want_centres, ball_radii, starts, groups)
    assert (depth > 0).sum() > 10
    np.testing.assert_allclose(depth, want_depth, atol=1e-12)
    np.testing.assert_allclose(way, want_way, atol=1e-12)
    allowed = np.full((f, 25), 0.002)
    out = np.empty(points.shape)
    for start, carry in ((np.zeros((25, 3)), np.zeros(f)),
                         (RNG.normal(size=(25, 3)) * 0.01, np.array([0.9, 0.5, 1.0]))):
        skin_solid.kernels.pushed_out_kernel(points, allowed, *balls(), PASSES, start, carry,
                                             out)
        np.testing.assert_allclose(out, reference.pushed_out(
            points, allowed, want_centres, ball_radii, starts, groups, PASSES, start, carry),
            atol=1e-12)
    local = RNG.normal(size=(6, 3)) * 0.02
    rotations = tf.axis_angle_matrix(tf.normalized(RNG.normal(size=(f, 3))), RNG.random(f))
    origins = RNG.normal(size=(f, 3)) * 0.05
    shift = np.empty((f, 3))
    farthest = np.array([0.1, 0.02, 0.3])
    # afresh each frame, and from a share of the frame before's shift
    for start, carry in ((np.zeros(3), np.zeros(f)),
                         (np.array([0.01, -0.02, 0.005]), np.array([0.9, 0.5, 1.0]))):
        skin_solid.kernels.rigid_shift_kernel(local, rotations, origins, 0.002, *balls(),
                                              PASSES, farthest, start, carry, shift)
        np.testing.assert_allclose(shift, reference.rigid_shift(
            local, rotations, origins, 0.002, want_centres, ball_radii, starts, groups, PASSES,
            farthest, start, carry), atol=1e-12)
        assert np.any(np.linalg.norm(shift, axis=-1) > 0.01)
    # a carried shift that is not finite (a frame before that was not) starts afresh
    afresh = shift.copy()
    skin_solid.kernels.rigid_shift_kernel(local, rotations, origins, 0.002, *balls(), PASSES,
                                          farthest, np.zeros(3), np.zeros(f), afresh)
    skin_solid.kernels.rigid_shift_kernel(local, rotations, origins, 0.002, *balls(), PASSES,
                                          farthest, np.array([np.nan, 0.0, 0.0]),
                                          np.array([0.9, 0.0, 0.0]), shift)
    np.testing.assert_array_equal(shift, afresh)


def test_fresh_starts_agree_with_the_numpy_reference():
    # frames at 90 a second but one 0.3 s late, one back in time, one not finite, one whose
    # hand jumps 0.2 m: those start afresh, the rest go on from the frame before
    times = np.arange(10) / 90.0
    times[4:] += 0.3
    times[6] = times[5] - 0.01
    times[8] = np.nan
    origins = RNG.normal(size=(10, 3)) * 0.005
    origins[2] += 0.2
    for known, last_time in ((False, np.nan), (True, -1.0 / 90.0), (True, -1.0)):
        share, step = np.empty(10), np.empty(10)
        args = (times, last_time, known, origins, np.zeros(3), RESUME_GAP, RESUME_JUMP,
                CARRY_TIME, SWING_RATE)
        skin_solid.kernels.fresh_starts_kernel(*args, share, step)
        want_share, want_step = reference.fresh_starts(*args)
        np.testing.assert_allclose(share, want_share, atol=1e-15)
        np.testing.assert_allclose(step, want_step, atol=1e-15)
        fresh = [0, 2, 3, 4, 6, 8, 9] if last_time != -1.0 / 90.0 else [2, 3, 4, 6, 8, 9]
        np.testing.assert_array_equal(np.flatnonzero(share == 0.0), fresh)
        np.testing.assert_array_equal(np.isinf(step), share == 0.0)
        np.testing.assert_allclose(share[1], np.exp(-1.0 / 90.0 / CARRY_TIME))


def _with_skin(user, parts) -> AvatarProfile:
    profile = avatar_profile(user.body)
    return AvatarProfile(profile.body, profile.rig, profile.sacrum_height,
                         skin=_skin(parts))


def _arm_parts(body, side: str):
    index = body.topology.bone_index
    return [_part(*_along(body, f"forearm_{side}", 0.03), index[f"forearm_{side}"],
                  f"forearm_{side}"),
            _part(*_along(body, f"hand_{side}", 0.02), index[f"hand_{side}"], f"hand_{side}")]


def _turned(frames: np.ndarray, bones: list[int], centre: np.ndarray, rotation: np.ndarray
            ) -> None:
    """``frames`` (B, 4, 4) of ``bones`` turned by ``rotation`` (3, 3) about ``centre``, in
    place (the bones as one rigid subtree)."""
    turn = np.eye(4)
    turn[:3, :3] = rotation
    turn[:3, 3] = centre - rotation @ centre
    frames[bones] = turn @ frames[bones]


def _arm_in(user, angle: float, bend: float = 0.0, frames: int = 2) -> BodyPose:
    """The performer at rest but for its left arm turned ``angle`` radians toward the body
    about the front-back axis through its shoulder, its elbow flexed by ``bend`` radians
    about its hinge, as a take of ``frames`` frames."""
    skeleton, topo = user.body.skeleton, user.body.topology
    moved = skeleton.rest_frames.copy()
    arm = [k for k, name in enumerate(topo.bone_names) if name.endswith("_l") and any(
        part in name for part in ("upperarm", "forearm", "hand", "thumb", "index", "middle",
                                  "ring", "pinky"))]
    below = [k for k in arm if not topo.bone_names[k].startswith("upperarm")]
    elbow = topo.bone_index["forearm_l"]
    _turned(moved, below, moved[elbow, :3, 3].copy(),
            tf.axis_angle_matrix(moved[elbow, :3, 0], bend))
    c, s_ = np.cos(angle), np.sin(angle)
    _turned(moved, arm, moved[topo.bone_index["upperarm_l"], :3, 3].copy(),
            np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]]))
    return BodyPose(topo, np.broadcast_to(moved, (frames, *moved.shape)).copy(),
                    np.broadcast_to(skeleton.lengths, (frames, len(skeleton.lengths))).copy())


def _both_ways(user, offsets, pose: BodyPose, blob) -> tuple:
    """The avatar (the performer's own body) with a skin of ``blob`` (a mesh on the pelvis
    the elements do not know) and both arms, and the solves of ``pose`` without the skin solid
    and with it (their details)."""
    body = user.body
    parts = [_part(*blob, body.topology.bone_index["pelvis"], "torso"),
             *_arm_parts(body, "l"), *_arm_parts(body, "r")]
    profile = _with_skin(user, parts)
    take = tracker_arrays(pose, offsets)
    _, [elements] = RetargetSolver(user, profile, skin=False).solve_with_detail(take)
    _, [kept] = RetargetSolver(user, profile, skin=True).solve_with_detail(take)
    return profile, elements, kept


def _deepest_on_skin(profile: AvatarProfile, frames: np.ndarray) -> float:
    meter = SkinMeter(profile.skin, profile.body.topology, profile.body.skeleton.rest_frames)
    return max(meter.measure_frame(meter.vertices(f), [])[1] for f in frames)


ANGLE = np.radians(12.0)


def test_a_hand_is_carried_out_of_a_hip_the_elements_do_not_know(user_and_offsets):
    # A round hip in the avatar's skin (on the pelvis) where the performer's free left hand
    # comes as its arm swings in (clear of it at rest): the elements put the hand inside it,
    # the skin solid carries it out.
    user, offsets = user_and_offsets
    body = user.body
    pose = _arm_in(user, ANGLE)
    hand = body.topology.bone_index["hand_l"]
    wrist = pose.frames[0, hand, :3, 3]
    middle = wrist + 0.5 * body.skeleton.lengths[hand] * pose.frames[0, hand, :3, 2]
    hip = uv_sphere(0.06, centre=middle + np.array([-0.05, 0.0, 0.0]), rings=16, segments=24)
    profile, elements, kept = _both_ways(user, offsets, pose, hip)
    assert _deepest_on_skin(profile, elements.avatar.frames) > 0.02
    assert _deepest_on_skin(profile, kept.avatar.frames) < SKIN_SINK + 0.003
    # carried out, not flung
    moved = np.linalg.norm(kept.avatar.frames[:, hand, :3, 3] - wrist, axis=-1)
    assert np.all(moved < 0.06)
    # the other arm, free of it, stays (but for its targets' small weights on this arm)
    r = body.topology.bone_index["hand_r"]
    np.testing.assert_allclose(kept.avatar.frames[:, r, :3, 3],
                               elements.avatar.frames[:, r, :3, 3], atol=0.002)


def _bent_arm_and_bulge(user, frames: int = 2) -> tuple[BodyPose, tuple]:
    """The performer's left elbow flexed 50 degrees, and a ball mesh 5 cm in radius 5 cm
    inward of its forearm's middle (which it overlaps by 3 cm), clear of the hand."""
    pose = _arm_in(user, 0.0, bend=np.radians(50.0), frames=frames)
    index = user.body.topology.bone_index
    elbow = pose.frames[0, index["forearm_l"], :3, 3]
    wrist = pose.frames[0, index["hand_l"], :3, 3]
    centre = 0.5 * (elbow + wrist) + np.array([-0.05, 0.0, 0.0])
    return pose, uv_sphere(0.05, centre=centre, rings=16, segments=24)


def test_a_forearm_swings_out_of_a_flank_the_elements_do_not_know(user_and_offsets):
    # A bulge in the skin beside the middle of the bent left forearm, clear of the hand:
    # the elbow swings about the shoulder-wrist axis until the forearm is out, the hand stays.
    user, offsets = user_and_offsets
    body = user.body
    pose, bulge = _bent_arm_and_bulge(user)
    profile, elements, kept = _both_ways(user, offsets, pose, bulge)
    assert _deepest_on_skin(profile, elements.avatar.frames) > 0.02
    # (the forearm is tested at samples 2.5 cm apart, and the balls sag between vertices)
    assert _deepest_on_skin(profile, kept.avatar.frames) < SKIN_SINK + 0.006
    hand = body.topology.bone_index["hand_l"]
    np.testing.assert_allclose(kept.avatar.frames[:, hand, :3, 3],
                               elements.avatar.frames[:, hand, :3, 3], atol=0.005)


def test_forearm_poles_agree_with_the_numpy_reference(user_and_offsets):
    user, _ = user_and_offsets
    body = user.body
    index = body.topology.bone_index
    pose, bulge = _bent_arm_and_bulge(user, frames=4)
    frames = pose.frames
    solid = SkinSolid.of(_skin([_part(*bulge, index["pelvis"], "torso"),
                                *_arm_parts(body, "l")]), body.topology,
                         body.skeleton.rest_frames)
    posed = solid.at(frames)
    rot = np.ascontiguousarray(frames[..., :3, :3])
    root = np.ascontiguousarray(frames[:, index["upperarm_l"], :3, 3])
    held = np.array([False, True, False, False])  # frame 1's forearm lies along something
    pinned = np.array([False, False, True, False])  # frame 2's elbow touches at a point
    touched = np.full(4, REGION_INDEX["torso"])  # (the bulge is the torso's)
    lengths = body.skeleton.lengths
    upper = index["upperarm_l"]
    args = (rot, root, upper, index["forearm_l"], float(lengths[upper]),
            float(lengths[index["forearm_l"]]))
    groups = solid.groups_for("l", False)

    def both(start: float, step: np.ndarray | None):
        got = posed.forearm_poles(*args, "l", groups, held, pinned, touched, start, step)
        want = reference.forearm_poles(
            *args, solid.forearm_local[SIDES.index("l")], SKIN_SINK, SWIVEL_TRIES, POLE_REACH,
            held, pinned, TOUCH_REACH, TOUCH_END, TOUCH_COST, start,
            np.full(4, np.inf) if step is None else step, touched, SWING_CHANGE_COST,
            posed.placed_centres(), solid.radii, solid.starts, groups, solid.group_limbs)
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_allclose(got[0][got[1]], want[0][got[1]], atol=1e-9)
        np.testing.assert_allclose(got[2], want[2], atol=1e-12)
        return got

    # free to turn: a swing where the forearm sinks, none where the arm is pinned
    _, moved, swing = both(0.0, None)
    np.testing.assert_array_equal(moved, [True, True, False, True])
    # the elbow along the bulge swings only as far as its forearm then lies on it, less than
    # a free one swings to leave it
    free = posed.forearm_poles(*args, "l", groups, np.zeros(4, bool), np.zeros(4, bool),
                               touched)[2]
    assert 0.0 < swing[1] < free[1]
    # from a swing the other way, by at most 0.1 radians a frame: the pinned arm turns back
    # only as fast, and the next frame turns on toward the aim
    _, moved, swing = both(-0.3, np.full(4, 0.1))
    np.testing.assert_allclose(np.abs(np.diff(swing, prepend=-0.3)), 0.1, atol=1e-12)
    np.testing.assert_allclose(swing[2], 0.0, atol=1e-12)  # (turned back by then)
    np.testing.assert_array_equal(moved, [True, True, False, True])
    # a swing before that is not finite starts afresh, as without one
    np.testing.assert_array_equal(both(np.nan, np.full(4, 0.1))[2],
                                  both(0.0, np.full(4, 0.1))[2])


def _arm_sweep(user, angles: np.ndarray, bend: float) -> BodyPose:
    """The performer as :func:`_arm_in` has it at each of ``angles`` (F,) in turn."""
    poses = [_arm_in(user, float(a), bend, frames=1) for a in angles]
    return BodyPose(poses[0].topology, np.concatenate([p.frames for p in poses]),
                    np.concatenate([p.lengths for p in poses]))


def test_a_forearm_swings_out_smoothly_as_it_moves_through_a_flank(user_and_offsets):
    # The bent left arm turned slowly (0.1 degree a frame) in toward a bulge beside its
    # forearm and out again: its elbow swings out of the bulge and back, its step from one
    # frame to the next held to what the swing's rate allows beyond the input's own step,
    # its second difference small, the forearm out of the bulge; frame by frame (live) and
    # in batches alike.
    user, offsets = user_and_offsets
    index = user.body.topology.bone_index
    bend = np.radians(50.0)
    sweep = np.radians(np.concatenate([np.linspace(-8.0, 4.0, 60), np.linspace(4.0, -8.0, 60)]))
    pose = _arm_sweep(user, sweep, bend)
    _, bulge = _bent_arm_and_bulge(user)
    parts = [_part(*bulge, index["pelvis"], "torso"), *_arm_parts(user.body, "l"),
             *_arm_parts(user.body, "r")]
    profile = _with_skin(user, parts)
    take = tracker_arrays(pose, offsets)
    _, plain = RetargetSolver(user, profile, skin=False).solve_with_detail(take)
    batch, kept = RetargetSolver(user, profile, skin=True).solve_with_detail(take)
    live = RetargetSolver(user, profile, skin=True, chunk=1).solve(take)
    np.testing.assert_allclose(live.local_quats, batch.local_quats, atol=1e-9)
    frames = np.concatenate([d.avatar.frames for d in kept])
    elbow = frames[:, index["forearm_l"], :3, 3]
    given = np.concatenate([d.avatar.frames for d in plain])[:, index["forearm_l"], :3, 3]
    swung = np.linalg.norm(elbow - given, axis=-1)
    assert swung.max() > 0.01  # it swings
    step = np.linalg.norm(np.diff(elbow, axis=0), axis=-1)
    own = np.linalg.norm(np.diff(given, axis=0), axis=-1)
    # the swing turns the elbow on a circle about the shoulder-wrist axis
    shoulder = frames[:, index["upperarm_l"], :3, 3]
    axis = tf.normalized(frames[:, index["hand_l"], :3, 3] - shoulder)
    offset = elbow - shoulder
    off = np.linalg.norm(offset - np.einsum("fi,fi->f", offset, axis)[:, None] * axis, axis=-1)
    turn = SWING_RATE / 90.0 * off.max()
    allowed = own + turn + 1e-4
    assert np.all(step <= allowed), float(np.max(step - allowed))
    second = np.linalg.norm(elbow[2:] - 2.0 * elbow[1:-1] + elbow[:-2], axis=-1)
    # (at most one frame's turn: the swing sets off from rest at its full rate)
    assert second.max() <= turn + 1e-3
    assert _deepest_on_skin(profile, frames[::10]) < SKIN_SINK + 0.008


def test_the_keep_out_starts_afresh_after_a_gap(user_and_offsets):
    # A frame that comes a second after the one before is solved as by a fresh solver: the
    # carry and swing of the frames before do not reach it.
    user, offsets = user_and_offsets
    _, bulge = _bent_arm_and_bulge(user)
    index = user.body.topology.bone_index
    profile = _with_skin(user, [_part(*bulge, index["pelvis"], "torso"),
                                *_arm_parts(user.body, "l"), *_arm_parts(user.body, "r")])
    sweep = np.radians(np.linspace(-8.0, 4.0, 12))
    pose = _arm_sweep(user, sweep, np.radians(50.0))
    times = np.arange(12) / 90.0
    times[-1] += 1.0
    solver = RetargetSolver(user, profile, skin=True, chunk=1)
    ended = solver.solve(tracker_arrays(pose, offsets, times))
    alone = RetargetSolver(user, profile, skin=True).solve(
        tracker_arrays(BodyPose(pose.topology, pose.frames[-1:], pose.lengths[-1:]), offsets,
                       times[-1:]))
    np.testing.assert_allclose(ended.local_quats[-1], alone.local_quats[0], atol=1e-9)


def test_region_limbs_name_a_limb_by_its_first_part():
    limbs = dict(zip(REGIONS, (REGIONS[i] for i in region_limbs()), strict=True))
    assert limbs["shin_l"] == limbs["foot_l"] == limbs["thigh_l"] == "thigh_l"
    assert limbs["fingers_r"] == limbs["forearm_r"] == "upperarm_r"
    assert limbs["torso"] == "torso" and limbs["head"] == "head"


@pytest.fixture(scope="module")
def arms_solver(user_and_offsets) -> RetargetSolver:
    """The keep-out solver onto the performer's own body with a skin of its two arms."""
    user, _ = user_and_offsets
    body = user.body
    profile = _with_skin(user, [*_arm_parts(body, "l"), *_arm_parts(body, "r")])
    return RetargetSolver(user, profile, skin=True)


def test_an_arm_is_pinned_where_the_other_hand_is_on_its_upper_arm(arms_solver):
    solver = arms_solver
    names = solver.ego.names
    distances = np.ones((3, len(solver.ego.targets), len(names)))
    tip = solver._avatar.fingers["r"].tip_targets[1]
    distances[0, tip, names.index("upperarm_l")] = 0.02  # within 3 cm
    distances[1, tip, names.index("upperarm_l")] = -0.01  # (inside counts by its size)
    distances[2, tip, names.index("forearm_l")] = 0.0  # on the forearm: free to swing
    np.testing.assert_array_equal(solver._hand_on_upper_arm(distances, "l", 3),
                                  [True, True, False])
    assert not solver._hand_on_upper_arm(distances, "r", 3).any()
    assert not solver._hand_on_upper_arm(None, "l", 3).any()


def test_an_elbow_touches_the_limb_of_its_nearest_element(arms_solver):
    solver = arms_solver
    names = solver.ego.names
    distances = np.ones((2, len(solver.ego.targets), len(names)))
    elbow = solver._avatar.limbs["r"][0].pole_target
    distances[0, elbow, names.index("thigh_l")] = 0.01
    distances[1, elbow, names.index("thigh_l")] = -0.02  # (inside: nearest by its size)
    distances[1, elbow, names.index("skull")] = 0.015
    touches = solver._elbow_touches(distances, "r")
    assert REGIONS[touches[0]] == "thigh_l"
    assert REGIONS[touches[1]] == "head"
    # the left elbow, as near to every element, takes one it may touch: never its own arm's
    assert REGIONS[solver._elbow_touches(distances, "l")[0]] != "upperarm_l"


def test_a_hand_is_not_kept_out_of_an_arm_its_balls_do_not_follow(user_and_offsets):
    # The solid's balls ride their heaviest canonical bones rigidly; a left arm whose skin a
    # B-bone segment (a palette column past the canonical motions) also moves is not where
    # they are, so the right hand is not kept out of it; the right arm, rigid, still counts.
    from selfcontact_retarget.core.model.skin_rig import SkinRig

    user, _ = user_and_offsets
    body = user.body
    skin = _skin([*_arm_parts(body, "l"), *_arm_parts(body, "r")])
    count = skin.skin.vertex_count
    columns = np.zeros((count, 2), dtype=np.int64)
    columns[:, 0] = skin.skin.bones[:, 0]
    weights = np.zeros((count, 2))
    weights[:, 0] = 1.0
    left = np.isin(skin.skin.labels, [REGION_INDEX["forearm_l"], REGION_INDEX["hand_l"]])
    columns[left, 1] = len(body.topology.bones) + 1  # (a B-bone segment's)
    weights[left] = 0.5
    bendy = dataclasses.replace(skin, rig=SkinRig.empty(np.eye(4)), columns=columns,
                                column_weights=weights)
    rigid, bent = (SkinSolid.of(k, body.topology, body.skeleton.rest_frames)
                   for k in (skin, bendy))
    np.testing.assert_array_equal(rigid_arms(bendy, body.topology), [False, True])
    np.testing.assert_array_equal(rigid.rigid_arms, [True, True])
    left_arm = np.flatnonzero(np.isin(rigid.group_regions, [REGION_INDEX["forearm_l"],
                                                            REGION_INDEX["hand_l"]]))
    right_arm = np.flatnonzero(np.isin(rigid.group_regions, [REGION_INDEX["forearm_r"],
                                                             REGION_INDEX["hand_r"]]))
    assert left_arm.size and right_arm.size
    assert np.isin(left_arm, rigid.groups_for("r", True)).all()
    assert not np.isin(left_arm, bent.groups_for("r", True)).any()
    assert np.isin(right_arm, bent.groups_for("l", True)).all()
