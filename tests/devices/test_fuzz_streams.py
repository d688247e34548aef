"""Property-based fuzzing of the device setup files (role maps, alignments, HID report maps) as
bytes on disk, and of the stream properties the line splitter and the VMC device table must
keep whatever comes in. Bounded budgets, derandomized: the suite stays fast and repeatable."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from selfcontact_retarget.devices import osc
from selfcontact_retarget.devices.alignment import AlignmentError, load_alignment
from selfcontact_retarget.devices.axes import unity_pose_from_blender
from selfcontact_retarget.devices.hid_glove import ReportMapError, load_report_map
from selfcontact_retarget.devices.roles import RoleMap, RoleMapError, load_role_map
from selfcontact_retarget.devices.serial_glove import MAX_LINE, LineSplitter
from selfcontact_retarget.devices.vmc import MAX_UNASSIGNED, VmcSource

from .test_fuzz import VALID_ALIGNMENT, VALID_ROLES
from .test_hid_glove import MAP

FUZZ = settings(max_examples=120, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])

huge_numbers = st.sampled_from(["1" * 401, "-" + "9" * 5000, "1e400", "-1e999", "1" * 30,
                                "NaN", "Infinity", "0.0"])


@st.composite
def hostile_documents(draw, valid: dict) -> bytes:
    """Bytes of a file near ``valid``: one value replaced by a huge number, deep nesting, a
    wrong JSON type or text; then maybe a bad encoding or a cut."""
    text = json.dumps(valid)
    choice = draw(st.integers(0, 4))
    if choice == 0:  # a number no float holds, where a number or anything else was
        key = draw(st.sampled_from(sorted(valid)))
        text = json.dumps({**valid, key: 0}).replace(f'"{key}": 0', f'"{key}": '
                                                     f'{draw(huge_numbers)}')
    elif choice == 1:  # nesting far deeper than any document of ours
        depth = draw(st.integers(50, 20000))
        key = draw(st.sampled_from(sorted(valid)))
        text = json.dumps({**valid, key: 0}).replace(f'"{key}": 0',
                                                     f'"{key}": ' + "[" * depth + "]" * depth)
    elif choice == 2:  # a wrong JSON type in a field, one level down too
        key = draw(st.sampled_from(sorted(valid)))
        value = draw(st.sampled_from([{}, [], "x", True, None, 1.5, {"type": {}}, [[]]]))
        document = {**valid, key: value}
        inner = [k for k, v in valid.items() if isinstance(v, dict) and v]
        if inner and draw(st.booleans()):
            outer = draw(st.sampled_from(inner))
            field = draw(st.sampled_from(sorted(valid[outer])))
            document = {**valid, outer: {**valid[outer], field: value}}
        text = json.dumps(document)
    data = text.encode("utf-8")
    mangle = draw(st.integers(0, 3))
    if mangle == 1:
        data = data.decode("utf-8").encode(draw(st.sampled_from(["utf-16", "utf-32", "cp1252"])),
                                          errors="replace")
    elif mangle == 2:
        data = data[: draw(st.integers(0, len(data)))] + draw(st.binary(max_size=6))
    elif mangle == 3:
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\x00", b"\xed\xa0\x80"])) \
            + data[at:]
    return data


HID_MAP = {**MAP, "fingers": {"thumb": {"offset": 1, "type": "u16le", "scale": 0.5}}}


@FUZZ
@given(st.one_of(hostile_documents(HID_MAP), hostile_documents(VALID_ROLES),
                 hostile_documents(VALID_ALIGNMENT), st.binary(max_size=64)))
def test_setup_files_raise_only_their_own_errors(tmp_path_factory, data: bytes) -> None:
    path = tmp_path_factory.mktemp("doc") / "setup.json"
    path.write_bytes(data)
    for load, error in ((load_report_map, ReportMapError), (load_role_map, RoleMapError),
                        (load_alignment, AlignmentError)):
        try:
            load(path)
        except error as exc:
            assert "\n" not in str(exc) and len(str(exc)) < 600  # one readable line
    path.unlink()


@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=40),
                          st.sampled_from([b"\n", b"A1B2C3D4E5", b"x" * (MAX_LINE + 5),
                                           b"\r\n", b"A" * (MAX_LINE - 1)])),
                max_size=30),
       st.lists(st.integers(1, 64), min_size=1, max_size=8))
def test_line_splitter_yields_the_stream_s_lines_however_it_is_chunked(pieces, sizes) -> None:
    stream = b"".join(pieces)
    splitter = LineSplitter()
    got: list[bytes] = []
    offset, k = 0, 0
    while offset < len(stream):
        size = sizes[k % len(sizes)]
        got += splitter.feed(stream[offset: offset + size])
        offset += size
        k += 1
    # ground truth from the whole stream: every complete line not longer than MAX_LINE
    *complete, _ = stream.split(b"\n")
    expected = [line.strip(b"\r \t\0") for line in complete
                if len(line) <= MAX_LINE and line.strip(b"\r \t\0")]
    assert got == expected


def _pose_args() -> list[float]:
    p, q = unity_pose_from_blender(np.eye(4))
    return [*map(float, p[0]), *map(float, q[0])]


@FUZZ
@given(st.lists(st.text(min_size=1, max_size=6), max_size=3 * MAX_UNASSIGNED),
       st.integers(0, 3 * MAX_UNASSIGNED))
def test_no_flood_of_names_keeps_a_tracker_with_a_role_out(names, real_at) -> None:
    source = VmcSource("vmc://fuzz", role_map=RoleMap({"LHR-REAL": "hand_l"}))
    pose = _pose_args()
    names = list(names)
    names.insert(min(real_at, len(names)), "LHR-REAL")
    for name in names:
        source.feed(osc.encode_message("/VMC/Ext/Tra/Pos", [name, *pose]), 1.0)
    assert source.state.frame(1.0, 0.5).poses["hand_l"].valid
    assert len(source.state.raw) <= MAX_UNASSIGNED + 1 + len(
        {n for n in names if RoleMap({"LHR-REAL": "hand_l"}).role(n) is not None})
