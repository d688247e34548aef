"""Property-based fuzzing of the project's own file formats as they come from outside: user and
avatar profiles (near-valid documents with one value made hostile, and raw bytes) and take
files (flipped, cut or spliced bytes, headers of any JSON). Every reader raises only its own
error, in one line, and what it accepts is finite and within its bounds; a take that reads
replays without hanging. Bounded budgets, derandomized: the suite stays fast and repeatable."""

from __future__ import annotations

import copy
import json
import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from selfcontact_retarget.core.formats.frame import RigidPose, TrackerFrame
from selfcontact_retarget.core.formats.profiles import (
    MAX_EXTENT,
    ProfileError,
    dumps_profile,
    loads_profile,
)
from selfcontact_retarget.core.formats.take import (
    MAGIC,
    TakeError,
    TakeHeader,
    read_take,
    write_take,
)
from selfcontact_retarget.inspection import summarize_file

from .profile_samples import sample_avatar, sample_user

FUZZ = settings(max_examples=60, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])

USER = json.loads(dumps_profile(sample_user()))
AVATAR = json.loads(dumps_profile(sample_avatar()))


def _paths(doc, prefix=()):
    """Every path (tuple of keys / indices) to a value inside ``doc``."""
    yield prefix
    if isinstance(doc, dict):
        for key, value in doc.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            yield from _paths(value, (*prefix, i))


USER_PATHS = [p for p in _paths(USER) if p]
AVATAR_PATHS = [p for p in _paths(AVATAR) if p]

HUGE = object()
DEEP = object()
hostile_values = st.one_of(
    st.sampled_from([HUGE, DEEP, 1e300, -1e300, 1e6, 1e-300, 0, -1, 10**30, None, True, "x",
                     {}, [], [[]], {"a": {}}, math.nan, math.inf]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.text(max_size=5),
)


def _document_text(base: dict, path: tuple, value) -> str:
    doc = copy.deepcopy(base)
    target = doc
    for key in path[:-1]:
        target = target[key]
    marker = "@@HOSTILE@@"
    target[path[-1]] = marker if value in (HUGE, DEEP) else value
    text = json.dumps(doc, allow_nan=True)
    if value is HUGE:
        text = text.replace(f'"{marker}"', "1" * 401)
    elif value is DEEP:
        text = text.replace(f'"{marker}"', "[" * 5000 + "]" * 5000)
    return text


def _check_profile(profile) -> None:
    body = profile.body
    assert np.all(np.isfinite(body.skeleton.rest_frames))
    assert np.all(np.abs(body.skeleton.rest_frames[:, :3, 3]) <= MAX_EXTENT)
    assert np.all((body.skeleton.lengths > 0) & (body.skeleton.lengths <= MAX_EXTENT))
    assert 0 < profile.sacrum_height <= MAX_EXTENT
    for capsule in body.capsules:
        assert 0 < capsule.radius_head <= MAX_EXTENT and 0 < capsule.radius_tail <= MAX_EXTENT


@FUZZ
@given(st.sampled_from(["user", "avatar"]), st.data(), hostile_values)
def test_profile_loader_raises_only_profile_errors(kind, data, value) -> None:
    base, paths = (USER, USER_PATHS) if kind == "user" else (AVATAR, AVATAR_PATHS)
    path = data.draw(st.sampled_from(paths))
    text = _document_text(base, path, value)
    try:
        profile = loads_profile(text, "fuzz.json")
    except ProfileError as exc:
        assert "\n" not in str(exc)
        return
    _check_profile(profile)
    again = loads_profile(dumps_profile(profile))  # what loads saves and loads the same
    np.testing.assert_array_equal(again.body.skeleton.rest_frames,
                                  profile.body.skeleton.rest_frames)


@FUZZ
@given(st.one_of(st.binary(max_size=200),
                 st.builds(lambda cut, junk: dumps_profile(sample_user()).encode()[:cut] + junk,
                           st.integers(0, 3000), st.binary(max_size=8))))
def test_profile_files_of_any_bytes_give_one_clean_line(tmp_path_factory, data) -> None:
    path = tmp_path_factory.mktemp("profile") / "p.json"
    path.write_bytes(data)
    with pytest.raises(ValueError) as info:  # inspect's own: ProfileError or "neither"
        summarize_file(path)
    assert "\n" not in str(info.value) and "Traceback" not in str(info.value)


# ------------------------------------------------------------------------------------ takes


def _valid_take_bytes(tmp_path) -> bytes:
    rng = np.random.default_rng(3)
    header = TakeHeader(roles=("hmd", "hand_r"), markers=("index_tip_r",), curls=("index_r",),
                        buttons=("a_r",), rate=90.0)
    frames = []
    for i in range(6):
        m = np.eye(4)
        m[:3, 3] = rng.uniform(-1, 1, 3)
        frames.append(TrackerFrame(i / 90, {"hmd": RigidPose(m), "hand_r": RigidPose(m)},
                                   curls={"index_r": 0.5}, buttons={"a_r"} if i % 2 else set()))
    path = tmp_path / "valid.take"
    write_take(path, header, frames)
    return path.read_bytes()


def _with_header(document, path: tuple = (), value=None) -> bytes:
    text = (_document_text(document, path, value) if path else
            json.dumps(document, allow_nan=True)).encode("utf-8")
    return (struct.pack("<8sII", MAGIC, 1, len(text)) + text +
            struct.pack("<I", zlib.crc32(text) & 0xFFFFFFFF))


VALID_HEADER = TakeHeader(roles=("hmd",), curls=("index_r",), rate=90.0).to_json()


@st.composite
def hostile_takes(draw, valid: bytes) -> bytes:
    choice = draw(st.integers(0, 3))
    if choice == 0:  # flipped bytes
        data = bytearray(valid)
        for index in draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=6)):
            data[index] ^= draw(st.integers(1, 255))
        return bytes(data)
    if choice == 1:  # cut and spliced
        cut = draw(st.integers(0, len(valid)))
        return valid[:cut] + draw(st.binary(max_size=40))
    if choice == 2:  # a header of any JSON, with a right CRC so it reaches the field checks
        key = draw(st.sampled_from(sorted(VALID_HEADER)))
        return _with_header(VALID_HEADER, (key,), draw(hostile_values))
    body = draw(st.binary(max_size=300))  # a valid header over random records
    return _with_header(VALID_HEADER) + body


@FUZZ
@given(st.data())
def test_take_reader_raises_only_take_errors_and_replay_never_hangs(tmp_path_factory,
                                                                    data) -> None:
    from selfcontact_retarget.devices.replay import ReplaySource
    from selfcontact_retarget.devices.source_base import SourceError

    from ..devices.helpers import ManualClock

    folder = tmp_path_factory.mktemp("take")
    raw = data.draw(st.one_of(hostile_takes(_valid_take_bytes(folder)), st.binary(max_size=64)))
    path = folder / "fuzz.take"
    path.write_bytes(raw)
    try:
        take = read_take(path)
    except TakeError as exc:
        assert "\n" not in str(exc)
        return
    assert take.poses.shape == (len(take), len(take.header.roles), 4, 4)
    assert take.curls.shape == (len(take), len(take.header.curls))
    summarize_file(path)
    try:
        source = ReplaySource("replay://fuzz", take, loop=data.draw(st.booleans()))
    except SourceError:
        return
    clock = ManualClock(0.0)
    source.clock = clock
    source.read_timeout = 0.0  # driven by hand: no waiting between batches
    source._connect()
    published = []
    source.add_listener(published.append)
    for step in (0.0, 0.01, 1.0, 1e6):
        clock.advance(step)
        source._read()  # one bounded batch, never a spin
    assert len(published) <= 4 * 256
    times = [f.time for f in published]
    assert all(math.isfinite(t) for t in times) and times == sorted(times)
