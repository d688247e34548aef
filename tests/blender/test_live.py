"""A live session headless: 300 ticks from the virtual performer write the same poses as a
batch solve of those frames, Esc-style cancel restores the starting pose, the raw stream is
recorded to a take and the result to an action, and a real sim:// source is polled."""

import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.bake import rig_pose_map  # noqa: E402
from selfcontact_retarget.blender.live_ops import active_run, start_live  # noqa: E402
from selfcontact_retarget.core.formats.take import read_take  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

from .bake_support import bases, calibrated, performance  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


@pytest.fixture(autouse=True)
def no_session_left():
    yield
    run = active_run()
    if run is not None:
        run.cancel()


def test_300_ticks_write_the_batch_poses_and_cancel_restores_the_start():
    user, take = performance()
    armature, profile = calibrated()
    armature.pose.bones["upperarm_l"].rotation_euler = (0.4, 0.1, 0.0)  # a starting pose
    bpy.context.view_layer.update()
    start = bases(armature)
    run = start_live(armature, user, "")
    pm = rig_pose_map(armature, profile)
    batch = build_solver(user, profile).solve(take)
    written = []
    for k, frame in enumerate(take.frames()):
        assert run.session.tick(frame)
        assert not run.session.tick(frame)  # the same frame again: nothing to do
        if k % 50 == 49:
            want = pm.basis_from_local(batch.local_quats[k], batch.root[k], start)
            written.append(np.abs(bases(armature) - want).max())
            # what the writer computes before Blender's float32: the rig map's bases
            chained = run.writer.chains.basis_from_local(batch.local_quats[k], batch.root[k])
            assert np.abs(chained - want).max() < 1e-9
    assert len(written) == 6 and max(written) < 1e-4
    status = run.status
    assert status.frames == 300 and status.solve_ms > 0 and status.rate_hz > 0
    assert not np.allclose(bases(armature), start, atol=1e-3)
    run.cancel()
    assert active_run() is None
    assert np.abs(bases(armature) - start).max() < 1e-6


def test_recording_the_stream_and_the_result_from_a_sim_source(tmp_path):
    user, _ = performance()
    armature, _ = calibrated()
    take_path = tmp_path / "live.take"
    run = start_live(armature, user, "sim://default?noise=none&script=contacts&speed=4",
                     record_take=str(take_path), record_action=True)
    with pytest.raises(ValueError, match="already running"):
        start_live(armature, user, "sim://default")
    deadline = time.monotonic() + 60.0
    while run.session.frames < 40 and time.monotonic() < deadline:
        run.session.tick()
        time.sleep(0.005)
    assert run.session.frames >= 40, run.status.source
    assert "streaming" in run.status.source
    bake = run.finish("live")
    assert active_run() is None
    assert bake is not None and bake.action in bpy.data.actions
    strips = [s.name for t in armature.animation_data.nla_tracks for s in t.strips]
    assert strips == ["live"]
    recorded = read_take(take_path)
    assert len(recorded) >= run.session.frames  # every published frame, not only those polled


def test_the_operator_refuses_an_uncalibrated_armature(tmp_path):
    from selfcontact_retarget.core.formats.profiles import save_profile

    user, _ = performance()
    path = tmp_path / "user.json"
    save_profile(user, path)
    data = bpy.data.armatures.new("Bare")
    bare = bpy.data.objects.new("Bare", data)
    bpy.context.scene.collection.objects.link(bare)
    with pytest.raises(RuntimeError, match="no avatar profile"):
        bpy.ops.selfcontact.live(armature_name="Bare", user_profile_path=str(path),
                                 source="sim://default")
    assert active_run() is None


def test_a_live_session_kept_out_of_the_skin_writes_the_batch_poses_kept_out():
    """Keep Out of Skin live: the session's solver keeps the hands out of the avatar's skin,
    and its ticks write what the batch solve with the keep-out gives (not the poses without)."""
    user, take = performance(frames=120)
    armature, profile = calibrated()
    start = bases(armature)
    run = start_live(armature, user, "", skin=True)
    assert run.session.solver.skin_kept_out
    pm = rig_pose_map(armature, profile)
    kept = build_solver(user, profile, skin=True).solve(take)
    plain = build_solver(user, profile).solve(take)
    apart = np.abs(kept.local_quats - plain.local_quats).max(axis=(1, 2))
    k = int(np.argmax(apart))
    assert apart[k] > 1e-3  # the keep-out moved this frame
    for i, frame in enumerate(take.frames()):
        run.session.tick(frame)
        if i == k:
            break
    want = pm.basis_from_local(kept.local_quats[k], kept.root[k], start)
    assert np.abs(bases(armature) - want).max() < 1e-4
    run.cancel()
