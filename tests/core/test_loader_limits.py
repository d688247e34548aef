"""Loaders of outside files raise their own error, in one line, for what fuzzing found escaping
as foreign exceptions (a 401-digit number, nesting thousands deep, bytes that are not UTF-8, a
JSON object where a name belongs), and profiles refuse absurd finite values, naming the bound."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import pytest

from selfcontact_retarget.cli import main
from selfcontact_retarget.core.formats.profiles import (
    MAX_EXTENT,
    MIN_SIZE,
    ProfileError,
    dumps_profile,
    load_profile,
    profile_from_json,
)
from selfcontact_retarget.core.formats.take import MAGIC, TakeError, TakeHeader, read_take
from selfcontact_retarget.devices.hid_glove import ReportMapError, load_report_map
from selfcontact_retarget.devices.roles import RoleMapError, load_role_map

from .profile_samples import sample_user

HID_MAP = {"format": "selfcontact_retarget.hid_map", "version": 1, "vid": "0x1915",
           "pid": "0xEEEE", "report_length": 16,
           "fingers": {"thumb": {"offset": 1, "type": "u16le", "scale": 0.5}}}


def _user_text() -> str:
    return dumps_profile(sample_user())


def _write(tmp_path: Path, name: str, data: str | bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return path


@pytest.mark.parametrize(("edit", "fragment"), [
    (lambda t: t.replace('"sacrum_height": 0.95', '"sacrum_height": ' + "1" * 401),
     "sacrum_height: expected a finite number, got inf"),
    (lambda t: t.replace('"sacrum_height": 0.95', '"sacrum_height": ' + "9" * 5000),
     "sacrum_height: expected a finite number"),
    (lambda t: t.replace('"metadata": {', '"metadata": {"deep": ' + "[" * 100000 +
                         "]" * 100000 + ', ', 1),
     "nested deeper than 64 levels"),
])
def test_profile_numbers_and_nesting_no_parser_survives_are_profile_errors(tmp_path, edit,
                                                                          fragment) -> None:
    path = _write(tmp_path, "user.json", edit(_user_text()))
    with pytest.raises(ProfileError, match=fragment):
        load_profile(path)


def test_inspect_and_solve_say_one_line_for_a_401_digit_number(tmp_path, capsys) -> None:
    path = _write(tmp_path, "user.json",
                  _user_text().replace('"sacrum_height": 0.95', '"sacrum_height": ' + "1" * 401))
    assert main(["inspect", str(path)]) == 1
    assert main(["solve", "--user", str(path), "--avatar", str(path), "--take",
                 str(tmp_path / "none.take"), "--out", str(tmp_path / "p.npz")]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_a_python_integer_beyond_any_float_is_a_profile_error() -> None:
    doc = json.loads(_user_text())
    doc["sacrum_height"] = 10 ** 5000
    with pytest.raises(ProfileError, match="sacrum_height: expected a finite number, got an "
                                           "integer of thousands of digits"):
        profile_from_json(doc)


@pytest.mark.parametrize(("path", "value", "fragment"), [
    (("sacrum_height",), 1e300, r"sacrum_height: expected a length in metres in \[0.0001, 100\]"),
    (("body", "bones", "pelvis", "length"), 1e6, r"body.bones.pelvis.length: expected a length"),
    (("body", "bones", "pelvis", "length"), 1e-300, r"pelvis.length: expected a length"),
    (("body", "bones", "pelvis", "head"), [0.0, 0.0, 1e9], r"pelvis.head\[2\]: expected a "
                                                           r"number within \+-100"),
    (("body", "capsules", "forearm_l", "radius_head"), 50_000.0, "radius_head: expected a "
                                                                 "length"),
    (("body", "topology", "vertebrae"), 10 ** 8, "at most 64 vertebrae"),
    (("curls", "index_l", "fist_flexion"), 1e12, r"fist_flexion: expected a number within"),
])
def test_absurd_finite_profile_values_are_refused_with_their_bound(path, value,
                                                                   fragment) -> None:
    doc = json.loads(_user_text())
    target = doc
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(ProfileError, match=fragment):
        profile_from_json(doc)
    assert MIN_SIZE < 0.95 < MAX_EXTENT  # the sample's own values are inside


@pytest.mark.parametrize(("data", "fragment"), [
    (json.dumps(HID_MAP).encode("utf-16"), "not a UTF-8 text file"),
    (b'{"format": ' + b"[" * 50000 + b"]" * 50000 + b"}", "nested deeper than 64 levels"),
    (json.dumps({**HID_MAP, "vid": "1" * 5000}).encode(), "vid: expected an integer"),
    (json.dumps({**HID_MAP, "fingers": {"thumb": {"offset": 1, "type": {}}}}).encode(),
     r"fingers.thumb.type: expected one of"),
    (json.dumps(HID_MAP).replace('"scale": 0.5', '"scale": ' + "1" * 401).encode(),
     "scale: expected a finite number, got inf"),
])
def test_hid_map_files_raise_report_map_errors(tmp_path, data, fragment) -> None:
    path = _write(tmp_path, "map.json", data)
    with pytest.raises(ReportMapError, match=fragment) as info:
        load_report_map(path)
    assert "\n" not in str(info.value)


def test_a_folder_given_as_a_role_map_is_a_role_map_error(tmp_path) -> None:
    with pytest.raises(RoleMapError, match="is a folder"):
        load_role_map(tmp_path)


def _take_with_header(tmp_path: Path, text: str) -> Path:
    raw = text.encode("utf-8")
    return _write(tmp_path, "h.take", struct.pack("<8sII", MAGIC, 1, len(raw)) + raw +
                  struct.pack("<I", zlib.crc32(raw) & 0xFFFFFFFF))


@pytest.mark.parametrize(("edit", "fragment"), [
    (lambda t: t.replace('"rate": 90.0', '"rate": ' + "1" * 401), "take rate"),
    (lambda t: t.replace('"rate": 90.0', '"rate": ' + "1" * 5000), "take rate"),
    (lambda t: t.replace('"metadata": {}', '"metadata": ' + "[" * 100000 + "]" * 100000),
     "nested deeper"),
])
def test_take_headers_no_parser_survives_are_take_errors(tmp_path, edit, fragment) -> None:
    text = json.dumps(TakeHeader(roles=("hmd",), rate=90.0).to_json())
    with pytest.raises(TakeError, match=fragment):
        read_take(_take_with_header(tmp_path, edit(text)))
