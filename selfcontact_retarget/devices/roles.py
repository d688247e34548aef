"""Which tracker plays which role: serial number -> role, saved as a small JSON file.

Trackers of OpenVR and VMC are known by serial number ("LHR-1A2B3C4D"); the retargeting needs
roles ("hand_l"). A :class:`RoleMap` holds that assignment::

    {"format": "selfcontact_retarget.roles", "version": 1,
     "roles": {"LHR-1A2B3C4D": "hand_l", "LHR-55AA0011": "root"}}

:func:`guess_roles` proposes an assignment from one standing sample (the performer upright,
arms down or in a T), which the user confirms and saves; :class:`MovedDevicePick` finds the one
device the user moves ("move the tracker you want as the left hand"), and :func:`seen_devices`
lists what a source (or each part of a merged one) hears, for a panel to show.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..core.formats.frame import TRACKER_ROLES
from .documents import check_document_header, read_json_document, write_json_document

ROLES_FORMAT = "selfcontact_retarget.roles"
ROLES_VERSION = 1


class RoleMapError(ValueError):
    """A role map file that cannot be used; the message names the problem."""


@dataclass(frozen=True)
class RoleMap:
    """``roles``: serial number -> tracker role (each role at most once)."""

    roles: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for serial, role in self.roles.items():
            if not isinstance(serial, str) or not serial:
                raise RoleMapError(f"role map serial numbers are non-empty strings, got "
                                   f"{serial!r}")
            if role not in TRACKER_ROLES:
                raise RoleMapError(f"role map entry {serial!r}: role must be one of "
                                   f"{list(TRACKER_ROLES)}, got {role!r}")
            if role in seen:
                raise RoleMapError(f"role '{role}' is given to both {seen[role]!r} and "
                                   f"{serial!r}")
            seen[role] = serial
        object.__setattr__(self, "roles", MappingProxyType(dict(self.roles)))

    def role(self, serial: str) -> str | None:
        """The role of ``serial``: its mapped role, else the serial itself when it is a role
        name no other serial holds (senders that already name trackers by role), else None."""
        role = self.roles.get(serial)
        if role is not None:
            return role
        return serial if serial in TRACKER_ROLES and serial not in self.roles.values() else None

    def with_role(self, serial: str, role: str | None) -> RoleMap:
        """A copy where ``serial`` plays ``role`` (None: no role); a device that played that
        role before gives it up."""
        roles = {s: r for s, r in self.roles.items() if s != serial and r != role}
        if role is not None:
            roles[serial] = role
        return RoleMap(roles)

    def to_json(self) -> dict[str, object]:
        return {"format": ROLES_FORMAT, "version": ROLES_VERSION, "roles": dict(self.roles)}


def role_map_from_json(data: object, source: str = "<role map>") -> RoleMap:
    data = check_document_header(data, source, ROLES_FORMAT, ROLES_VERSION, "role map",
                                 RoleMapError)
    roles = data.get("roles")
    if not isinstance(roles, dict):
        raise RoleMapError(f"{source}: \"roles\" must be an object serial -> role, got "
                           f"{type(roles).__name__}")
    try:
        return RoleMap(roles)
    except RoleMapError as exc:
        raise RoleMapError(f"{source}: {exc}") from None


def load_role_map(path: str | os.PathLike[str]) -> RoleMap:
    return role_map_from_json(read_json_document(path, "role map", RoleMapError), str(path))


def save_role_map(role_map: RoleMap, path: str | os.PathLike[str]) -> None:
    """Write ``role_map`` to ``path`` (atomically: a crash never leaves half a file)."""
    write_json_document(role_map.to_json(), path, sort_keys=True)


def guess_roles(positions: Mapping[str, ArrayLike], hmd: str | None = None) -> RoleMap:
    """Propose roles from one sample of world positions (Blender axes, performer standing):
    ``positions`` serial -> (3,). ``hmd`` names the headset's serial if known (else the highest
    device is taken as the HMD).

    Heuristic, by height relative to the HMD: the two lowest devices under 25 % are the feet;
    between 25 % and 60 % the one nearest the midline is the root and the others the thighs;
    above 60 % the two farthest from the midline are the hands and the next two the upper arms.
    Of a pair, the one at larger x is the left (the performer's left is +x)."""
    names = list(positions)
    if not names:
        return RoleMap({})
    pts = np.array([np.asarray(positions[n], dtype=np.float64) for n in names])
    if pts.shape != (len(names), 3) or not np.all(np.isfinite(pts)):
        raise ValueError("guess_roles needs finite (3,) positions for every serial")
    top = names.index(hmd) if hmd in names else int(np.argmax(pts[:, 2]))
    roles: dict[str, str] = {names[top]: "hmd"}
    height = max(float(pts[top, 2]), 1e-6)
    centre_x = float(pts[top, 0])
    rest = [i for i in range(len(names)) if i != top]
    low = [i for i in rest if pts[i, 2] < 0.25 * height]
    mid = [i for i in rest if 0.25 * height <= pts[i, 2] < 0.6 * height]
    high = [i for i in rest if pts[i, 2] >= 0.6 * height]

    def sided(indices: list[int], part: str) -> None:
        if len(indices) >= 2:
            pair = sorted(indices[:2], key=lambda k: pts[k, 0])
            roles[names[pair[1]]] = f"{part}_l"
            roles[names[pair[0]]] = f"{part}_r"
        elif indices:
            side = "l" if pts[indices[0], 0] > centre_x else "r"
            roles[names[indices[0]]] = f"{part}_{side}"

    sided(sorted(low, key=lambda k: pts[k, 2])[:2], "foot")
    if mid:
        root = min(mid, key=lambda k: abs(pts[k, 0] - centre_x))
        roles[names[root]] = "root"
        sided([i for i in mid if i != root][:2], "thigh")
    by_reach = sorted(high, key=lambda k: -abs(pts[k, 0] - centre_x))
    sided(by_reach[:2], "hand")
    sided(by_reach[2:4], "upperarm")
    return RoleMap(roles)


@dataclass(frozen=True)
class SeenDevice:
    """A device a source hears: the source's spec, the device's ``kind`` ("tracker", "hmd",
    "controller"), its serial, last position (3,) in Blender axes and its role (None: none)."""

    source: str
    kind: str
    serial: str
    position: tuple[float, float, float]
    role: str | None


def seen_devices(source: Any) -> list[SeenDevice]:
    """Every device ``source`` (or each part of a merged source) lists in its ``devices``
    (OpenVR and VMC sources do; a source that names its poses by role has none to assign)."""
    out = []
    for part in getattr(source, "sources", None) or (source,):
        for device in getattr(part, "devices", ()) or ():
            out.append(SeenDevice(getattr(part, "spec", ""), device.kind, device.serial,
                                  tuple(float(v) for v in device.position), device.role))
    return out


@dataclass
class MovedDevicePick:
    """Which of several devices the user is moving: fed samples of every device's position
    (serial -> (3,), metres), it names the one whose largest distance from where it was first
    seen reaches ``threshold`` while every other device's stays under ``1 / margin`` of it
    (another device carried along, or a performer walking with all of them, is no answer)."""

    threshold: float = 0.15
    margin: float = 3.0
    first: dict[str, np.ndarray] = field(default_factory=dict)
    reach: dict[str, float] = field(default_factory=dict)

    def add(self, positions: Mapping[str, ArrayLike]) -> str | None:
        """Take one sample; the serial of the moved device once it is clear, else None."""
        for serial, position in positions.items():
            p = np.asarray(position, dtype=np.float64)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                continue
            start = self.first.setdefault(serial, p)
            self.reach[serial] = max(self.reach.get(serial, 0.0),
                                     float(np.linalg.norm(p - start)))
        return self.moved()

    def moved(self) -> str | None:
        """The moved device's serial, or None while it is not clear which."""
        if not self.reach:
            return None
        ranked = sorted(self.reach.items(), key=lambda item: -item[1])
        best, reach = ranked[0]
        second = ranked[1][1] if len(ranked) > 1 else 0.0
        if reach >= self.threshold and second * self.margin <= reach:
            return best
        return None


def apply_role_map(source: Any, role_map: RoleMap) -> list[str]:
    """Give ``role_map`` to every part of ``source`` that reads one (OpenVR keeps it on the
    source, VMC on its stream state); returns the specs that took it."""
    taken = []
    for part in getattr(source, "sources", None) or (source,):
        holder = part if hasattr(part, "role_map") else getattr(part, "state", None)
        if holder is not None and hasattr(holder, "role_map"):
            holder.role_map = role_map
            taken.append(getattr(part, "spec", ""))
    return taken
