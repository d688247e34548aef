"""Takes on the timeline, read from the evaluated pose: the newest take plays over the earlier
ones (muted), muting it from the take list shows the one before; the list's other operators
(play, solo, rename, delete) by name; a 90 Hz take on
a 24 fps scene keys whole frames only, the poses slerped between the solver's samples (scipy's
Slerp the oracle), and the scene's range grows to hold the take (or is kept when asked)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.bake import bake_frames  # noqa: E402
from selfcontact_retarget.blender.overlay import posed_canonical_frames  # noqa: E402
from selfcontact_retarget.blender.scene_arrays import matrix_array  # noqa: E402
from selfcontact_retarget.blender.takes import take_tracks  # noqa: E402
from selfcontact_retarget.core.model.pose import world_from_local  # noqa: E402
from selfcontact_retarget.core.retarget.solver import AvatarFrames  # noqa: E402

from .bake_support import calibrated, pose_matrices, solved_on  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


@pytest.fixture(scope="module")
def solved_woman():
    _user, _take, profile, solved = solved_on()
    return profile, solved


def _reversed(frames: AvatarFrames) -> AvatarFrames:
    """Another take of the same length: the poses played backwards."""
    return AvatarFrames(frames.bone_names, frames.times, frames.local_quats[::-1].copy(),
                        frames.root[::-1].copy(), frames.held[::-1].copy())


def _worst(profile, armature, local_quats, root) -> float:
    """The largest difference between the armature's evaluated mapped bones and the canonical
    world frames of one pose."""
    got = posed_canonical_frames(profile, matrix_array(armature.matrix_world),
                                 pose_matrices(armature))
    want = world_from_local(profile.body.skeleton, local_quats, root).frames
    names = profile.body.topology.bone_names
    mapped = [i for i, b in enumerate(names) if b in profile.rig.bone_map]
    return float(np.abs(got[mapped] - want[mapped]).max())


def _set_fps(scene, fps):
    scene.render.fps, scene.render.fps_base = fps, 1.0


def test_the_newest_take_plays_and_muting_it_shows_the_one_before(solved_woman):
    profile, solved = solved_woman
    armature, _ = calibrated()
    scene = bpy.context.scene
    _set_fps(scene, 30)  # 90 Hz samples on every third: the solver's own poses are the oracle
    scene.frame_start, scene.frame_end = 1, 10
    older = bake_frames(armature, profile, solved, "older")
    newer = bake_frames(armature, profile, _reversed(solved), "newer")
    tracks = armature.animation_data.nla_tracks
    assert [t.name for t in take_tracks(armature)] == ["older", "newer"]
    assert tracks[-1].name == "newer" and not tracks["newer"].mute and tracks["older"].mute
    assert all(s.extrapolation == "NOTHING" for t in tracks for s in t.strips)
    assert scene.frame_end >= newer.frame_end == older.frame_end == 1 + 299 // 3 + 1
    n, sample = 1 + 40, 120
    scene.frame_set(n)
    assert _worst(profile, armature, solved.local_quats[-1 - sample],
                  solved.root[-1 - sample]) < 1e-4
    # muting the newest from the take list plays the one before it
    assert bpy.ops.selfcontact.take_mute(armature_name=armature.name, take="newer") == \
        {"FINISHED"}
    assert tracks["newer"].mute and not tracks["older"].mute
    scene.frame_set(n)
    assert _worst(profile, armature, solved.local_quats[sample], solved.root[sample]) < 1e-4

    # the list's operators, by name, as the panel's buttons run them
    assert bpy.ops.selfcontact.take_play(armature_name=armature.name, take="newer") == \
        {"FINISHED"}
    scene.frame_set(n)
    assert tracks["older"].mute and not tracks["newer"].mute
    assert _worst(profile, armature, solved.local_quats[-1 - sample],
                  solved.root[-1 - sample]) < 1e-4
    assert bpy.ops.selfcontact.take_solo(armature_name=armature.name, take="older") == \
        {"FINISHED"}
    scene.frame_set(n)
    assert _worst(profile, armature, solved.local_quats[sample], solved.root[sample]) < 1e-4
    bpy.ops.selfcontact.take_solo(armature_name=armature.name, take="older")
    assert bpy.ops.selfcontact.take_rename(armature_name=armature.name, take="older",
                                           new_name="first try") == {"FINISHED"}
    assert [t.name for t in take_tracks(armature)] == ["first try", "newer"]
    with pytest.raises(RuntimeError, match="no take named 'older'"):
        bpy.ops.selfcontact.take_play(armature_name=armature.name, take="older")
    with pytest.raises(RuntimeError, match="already has an NLA track named 'newer'"):
        bpy.ops.selfcontact.take_rename(armature_name=armature.name, take="first try",
                                        new_name="newer")
    action = newer.action
    assert bpy.ops.selfcontact.take_delete(armature_name=armature.name, take="newer") == \
        {"FINISHED"}
    assert [t.name for t in take_tracks(armature)] == ["first try"]
    assert action not in bpy.data.actions and older.action in bpy.data.actions


def test_a_90_hz_take_on_a_24_fps_scene_keys_whole_frames(solved_woman):
    profile, solved = solved_woman
    armature, _ = calibrated()
    scene = bpy.context.scene
    _set_fps(scene, 24)
    scene.frame_start, scene.frame_end = 1, 20
    bake = bake_frames(armature, profile, solved, "clap")
    action = bpy.data.actions[bake.action]
    bag = action.layers[0].strips[0].channelbag(action.slots[0])
    frames = np.concatenate([[k.co[0] for k in fc.keyframe_points] for fc in bag.fcurves])
    assert np.all(frames == np.round(frames))
    seconds = solved.times[-1] - solved.times[0]  # 299 / 90 s
    assert bake.frame_end == 1 + np.ceil(seconds * 24) and scene.frame_end >= bake.frame_end
    assert scene.frame_start == 1
    # a frame between two samples: every bone slerped (scipy), the root interpolated
    k = 31  # 31 / 24 s = sample 116.25
    u = k / 24 * 90 - 116
    pair = Rotation.from_quat(np.roll(solved.local_quats[116:118], -1, axis=-1)
                              .transpose(1, 0, 2).reshape(-1, 4))
    want = np.stack([Slerp([0, 1], pair[2 * b:2 * b + 2])(u).as_quat()
                     for b in range(solved.local_quats.shape[1])])
    root = (1 - u) * solved.root[116] + u * solved.root[117]
    scene.frame_set(1 + k)
    assert _worst(profile, armature, np.roll(want, 1, axis=-1), root) < 1e-4

    kept = bake_frames(armature, profile, solved, "kept", resample=False,
                       keep_frame_range=True)
    assert kept.frame_end == pytest.approx(1 + seconds * 24)  # the samples' own sub-frames
    assert scene.frame_end == bake.frame_end  # kept as it was
