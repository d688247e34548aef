"""The solver's kernels (core/kernels/solver.py) against their numpy reference
(tests/core/reference/solver.py): each stage the same to 1e-9 on seeded inputs, one frame and
batches, NaN where numpy has it, and the whole solver (live steps and batch solves, contacts and
reach assists included) the same with the reference's stages."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.retarget.live_state import DEFAULT_CHUNK, LiveState
from selfcontact_retarget.core.retarget.nearness import nearness
from selfcontact_retarget.core.retarget.reconstruction import TrackerArrays, reconstruct
from selfcontact_retarget.core.retarget.solid import penetration, pushed_out
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from tests.core.reference import solver as reference

TOL = 1e-9


def on_both(kernels: Callable[[], Any], numpy: Callable[[], Any]) -> tuple[Any, Any]:
    """``kernels()``, then ``numpy()`` (the reference)."""
    return kernels(), numpy()


def assert_same(compiled: Any, numpy: Any) -> None:
    if isinstance(compiled, tuple | list):
        assert len(compiled) == len(numpy)
        for a, b in zip(compiled, numpy, strict=True):
            assert_same(a, b)
        return
    assert np.shape(compiled) == np.shape(numpy)
    np.testing.assert_allclose(compiled, numpy, rtol=0, atol=TOL)


def frames_of(data: TrackerArrays, start: int, stop: int) -> TrackerArrays:
    return TrackerArrays(data.times[start:stop], data.poses[start:stop],
                         data.pose_valid[start:stop], data.markers[start:stop],
                         data.marker_valid[start:stop], data.curls[start:stop])


@pytest.fixture(scope="module")
def bench() -> tuple[Any, Any, TrackerArrays]:
    from scripts.bench import setup

    return setup(80)


@pytest.fixture(scope="module")
def solver(bench) -> RetargetSolver:
    user, target, _ = bench
    return RetargetSolver(user, target)


@pytest.mark.parametrize("frames", [1, 7])
def test_forward_kinematics_match(solver, frames: int) -> None:
    rng = np.random.default_rng(frames)
    av = solver._avatar
    rot = tf.axis_angle_matrix(rng.normal(size=(frames, av.bone_count, 3)),
                               rng.uniform(0, np.pi, size=(frames, av.bone_count)))
    root = rng.normal(size=(frames, 3))
    compiled, numpy = on_both(lambda: av.forward(rot, root),
                              lambda: reference.forward(av, rot, root))
    assert_same(compiled.frames, numpy.frames)
    assert_same(compiled.lengths, numpy.lengths)


@pytest.mark.parametrize("frames", [(0, 1), (0, 30)])
def test_raw_pose_matches(solver, bench, frames: tuple[int, int]) -> None:
    user = reconstruct(solver.rig, frames_of(bench[2], *frames))
    compiled, numpy = on_both(lambda: solver._raw_pose(user),
                              lambda: reference.raw_pose(solver, user))
    assert_same(compiled.frames, numpy.frames)


def near_the_body(solver: RetargetSolver, bench, frames: int, seed: int
                  ) -> tuple[Any, np.ndarray, Any]:
    """The avatar's raw pose over some frames and points scattered about its targets, a few
    centimetres in and out of its elements."""
    user = reconstruct(solver.rig, frames_of(bench[2], 0, frames))
    raw = solver._raw_pose(user)
    rng = np.random.default_rng(seed)
    targets = solver.ego.destination_targets.positions(raw)
    return raw, targets + rng.normal(scale=0.04, size=targets.shape), user


@pytest.mark.parametrize("frames", [1, 9])
def test_pushed_out_targets_match(solver, bench, frames: int) -> None:
    raw, points, _ = near_the_body(solver, bench, frames, seed=frames)
    ego = solver.ego
    posed = ego.destination_elements.at_pose(raw)
    allowed = np.random.default_rng(1).uniform(0.0, 0.01, size=points.shape[:-1])
    compiled, numpy = on_both(
        lambda: pushed_out(ego, solver._solid, points, raw, allowed, posed),
        lambda: reference.pushed_out(ego, solver._solid, points, raw, allowed, posed))
    assert_same(compiled, numpy)
    assert np.any(np.abs(numpy - points) > 1e-3), "no point was pushed out: nothing checked"


@pytest.mark.parametrize("frames", [1, 9])
def test_performer_penetration_matches(solver, bench, frames: int) -> None:
    _, _, user = near_the_body(solver, bench, frames, seed=3)
    ego = solver.ego
    posed = ego.source_elements.at_pose(user.pose)
    rng = np.random.default_rng(frames)
    targets = ego.source_targets.positions(user.pose)
    # some targets pressed into the trunk, so that the closed torso's depth counts
    points = targets + rng.normal(scale=0.06, size=targets.shape)
    res = posed.closest(points)
    compiled, numpy = on_both(lambda: penetration(solver._solid_full, posed, points, res),
                              lambda: reference.penetration(solver._solid_full, posed, points,
                                                            res))
    assert_same(compiled, numpy)
    assert np.any(numpy[0] > 0.0)


def test_a_nan_point_gives_nan_where_numpy_does(solver, bench) -> None:
    raw, points, _ = near_the_body(solver, bench, 2, seed=4)
    points[1, 3] = np.nan
    ego = solver.ego
    allowed = np.zeros(points.shape[:-1])
    compiled, numpy = on_both(lambda: pushed_out(ego, solver._solid, points, raw, allowed),
                              lambda: reference.pushed_out(ego, solver._solid, points, raw,
                                                           allowed))
    assert np.array_equal(np.isnan(compiled), np.isnan(numpy))
    assert_same(np.nan_to_num(compiled), np.nan_to_num(numpy))


@pytest.mark.parametrize("frames", [1, 5, DEFAULT_CHUNK + 11])
def test_smoothed_nearness_matches_in_blocks_and_live(solver, frames: int) -> None:
    rng = np.random.default_rng(frames)
    p, e = solver._touchable.shape
    distances = rng.normal(scale=0.05, size=(3 * frames, p, e))
    distances[0, 2, :] = np.nan  # held as far
    distances[1, 4, :] = np.inf
    times = np.cumsum(rng.uniform(0.005, 0.02, size=3 * frames))
    times[frames + 1] = times[frames]  # a repeated time stamp

    def run(function: Callable[..., np.ndarray]) -> list[np.ndarray]:
        state = LiveState()
        return [function(solver._touchable, distances[k:k + frames], times[k:k + frames],
                         state) for k in range(0, 3 * frames, frames)] + [state.near]

    assert_same(*on_both(lambda: run(nearness), lambda: run(reference.nearness)))


def test_fingers_decoded_again_weigh_the_same(solver, bench) -> None:
    _, points, user = near_the_body(solver, bench, 6, seed=6)
    posed = solver.ego.source_elements.at_pose(user.pose)
    # the targets pulled toward one another, so that some tip touches the other arm
    points = 0.5 * points + 0.5 * points.mean(axis=-2, keepdims=True)
    distances = posed.closest(points).distances
    compiled, numpy = on_both(lambda: solver._fingertips_again(distances),
                              lambda: reference.fingertips_again(solver, distances))
    for name in ("touch", "held", "under_elbow"):
        assert_same(getattr(compiled, name), getattr(numpy, name))
    distances[2, 7] = np.nan
    compiled, numpy = on_both(lambda: solver._fingertips_again(distances),
                              lambda: reference.fingertips_again(solver, distances))
    assert np.array_equal(np.isnan(compiled.held), np.isnan(numpy.held))


def live_and_batch(user: Any, target: Any, data: TrackerArrays) -> tuple[Any, ...]:
    batch = RetargetSolver(user, target, chunk=16).solve(data)
    solver, state = RetargetSolver(user, target), LiveState()
    live = [solver._solve_arrays(frames_of(data, k, k + 1), state) for k in range(len(data))]
    return (batch.local_quats, batch.root, np.concatenate([a.local_quats for a in live]),
            np.concatenate([a.root for a in live]))


def by_the_reference(monkeypatch: pytest.MonkeyPatch, solve: Callable[[], Any]) -> Any:
    """``solve()`` with the solver's stages by the numpy reference."""
    with reference.installed(monkeypatch):
        return solve()


def test_the_benchmark_take_retargets_the_same(bench, monkeypatch) -> None:
    user, target, data = bench
    assert_same(*on_both(lambda: live_and_batch(user, target, data),
                         lambda: by_the_reference(monkeypatch, lambda: live_and_batch(
                             user, target, data))))


def test_a_contact_take_retargets_the_same_with_its_reach_assists(monkeypatch) -> None:
    """The contact script on the heavy body: elbows and fingertips touching, the reach
    assists and the fingers decoded again at work (both paths checked to run them)."""
    import logging

    from tests.core.test_solver_quality import arrays_of, bodies, simulation

    logging.getLogger("selfcontact_retarget").setLevel(logging.ERROR)
    session = simulation.simulate("default", seed=0, script="contacts", noise="realistic",
                                  calibration=False)
    avatar = simulation.true_profiles(bodies.performer_body("heavy"), session.wearables)[1]
    data = arrays_of(session.performance)
    assists = []
    original = RetargetSolver._reach_assists

    def counted(self, *args):
        assists.append(RetargetSolver._raw_pose is not reference.raw_pose)
        return original(self, *args)

    monkeypatch.setattr(RetargetSolver, "_reach_assists", counted)
    held = slice(1500, 1900)  # the arms-crossed hold
    piece = frames_of(data, held.start, held.stop)
    assert_same(*on_both(lambda: live_and_batch(session.profile, avatar, piece),
                         lambda: by_the_reference(monkeypatch, lambda: live_and_batch(
                             session.profile, avatar, piece))))
    assert True in assists and False in assists
