"""Property-based fuzzing of the clip readers (BVH, Acclaim ASF/AMC): whatever the text, the
reader gives a clip whose every array is finite, or its own one-line error; never another
exception, a hang or a NaN. The budget is bounded and the examples derandomized, so CI sees the
same cases every run."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from selfcontact_retarget.core.formats.acclaim import (
    acclaim_skeleton_clip,
    parse_amc,
    parse_asf,
)
from selfcontact_retarget.core.formats.bvh import bvh_skeleton_clip, parse_bvh
from selfcontact_retarget.core.formats.clip import ClipError

from .samples import amc_text, asf_text, bvh_text

FUZZ = settings(max_examples=120, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

WORDS = ["HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:",
         "Frame", "Time:", "{", "}", "Xrotation", "Qrotation", "Yposition", "nan", "inf", "-inf",
         "-2", "0", "1", "6", "7", "1e308", "1e6", "1000", "99999999999999999999", "0.0333",
         "-0", "", "x", "begin", "end", ":bonedata", ":hierarchy", ":units", "length", "angle",
         "deg", "rad", "dof", "rx", "ry", "rz", "tx", "axis", "XYZ", "ZZZ", "direction",
         "root", "lhumerus", "lradius", "lhand", "lfoot", ":DEGREES", ":RADIANS"]

word = st.one_of(st.sampled_from(WORDS), st.text(max_size=6),
                 st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.integers(-10**20, 10**20).map(str))


@st.composite
def mutated(draw, text: str) -> str:
    """``text`` with some of its words replaced, deleted or inserted, or cut short."""
    words = text.split(" ")
    for _ in range(draw(st.integers(0, 6))):
        k = draw(st.integers(0, len(words) - 1))
        action = draw(st.sampled_from(["replace", "delete", "insert"]))
        if action == "replace":
            words[k] = draw(word)
        elif action == "delete" and len(words) > 1:
            del words[k]
        else:
            words.insert(k, draw(word))
    out = " ".join(words)
    if draw(st.booleans()):
        out = out[:draw(st.integers(0, len(out)))]
    return out


def _finite_or_refused(read) -> None:
    try:
        clip = read()
    except ClipError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    for values in (clip.rotations, clip.positions):
        assert np.all(np.isfinite(values))
    assert np.isfinite(clip.frame_time) and clip.frame_time > 0
    assert len(clip) >= 1


def _bvh(text: str):
    return bvh_skeleton_clip(parse_bvh(text, "fuzz.bvh"), unit="cm")


BVH = bvh_text(frames=3)


@FUZZ
@given(mutated(BVH))
def test_bvh_fuzzed_from_a_good_file(text: str) -> None:
    _finite_or_refused(lambda: _bvh(text))


@FUZZ
@given(st.lists(word, max_size=40).map(" ".join))
def test_bvh_of_random_words(text: str) -> None:
    _finite_or_refused(lambda: _bvh("HIERARCHY " + text))


def _acclaim(asf: str, amc: str):
    skeleton = parse_asf(asf, "fuzz.asf")
    motion, degrees = parse_amc(amc, skeleton, "fuzz.amc")
    return acclaim_skeleton_clip(skeleton, motion, degrees, 1 / 120, where="fuzz.amc")


ASF = asf_text()
AMC = amc_text([{"lhumerus": [30.0]}, {"lradius": [60.0], "lhand": [10.0, 20.0]}])


def _lines_mutated(text: str):
    """Like :func:`mutated`, keeping the line structure these formats read."""
    return mutated(text.replace("\n", " \n ")).map(lambda t: t.replace(" \n ", "\n"))


@FUZZ
@given(_lines_mutated(ASF), _lines_mutated(AMC))
def test_asf_amc_fuzzed_from_good_files(asf: str, amc: str) -> None:
    _finite_or_refused(lambda: _acclaim(asf, amc))


@FUZZ
@given(st.lists(st.lists(word, max_size=5).map(" ".join), max_size=20).map("\n".join))
def test_amc_of_random_lines(amc: str) -> None:
    _finite_or_refused(lambda: _acclaim(ASF, amc))
