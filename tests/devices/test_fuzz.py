"""Property-based fuzzing of every parser: no input makes an exception escape beyond the
parser's own documented error, and the sources' entry points never raise at all."""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from selfcontact_retarget.core.formats.frame import RigidPose, TrackerFrame, pose_problem
from selfcontact_retarget.devices import osc
from selfcontact_retarget.devices.alignment import AlignmentError, alignment_from_json
from selfcontact_retarget.devices.hid_glove import (
    HidGloveSource,
    HidReportError,
    ReportMapError,
    report_map_from_json,
)
from selfcontact_retarget.devices.roles import RoleMapError, role_map_from_json
from selfcontact_retarget.devices.serial_glove import (
    GloveLineError,
    SerialGloveSource,
    parse_glove_line,
)
from selfcontact_retarget.devices.source_base import BaseSource, SourceError
from selfcontact_retarget.devices.sources import make_source, parse_spec
from selfcontact_retarget.devices.vmc import FINGER_BONES, VmcSource

from .test_hid_glove import MAP

FUZZ = settings(max_examples=150, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

floats = st.floats(allow_nan=True, allow_infinity=True, width=32)
osc_args = st.lists(st.one_of(floats, st.integers(-2**31, 2**31 - 1), st.text(max_size=12),
                              st.binary(max_size=12), st.booleans(), st.none()), max_size=10)
vmc_addresses = st.sampled_from(["/VMC/Ext/Tra/Pos", "/VMC/Ext/Hmd/Pos", "/VMC/Ext/Con/Pos",
                                 "/VMC/Ext/Bone/Pos", "/VMC/Ext/T", "/VMC/Ext/OK", "/other"])
names = st.one_of(st.sampled_from([*FINGER_BONES, "hand_l", "hmd", "LHR-1"]), st.text(max_size=8))


@st.composite
def vmc_messages(draw) -> bytes:
    address = draw(vmc_addresses)
    if draw(st.booleans()):
        args = [draw(names), *draw(st.lists(floats, min_size=7, max_size=7))]
    else:
        args = draw(osc_args)
    return osc.encode_message(address, args)


@st.composite
def vmc_packets(draw) -> bytes:
    messages = draw(st.lists(vmc_messages(), min_size=1, max_size=6))
    packet = osc.encode_bundle(messages) if draw(st.booleans()) else messages[0]
    if draw(st.booleans()):  # corrupt it: flip bytes, cut it, or append junk
        data = bytearray(packet)
        for index in draw(st.lists(st.integers(0, len(data) - 1), max_size=4)):
            data[index] ^= draw(st.integers(1, 255))
        cut = draw(st.integers(0, len(data)))
        packet = bytes(data[:cut]) + draw(st.binary(max_size=8))
    return packet


@FUZZ
@given(st.one_of(st.binary(max_size=200), vmc_packets()))
def test_osc_parser_raises_only_its_error(packet: bytes) -> None:
    try:
        messages = osc.parse_packet(packet)
    except osc.OscError:
        return
    assert all(isinstance(m, osc.OscMessage) and m.address for m in messages)


@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=120), vmc_packets()), min_size=1, max_size=8))
def test_vmc_receiver_never_raises_and_emits_only_sound_poses(packets: list[bytes]) -> None:
    source = VmcSource("vmc://fuzz")
    for packet in packets:
        source.feed(packet, 1.0)
    frame = source._publish(source.state.frame(1.0, 0.5), 1.0)
    for pose in frame.poses.values():
        assert not pose.valid or pose_problem(pose.matrix) is None
    for value in frame.curls.values():
        assert 0.0 <= value <= 1.0
    assert source.status.malformed + source.status.rejected >= 0
    source.devices  # noqa: B018 - listing devices must not raise either


glove_tokens = st.sampled_from(["A", "B", "C", "D", "E", "F", "G", "H", "I", "J", "K", "L",
                                "M", "N", "O", "P", "Z", "(AB)", "(BB)", "(AAA)", "(XYZ)", "&",
                                "-", "(", ")", "\r", " ", "\0"])
glove_lines = st.lists(st.one_of(glove_tokens, st.integers(-99, 99999).map(str)),
                       max_size=24).map("".join)


@FUZZ
@given(st.one_of(glove_lines, st.binary(max_size=80)))
def test_glove_line_parser_raises_only_its_error(line) -> None:
    try:
        sample = parse_glove_line(line)
    except GloveLineError:
        return
    assert sample.curls and all(isinstance(v, int) for v in sample.curls.values())


@FUZZ
@given(st.lists(st.one_of(glove_lines.map(lambda s: s.encode() + b"\n"), st.binary(max_size=300)),
                max_size=10))
def test_serial_glove_stream_never_raises(chunks: list[bytes]) -> None:
    source = SerialGloveSource("serial://fuzz", "/dev/null", "r")
    for chunk in chunks:
        source.process(chunk)
    frame = source.poll()
    if frame is not None:
        assert all(0.0 <= v <= 1.0 for v in (*frame.curls.values(), *frame.splays.values()))


@FUZZ
@given(st.lists(st.lists(st.integers(0, 255), max_size=20), min_size=1, max_size=6),
       st.sampled_from([None, 3]))
def test_hid_reports_never_raise(reports, report_id) -> None:
    source = HidGloveSource("hid://fuzz", report_map_from_json({**MAP, "report_id": report_id}),
                            "r", device_factory=lambda: None)
    source.process(reports)
    frame = source.poll()
    if frame is not None:
        assert all(0.0 <= v <= 1.0 for v in frame.curls.values())
    for report in reports:
        try:
            decoded = source.report_map.decode(report)
        except HidReportError:
            continue
        assert decoded is None or set(decoded[0]) == set(MAP["fingers"])


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2**40, 2**40), floats, st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=5),
                            st.dictionaries(st.text(max_size=10), inner, max_size=5)),
    max_leaves=20)


def _near(base: dict, draw_value):
    """Documents close to a valid one: some fields replaced by arbitrary JSON."""
    return st.dictionaries(st.sampled_from(sorted(base)), draw_value, max_size=4).map(
        lambda changes: {**base, **changes})


VALID_ALIGNMENT = {"format": "selfcontact_retarget.alignment", "version": 1,
                   "systems": [{"system": "vmc", "world_from_system": np.eye(4).tolist()}]}
VALID_ROLES = {"format": "selfcontact_retarget.roles", "version": 1,
               "roles": {"LHR-1": "hand_l"}}


@FUZZ
@given(st.one_of(json_values, _near(MAP, json_values)))
def test_report_map_loader_raises_only_its_error(document) -> None:
    try:
        report_map = report_map_from_json(json.loads(json.dumps(document)))
    except ReportMapError:
        return
    # a map that loads places every field inside its report
    zero = [report_map.report_id or 0] + [0] * (report_map.report_length - 1)
    curls, _, _ = report_map.decode(zero)
    assert set(curls) == set(report_map.fingers)


@FUZZ
@given(st.one_of(json_values, _near(VALID_ROLES, json_values), _near(VALID_ALIGNMENT,
                                                                     json_values)))
def test_role_map_and_alignment_loaders_raise_only_their_errors(document) -> None:
    try:
        roles = role_map_from_json(document)
    except RoleMapError:
        pass
    else:  # what loads round-trips
        assert dict(role_map_from_json(roles.to_json()).roles) == dict(roles.roles)
    try:
        alignment = alignment_from_json(document)
    except AlignmentError:
        pass
    else:
        again = alignment_from_json(json.loads(json.dumps(alignment.to_json())))
        assert [a.system for a in again.systems] == [a.system for a in alignment.systems]


spec_texts = st.one_of(
    st.text(max_size=40),
    st.tuples(st.sampled_from(["vmc", "serial", "hid", "openvr", "replay", "nope", "VMC"]),
              st.text(max_size=16),
              st.lists(st.tuples(st.sampled_from(["speed", "loop", "hand", "baud", "bits",
                                                  "map", "roles", "rate", "stale", "x"]),
                                 st.text(max_size=6)), max_size=3))
    .map(lambda t: f"{t[0]}://{t[1]}?" + "&".join(f"{k}={v}" for k, v in t[2])),
)


@FUZZ
@given(spec_texts)
def test_spec_parsing_raises_only_source_errors(text: str) -> None:
    try:
        parse_spec(text)
        source = make_source(text)
    except SourceError:
        return
    source.close()  # made, never opened: closing is harmless


matrices = st.lists(st.one_of(floats, st.floats(-2, 2)), min_size=16, max_size=16).map(
    lambda v: np.array(v, dtype=np.float64).reshape(4, 4))


class _Pushed(BaseSource):
    def push(self, frame):
        return self._publish(frame)


@FUZZ
@given(st.lists(st.tuples(st.floats(allow_nan=True), matrices), min_size=1, max_size=8))
def test_sanitiser_lets_no_bad_pose_through(entries) -> None:
    source = _Pushed("fuzz://")
    last_time = -math.inf
    for t, matrix in entries:
        frame = source.push(TrackerFrame(t, {"hmd": RigidPose(matrix)}))
        pose = frame.poses["hmd"]
        assert not pose.valid or pose_problem(pose.matrix) is None
        assert np.all(np.isfinite(pose.matrix))
        assert math.isfinite(frame.time) and frame.time >= last_time
        last_time = frame.time
