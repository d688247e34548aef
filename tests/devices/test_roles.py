"""Role maps: files, validation, and the guess from a standing sample."""

from __future__ import annotations

import json

import pytest

from selfcontact_retarget.devices.roles import (
    RoleMap,
    RoleMapError,
    guess_roles,
    load_role_map,
    save_role_map,
)


def test_role_map_round_trip_and_lookup(tmp_path) -> None:
    roles = RoleMap({"LHR-1": "hand_l", "LHR-2": "root"})
    path = tmp_path / "roles.json"
    save_role_map(roles, path)
    loaded = load_role_map(path)
    assert dict(loaded.roles) == {"LHR-1": "hand_l", "LHR-2": "root"}
    assert loaded.role("LHR-1") == "hand_l"
    assert loaded.role("foot_r") == "foot_r"  # a sender that names trackers by role
    assert loaded.role("root") is None  # ... unless a serial already holds that role
    assert loaded.role("LHR-9") is None


@pytest.mark.parametrize("roles, fragment", [
    ({"LHR-1": "elbow"}, "role must be one of"),
    ({"LHR-1": "hand_l", "LHR-2": "hand_l"}, "given to both"),
    ({"": "hmd"}, "non-empty"),
])
def test_bad_role_maps_say_why(roles, fragment, tmp_path) -> None:
    path = tmp_path / "roles.json"
    path.write_text(json.dumps({"format": "selfcontact_retarget.roles", "version": 1,
                                "roles": roles}))
    with pytest.raises(RoleMapError, match=fragment):
        load_role_map(path)
    path.write_text("{not json")
    with pytest.raises(RoleMapError, match="not valid JSON"):
        load_role_map(path)


def test_guess_roles_from_a_standing_sample() -> None:
    # Performer facing -Y, their left at +x, arms out in a T, 1.75 m tall.
    sample = {
        "H": (0.0, 0.0, 1.70), "R": (0.0, 0.1, 1.00),
        "TL": (0.12, -0.05, 0.65), "TR": (-0.12, -0.05, 0.65),
        "FL": (0.12, 0.0, 0.08), "FR": (-0.12, 0.0, 0.08),
        "UL": (0.30, 0.0, 1.40), "UR": (-0.30, 0.0, 1.40),
        "WL": (0.80, 0.0, 1.40), "WR": (-0.80, 0.0, 1.40),
    }
    roles = guess_roles(sample)
    assert dict(roles.roles) == {
        "H": "hmd", "R": "root", "TL": "thigh_l", "TR": "thigh_r", "FL": "foot_l",
        "FR": "foot_r", "UL": "upperarm_l", "UR": "upperarm_r", "WL": "hand_l", "WR": "hand_r",
    }
    assert dict(guess_roles({}).roles) == {}
