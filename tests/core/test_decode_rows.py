"""Decoding some targets of an encoding in place (``decode(..., rows=...)``) against decoding
the gathered encoding of those targets, by the kernels and by the numpy reference alike; and the
kernels' target positions against the reference's."""

import dataclasses

import numpy as np
import pytest

from selfcontact_retarget.core.retarget.egocentric import (
    EgocentricMap,
    decode,
    encode,
    encoding_of_targets,
)
from tests.core.reference import egocentric as reference
from tests.core.test_egocentric import random_body
from tests.core.test_surface import random_pose

TOLERANCE = 1e-9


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


@pytest.mark.parametrize("kernels", [True, False])
@pytest.mark.parametrize("one_frame", [True, False])
@pytest.mark.parametrize("keep_directions", [True, False])
def test_decoding_rows_in_place_is_decoding_their_gathered_encoding(
        kernels: bool, one_frame: bool, keep_directions: bool) -> None:
    ego, sub, rows, pose, raw = maps(31)
    if one_frame:
        pose, raw = pose[2], raw[2]
    enc = (encode if kernels else reference.encode)(ego, pose)
    if not keep_directions:
        enc = dataclasses.replace(enc, directions=None)
    gathered = encoding_of_targets(enc, rows)
    np.testing.assert_array_equal(gathered.lam, enc.lam[..., rows, :])
    expected = (decode if kernels else reference.decode)(sub, gathered, raw)
    got = (decode if kernels else reference.decode)(sub, enc, raw, rows=rows)
    assert got.shape == (*raw.frames.shape[:-3], len(rows), 3)
    np.testing.assert_allclose(got, expected, atol=TOLERANCE, rtol=0)


def test_the_kernels_and_the_reference_agree_on_rows_and_target_positions() -> None:
    ego, sub, rows, pose, raw = maps(32)
    results = []
    for module in (None, reference):
        enc = (encode if module is None else module.encode)(ego, pose)
        gathered = encoding_of_targets(enc, rows)
        targets = ego.source_targets
        positions = (targets.positions if module is None
                     else lambda at, t=targets: reference.positions(t, at))
        results.append((positions(pose), positions(pose[1]), gathered.offsets,
                        gathered.directions, gathered.height,
                        (decode if module is None else module.decode)(sub, enc, raw,
                                                                      rows=rows)))
    for kernels, numpy in zip(*results, strict=True):
        assert kernels.shape == numpy.shape
        np.testing.assert_allclose(kernels, numpy, atol=TOLERANCE, rtol=0)


def test_rows_out_of_range_are_refused() -> None:
    ego, sub, rows, pose, raw = maps(33)
    enc = encode(ego, pose)
    wrong = rows.copy()
    wrong[1] = len(ego.targets)
    with pytest.raises(ValueError, match="rows among the encoding's"):
        decode(sub, enc, raw, rows=wrong)
    with pytest.raises(IndexError):
        encoding_of_targets(enc, wrong)
