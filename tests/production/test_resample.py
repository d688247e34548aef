"""Solved poses at the scene's rate: quaternion slerp against scipy's, whole frames that cover
the take, samples kept exactly where a frame falls on one."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from selfcontact_retarget.core.retarget.solver import AvatarFrames
from selfcontact_retarget.production.resample import (
    quat_wxyz_slerp,
    resample_avatar_frames,
    sample_poses,
    whole_frame_times,
)


def _wxyz(rotation: Rotation) -> np.ndarray:
    return np.roll(rotation.as_quat(), 1, axis=-1)


def test_slerp_is_scipys_the_short_way_round():
    rng = np.random.default_rng(3)
    a, b = Rotation.random(50, random_state=rng), Rotation.random(50, random_state=rng)
    t = rng.uniform(0, 1, 50)
    want = np.stack([Slerp([0, 1], Rotation.concatenate([a[k], b[k]]))(t[k]).as_matrix()
                     for k in range(50)])
    qb = _wxyz(b) * np.where(rng.uniform(size=(50, 1)) < 0.5, -1, 1)  # either sign of b
    got = Rotation.from_quat(np.roll(quat_wxyz_slerp(_wxyz(a), qb, t), -1, axis=-1))
    assert np.abs(got.as_matrix() - want).max() < 1e-9
    same = quat_wxyz_slerp(_wxyz(a), _wxyz(a), t)  # equal ends: no division by sin(0)
    assert np.all(np.isfinite(same)) and np.abs(np.abs(np.sum(same * _wxyz(a), -1)) - 1).max() \
        < 1e-12


def test_whole_frames_cover_the_take():
    times = 2.0 + np.arange(91) / 90.0  # one second at 90 Hz
    at = whole_frame_times(times, 24.0)
    assert len(at) == 25 and at[0] == times[0] and at[-1] == times[-1]
    assert np.allclose(np.diff(at), 1 / 24)
    odd = whole_frame_times(times[:50], 24.0)  # 49/90 s: 13.07 frames -> 15 frames, last clamped
    assert len(odd) == 15 and odd[-1] == times[49] and odd[-2] < times[49]
    with pytest.raises(ValueError, match="positive number"):
        whole_frame_times(times, 0.0)


def test_samples_on_frames_are_kept_and_between_them_slerped():
    rng = np.random.default_rng(5)
    f, b = 31, 4
    times = np.arange(f) / 90.0
    rotations = Rotation.random(f * b, random_state=rng)
    quats = _wxyz(rotations).reshape(f, b, 4)
    root = rng.normal(size=(f, 3))
    frames = AvatarFrames(tuple(f"b{k}" for k in range(b)), times, quats, root,
                          np.zeros(f, dtype=bool))
    on_samples = resample_avatar_frames(frames, 30.0)  # every third sample
    assert len(on_samples.times) == 11
    dots = np.abs(np.sum(on_samples.local_quats * quats[::3], axis=-1))
    assert np.abs(dots - 1).max() < 1e-12 and np.abs(on_samples.root - root[::3]).max() < 1e-12
    at = np.array([0.5 / 90, 7.25 / 90])
    q, r = sample_poses(times, quats, root, at)
    for k, (left, u) in enumerate([(0, 0.5), (7, 0.25)]):
        for bone in range(b):
            pair = Rotation.concatenate([rotations[left * b + bone], rotations[(left + 1) * b
                                                                               + bone]])
            want = Slerp([0, 1], pair)(u).as_matrix()
            got = Rotation.from_quat(np.roll(q[k, bone], -1)).as_matrix()
            assert np.abs(got - want).max() < 1e-9
        assert np.allclose(r[k], (1 - u) * root[left] + u * root[left + 1])


def test_a_repeated_sample_time_gives_no_nan():
    times = np.array([0.0, 0.1, 0.1, 0.2])
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1, 1))
    q, r = sample_poses(times, quats, np.zeros((4, 3)), np.linspace(0, 0.2, 7))
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(r))
