"""LiveSession without Blender: every new frame is solved and handed to the writer once, a
repeated frame costs nothing, the status counts, the kept result equals a batch solve, and a
recording needs a source and never overwrites a take."""

import numpy as np
import pytest

from selfcontact_retarget.core.formats.take import write_take
from selfcontact_retarget.production.live import LiveSession
from selfcontact_retarget.production.solving import build_solver

from .bake_support import performance, true_avatar


@pytest.fixture(scope="module")
def avatar():
    return true_avatar()


def test_ticks_solve_each_new_frame_once_and_keep_the_batch_result(avatar):
    user, take = performance()
    written = []
    session = LiveSession(build_solver(user, avatar), None,
                          lambda q, r: written.append((q.copy(), r.copy())), keep_result=True)
    session.start()
    frames = list(take.frames())[:60]
    for frame in frames:
        assert session.tick(frame)
        assert not session.tick(frame)
    assert not session.tick()  # no source, no frame: nothing to do
    assert len(written) == 60 and session.status.frames == 60
    batch = build_solver(user, avatar).solve(take)
    result = session.result()
    assert np.allclose(result.local_quats, batch.local_quats[:60], atol=1e-9)
    assert np.allclose(result.root, batch.root[:60], atol=1e-9)
    assert np.allclose(written[-1][0], batch.local_quats[59], atol=1e-9)
    assert session.status.solve_ms > 0 and "no source" in session.status.source
    session.stop()


def test_recording_needs_a_source_and_a_new_file(avatar, tmp_path):
    user, take = performance()
    solver = build_solver(user, avatar)
    with pytest.raises(ValueError, match="needs a source"):
        LiveSession(solver, None, lambda q, r: None, record_take=tmp_path / "a.take")
    existing = tmp_path / "b.take"
    write_take(existing, take.header, list(take.frames())[:2])
    with pytest.raises(FileExistsError, match="never overwritten"):
        LiveSession(solver, object(), lambda q, r: None, record_take=existing)
