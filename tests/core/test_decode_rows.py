"""Decoding some targets of an encoding in place (``decode(..., rows=...)``) against decoding
the gathered encoding of those targets, on the compiled and the numpy path alike; and the
compiled target positions against numpy's."""

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest

from selfcontact_retarget.core.kernels import egocentric as kernels
from selfcontact_retarget.core.retarget.egocentric import (
    EgocentricMap,
    decode,
    encode,
    encoding_of_targets,
)
from tests.core.test_egocentric import random_body
from tests.core.test_surface import random_pose

TOLERANCE = 1e-9


@pytest.fixture(autouse=True)
def _restore_switch() -> Iterator[None]:
    before = kernels.ENABLED
    yield
    kernels.ENABLED = before


def maps(seed: int) -> tuple[EgocentricMap, EgocentricMap, np.ndarray, object, object]:
    """A map, a map built on some of its targets (their positions ``rows``, one counted from
    the end), a source pose and a destination pose with a frame axis of 5."""
    rng = np.random.default_rng(seed)
    source = random_body(rng)
    destination = random_body(rng, vertebrae=int(rng.integers(2, 9)))
    ego = EgocentricMap.build(source, destination)
    count = len(ego.targets)
    rows = np.array([count - 1, 3, 0, 7], dtype=np.int64)
    sub = EgocentricMap.build(source, destination, [ego.targets[k] for k in rows])
    rows[0] = -1
    return (ego, sub, rows, random_pose(source, rng, batch=(5,), spread=0.8),
            random_pose(destination, rng, batch=(5,), spread=0.8))


@pytest.mark.parametrize("enabled", [True, False])
@pytest.mark.parametrize("one_frame", [True, False])
@pytest.mark.parametrize("keep_directions", [True, False])
def test_decoding_rows_in_place_is_decoding_their_gathered_encoding(
        enabled: bool, one_frame: bool, keep_directions: bool) -> None:
    ego, sub, rows, pose, raw = maps(31)
    if one_frame:
        pose, raw = pose[2], raw[2]
    kernels.ENABLED = enabled
    enc = encode(ego, pose)
    if not keep_directions:
        enc = dataclasses.replace(enc, directions=None)
    gathered = encoding_of_targets(enc, rows)
    np.testing.assert_array_equal(gathered.lam, enc.lam[..., rows, :])
    expected = decode(sub, gathered, raw)
    got = decode(sub, enc, raw, rows=rows)
    assert got.shape == (*raw.frames.shape[:-3], len(rows), 3)
    np.testing.assert_allclose(got, expected, atol=TOLERANCE, rtol=0)


def test_the_paths_agree_on_rows_and_target_positions() -> None:
    ego, sub, rows, pose, raw = maps(32)
    results = []
    for enabled in (True, False):
        kernels.ENABLED = enabled
        enc = encode(ego, pose)
        gathered = encoding_of_targets(enc, rows)
        results.append((ego.source_targets.positions(pose),
                        ego.source_targets.positions(pose[1]), gathered.offsets,
                        gathered.directions, gathered.height,
                        decode(sub, enc, raw, rows=rows)))
    for compiled, reference in zip(*results, strict=True):
        assert compiled.shape == reference.shape
        np.testing.assert_allclose(compiled, reference, atol=TOLERANCE, rtol=0)


@pytest.mark.parametrize("enabled", [True, False])
def test_rows_out_of_range_fail_as_on_numpy(enabled: bool) -> None:
    ego, sub, rows, pose, raw = maps(33)
    kernels.ENABLED = enabled
    enc = encode(ego, pose)
    wrong = rows.copy()
    wrong[1] = len(ego.targets)
    with pytest.raises(IndexError):
        decode(sub, enc, raw, rows=wrong)
    with pytest.raises(IndexError):
        encoding_of_targets(enc, wrong)
