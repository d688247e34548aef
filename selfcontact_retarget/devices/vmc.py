"""VMC protocol receiver (Virtual Motion Capture: OSC over UDP).

``vmc://127.0.0.1:39539?roles=PATH&stale=0.5`` listens on loopback unless another address is
given (``vmc://0.0.0.0:39539`` listens on every interface: only on a trusted network).

Messages used (everything else is ignored, not counted as malformed):

- ``/VMC/Ext/Tra/Pos  s serial, f px py pz, f qx qy qz qw``: a tracker;
- ``/VMC/Ext/Hmd/Pos  s serial, 7f``: the headset (role "hmd" unless the role map says other);
- ``/VMC/Ext/Con/Pos  [i active,] s serial, 7f``: a controller (used only if the role map
  names it);
- ``/VMC/Ext/Bone/Pos s name, 7f`` for the finger bones (``LeftIndexProximal`` ...
  ``RightLittleDistal``): their local rotations become one curl per finger, the mean rotation
  angle of the three joints over 90 degrees, clamped to [0, 1] (the user's open/fist glove
  calibration maps it to flexion, so a rest-pose offset in the sender's rig is calibrated away).

Trackers are named by serial; a :class:`~.roles.RoleMap` (``roles=PATH``) gives them roles, and
a serial that is itself a role name ("hand_l") is taken as that role. Devices without a role
are listed in :attr:`VmcSource.devices` so a user can assign them. Unity axes are converted to
Blender's (see :mod:`.axes`). A device not heard from for ``stale`` seconds is marked invalid.

Devices with a role are always kept; devices without one share a table of
:data:`MAX_UNASSIGNED` entries where the one heard least recently gives way, so a sender
inventing names can neither grow memory nor lock a real tracker out.

Overload: each read drains every packet queued on the socket (a ``recv`` is cheap) and parses
only the newest that fit :data:`PARSE_BUDGET` (at least the newest one): the older ones carry
values the newer ones replace. A sender far faster than the parser therefore still gets its
newest data published at the rate the reader can build frames; the packets left unparsed are
counted in :attr:`VmcSource.superseded`.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..core.formats.frame import RigidPose, TrackerFrame
from ..core.model.humanoid import FINGERS
from . import osc
from .axes import blender_from_unity_pose
from .roles import RoleMap, load_role_map
from .source_base import SourceError, ThreadedSource
from .sources import SourceSpec

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 39539
MAX_PACKET = 65536
RECEIVE_BUFFER = 4 * 1024 * 1024
"""Bytes asked of the kernel for the socket's receive buffer, so bursts are held while the
reader thread is descheduled instead of dropped."""

MAX_UNASSIGNED = 64
"""Devices without a role remembered at once (the least recently heard gives way)."""

MAX_DRAIN = 4096
"""Packets one read takes off the socket at most before it builds a frame."""

PARSE_BUDGET = 0.0005
"""Seconds of parsing one read spends at most (by the measured cost per byte) on the newest
packets it drained; older packets beyond it are superseded unparsed."""

INITIAL_PARSE_COST = 5e-7
"""Seconds of parsing per byte assumed until measured (about three times what a full-body
bundle costs on a 2-core development machine)."""

_UNITY_FINGERS = {"Thumb": "thumb", "Index": "index", "Middle": "middle", "Ring": "ring",
                  "Little": "pinky"}
_UNITY_JOINTS = ("Proximal", "Intermediate", "Distal")
FINGER_BONES: MappingProxyType[str, tuple[str, int]] = MappingProxyType({
    f"{side_name}{unity}{joint}": (f"{finger}_{side}", j)
    for side_name, side in (("Left", "l"), ("Right", "r"))
    for unity, finger in _UNITY_FINGERS.items()
    for j, joint in enumerate(_UNITY_JOINTS)
})
"""Unity HumanBodyBones finger bone name -> (curl channel, joint index 0..2)."""

assert set(_UNITY_FINGERS.values()) == set(FINGERS)

_KINDS = MappingProxyType({"/VMC/Ext/Tra/Pos": "tracker", "/VMC/Ext/Hmd/Pos": "hmd",
                           "/VMC/Ext/Con/Pos": "controller", "/VMC/Ext/Bone/Pos": "bone"})
"""The VMC addresses used -> the kind of device they speak of."""
_SEVEN_FLOATS = (float,) * 7


@dataclass(frozen=True)
class VmcDevice:
    """A device heard on the stream: its ``kind`` ("tracker", "hmd", "controller"), serial,
    last position (3,) in Blender axes, and the role it plays (None until assigned)."""

    kind: str
    serial: str
    position: tuple[float, float, float]
    role: str | None


class VmcState:
    """What the stream has said so far: the newest raw pose per device and finger joint angles.

    Kept separate from the socket so tests and fuzzing can feed messages directly. Positions
    and quaternions stay in Unity axes until :meth:`frame` converts them all at once."""

    def __init__(self, role_map: RoleMap | None = None) -> None:
        self.role_map = role_map or RoleMap({})
        self.raw: dict[tuple[str, str], tuple[tuple[float, ...], float]] = {}
        self.finger_angles: dict[str, list[float]] = {}
        self.malformed = 0
        self._unassigned: OrderedDict[tuple[str, str], None] = OrderedDict()

    def handle(self, message: osc.OscMessage, receipt: float) -> bool:
        """Take one message; returns False when it was malformed (counted), True otherwise
        (used or ignored)."""
        address = message.address
        if not address.startswith("/VMC/Ext/"):
            return True
        kind = _KINDS.get(address)
        if kind is None:
            return True
        args = message.arguments
        if kind == "controller" and args and isinstance(args[0], int) \
                and not isinstance(args[0], bool):
            args = args[1:]  # VMC 2.7+ puts an "active" flag first
        if len(args) != 8 or not isinstance(args[0], str):
            self.malformed += 1
            return False
        values = args[1:]
        if tuple(map(type, values)) != _SEVEN_FLOATS:  # what senders send: no conversion
            if not all(type(a) is float or type(a) is int for a in values):  # no bools
                self.malformed += 1
                return False
            values = tuple(map(float, values))  # type: ignore[arg-type]
        name = args[0]
        if kind == "bone":
            finger = FINGER_BONES.get(name)
            if finger is not None:
                self._finger(finger, values)  # type: ignore[arg-type]
            return True
        key = (kind, name)
        if key in self._unassigned:
            self._unassigned.move_to_end(key)
        elif key not in self.raw and self.role_map.role(name) is None:
            # Unassigned devices share a bounded table: inventing names neither grows memory
            # nor keeps a device with a role out.
            if len(self._unassigned) >= MAX_UNASSIGNED:
                oldest, _ = self._unassigned.popitem(last=False)
                del self.raw[oldest]
            self._unassigned[key] = None
        self.raw[key] = (values, receipt)  # type: ignore[assignment]
        return True

    def _finger(self, finger: tuple[str, int], values: tuple[float, ...]) -> None:
        channel, joint = finger
        qx, qy, qz, qw = values[3:]
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not math.isfinite(norm) or abs(norm - 1.0) > 1e-2:
            self.malformed += 1
            return
        angle = 2.0 * math.acos(min(1.0, abs(qw) / norm))
        self.finger_angles.setdefault(channel, [0.0, 0.0, 0.0])[joint] = angle

    def role_of(self, kind: str, serial: str) -> str | None:
        role = self.role_map.role(serial)
        if role is None and kind == "hmd" and "hmd" not in self.role_map.roles.values():
            return "hmd"
        if kind == "controller" and serial not in self.role_map.roles:
            return None  # controllers only when explicitly assigned
        return role

    def frame(self, time: float, stale_after: float) -> TrackerFrame:
        """The current state as a TrackerFrame in Blender axes; devices silent for longer than
        ``stale_after`` seconds are invalid."""
        roles = [(k, role) for k in self.raw if (role := self.role_of(*k)) is not None]
        poses: dict[str, RigidPose] = {}
        if roles:
            values = np.array([self.raw[k][0] for k, _ in roles], dtype=np.float64)
            matrices = blender_from_unity_pose(values[:, :3], values[:, 3:])
            for (k, role), matrix in zip(roles, matrices, strict=True):
                # a receipt later than ``time`` (the clock went back) proves nothing fresh
                fresh = 0.0 <= time - self.raw[k][1] <= stale_after
                poses[role] = RigidPose(matrix, fresh)
        curls = {channel: min(1.0, max(0.0, sum(a) / 3.0 / (math.pi / 2.0)))
                 for channel, a in self.finger_angles.items()}
        return TrackerFrame(time, poses, curls=curls)

    def devices(self) -> tuple[VmcDevice, ...]:
        out = []
        for (kind, serial), (values, _) in self.raw.items():
            if not all(math.isfinite(v) for v in values[:3]):
                continue
            x, y, z = values[:3]
            out.append(VmcDevice(kind, serial, (-x, -z, y), self.role_of(kind, serial)))
        return tuple(out)


class VmcSource(ThreadedSource):
    """Receives VMC over UDP on its own thread; each batch of packets that arrived together
    becomes one frame."""

    def __init__(self, spec: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 role_map: RoleMap | None = None, stale_after: float = 0.5) -> None:
        super().__init__(spec, stale_after=stale_after)
        self.host, self.port = host, port
        self.state = VmcState(role_map)
        self.superseded = 0
        """Packets drained but not parsed because newer ones came with them (overload)."""
        self._socket: socket.socket | None = None
        self._parse_cost = INITIAL_PARSE_COST
        """Seconds of parsing per byte, a moving average of what reads measured."""

    @property
    def devices(self) -> tuple[VmcDevice, ...]:
        """Every device heard so far, with its role (None: not assigned)."""
        return self.state.devices()

    @property
    def bound_port(self) -> int | None:
        """The UDP port actually bound (useful with port 0), None while not bound."""
        sock = self._socket
        return None if sock is None else sock.getsockname()[1]

    def _connect(self) -> None:
        sock = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET,
                             socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            raise OSError(f"cannot listen on udp {self.host}:{self.port}: {exc}") from None
        sock.settimeout(self.read_timeout)
        self._socket = sock

    def _disconnect(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def _read(self) -> None:
        sock = self._socket
        if sock is None:
            raise OSError("socket closed")
        try:
            data = sock.recv(MAX_PACKET)
        except TimeoutError:
            return
        packets = [data]
        sock.setblocking(False)
        try:
            # Drain what else is queued so one frame carries the newest of everything.
            for _ in range(MAX_DRAIN):
                try:
                    packets.append(sock.recv(MAX_PACKET))
                except (BlockingIOError, InterruptedError):
                    break
        finally:
            sock.settimeout(self.read_timeout)
        now = self.clock()
        self._count_received(len(packets))
        newest = self._within_budget(packets)
        self.superseded += len(packets) - len(newest)
        t0 = time.perf_counter()
        used = [self.feed(packet, now) for packet in newest]
        parsed = sum(len(packet) for packet in newest)
        if parsed:
            cost = (time.perf_counter() - t0) / parsed
            self._parse_cost = 0.8 * self._parse_cost + 0.2 * cost
        if any(used):
            self._publish(self.state.frame(now, self.stale_after), now)

    def _within_budget(self, packets: list[bytes]) -> list[bytes]:
        """The newest of ``packets`` (oldest first) that parse within :data:`PARSE_BUDGET`
        by the measured cost, at least the last one, in their order of arrival."""
        allowed = PARSE_BUDGET / max(self._parse_cost, 1e-12)
        first = len(packets) - 1
        total = len(packets[first])
        while first > 0 and total + len(packets[first - 1]) <= allowed:
            first -= 1
            total += len(packets[first])
        return packets[first:]

    def feed(self, packet: bytes, receipt: float) -> bool:
        """Parse one UDP payload into the state; returns whether it was valid OSC (malformed
        packets and messages are counted and skipped)."""
        try:
            messages = osc.parse_packet(packet)
        except osc.OscError as exc:
            self._count_malformed(str(exc))
            return False
        before = self.state.malformed
        for message in messages:
            self.state.handle(message, receipt)
        if self.state.malformed != before:
            self._count_malformed(f"{self.state.malformed - before} bad VMC message(s)",
                                  self.state.malformed - before)
        return True


def source_from_spec(spec: SourceSpec) -> VmcSource:
    host, port = spec.host_port(DEFAULT_HOST, DEFAULT_PORT)
    roles_path = spec.option("roles")
    role_map = None
    if roles_path:
        try:
            role_map = load_role_map(roles_path)
        except ValueError as exc:
            raise SourceError(f"{spec.text}: {exc}") from None
    unknown = set(spec.options) - {"roles", "stale"}
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; vmc:// takes "
                          "roles=PATH and stale=SECONDS")
    return VmcSource(spec.text, host, port, role_map,
                     stale_after=spec.number("stale", 0.5, minimum=0.01))
