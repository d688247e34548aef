"""SteamVR trackers and headset through the optional ``openvr`` package (pyopenvr).

``openvr://?roles=PATH&rate=90`` reads every connected device's pose in the standing universe
``rate`` times a second on its own thread. Roles come from serial numbers through a
:class:`~.roles.RoleMap` saved as JSON (``roles=PATH``); without one the headset is "hmd" and
other devices wait in :attr:`OpenVRSource.devices` for the user to assign them
(:func:`~.roles.guess_roles` proposes an assignment from a standing sample).

Without the package, or with SteamVR not running, the source does not fail: its status says
which ("unavailable (the optional 'openvr' package is not installed ...)") and it tries again
every half second, so starting SteamVR later is enough. OpenVR's axes (Y up, -Z forward) become
Blender's (see :mod:`.axes`). The application registers as a background app, so it never starts
SteamVR by itself.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from ..core.formats.frame import RigidPose, TrackerFrame
from .axes import blender_from_openvr_pose
from .roles import RoleMap, load_role_map
from .source_base import SourceError, SourceUnavailable, ThreadedSource
from .sources import SourceSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OpenVRDevice:
    """A connected device: its index, class ("hmd", "controller", "tracker", "other"),
    serial, last position (3,) in Blender axes, and its role (None until assigned)."""

    index: int
    kind: str
    serial: str
    position: tuple[float, float, float]
    role: str | None


def _import_openvr() -> ModuleType:
    try:
        import openvr
    except ImportError:
        raise SourceUnavailable("the optional 'openvr' package is not installed "
                                "(pip install openvr); SteamVR devices cannot be read") from None
    return openvr


class OpenVRSource(ThreadedSource):
    """Polls OpenVR device poses on its own thread. ``openvr_module`` replaces the imported
    package (for tests)."""

    def __init__(self, spec: str, role_map: RoleMap | None = None, rate: float = 90.0,
                 openvr_module: Any = None, stale_after: float = 0.5) -> None:
        super().__init__(spec, stale_after=stale_after)
        self.role_map = role_map or RoleMap({})
        self.rate = float(rate)
        self.read_timeout = 1.0 / self.rate
        self._module = openvr_module
        self._vr: Any = None
        self._system: Any = None
        self._serials: dict[int, tuple[str, str]] = {}
        self._devices: tuple[OpenVRDevice, ...] = ()

    @property
    def devices(self) -> tuple[OpenVRDevice, ...]:
        """Every connected device at the last read, with its role (None: not assigned)."""
        return self._devices

    def _connect(self) -> None:
        vr = self._module if self._module is not None else _import_openvr()
        try:
            system = vr.init(vr.VRApplication_Background)
        except Exception as exc:  # openvr.OpenVRError: no runtime, no server, no headset
            raise SourceUnavailable(f"SteamVR is not running or not reachable ({exc})") \
                from None
        self._vr, self._system = vr, system
        self._serials.clear()

    def _disconnect(self) -> None:
        vr, self._vr, self._system = self._vr, None, None
        if vr is not None:
            vr.shutdown()

    def _identity(self, index: int) -> tuple[str, str]:
        known = self._serials.get(index)
        if known is None:
            vr, system = self._vr, self._system
            try:
                serial = str(system.getStringTrackedDeviceProperty(
                    index, vr.Prop_SerialNumber_String))
            except Exception as exc:  # a device without the property: name it by its slot
                log.debug("%s: device %d has no serial number: %s", self.spec, index, exc)
                serial = f"device-{index}"
            klass = system.getTrackedDeviceClass(index)
            kind = {vr.TrackedDeviceClass_HMD: "hmd",
                    vr.TrackedDeviceClass_Controller: "controller",
                    vr.TrackedDeviceClass_GenericTracker: "tracker"}.get(klass, "other")
            known = (kind, serial)
            self._serials[index] = known
        return known

    def _role(self, kind: str, serial: str) -> str | None:
        role = self.role_map.role(serial)
        if role is None and kind == "hmd" and "hmd" not in self.role_map.roles.values():
            return "hmd"
        return role

    def _check_events(self) -> None:
        vr, system = self._vr, self._system
        event_type = getattr(vr, "VREvent_t", None)
        if event_type is None or not hasattr(system, "pollNextEvent"):
            return
        event = event_type()
        while system.pollNextEvent(event):
            if event.eventType == getattr(vr, "VREvent_Quit", -1):
                if hasattr(system, "acknowledgeQuit_Exiting"):
                    system.acknowledgeQuit_Exiting()
                raise OSError("SteamVR is quitting")
            if event.eventType in (getattr(vr, "VREvent_TrackedDeviceActivated", -1),
                                   getattr(vr, "VREvent_TrackedDeviceDeactivated", -1)):
                self._serials.pop(int(event.trackedDeviceIndex), None)

    def _read(self) -> None:
        vr, system = self._vr, self._system
        if system is None:
            raise OSError("OpenVR is not initialised")
        self._check_events()
        poses = system.getDeviceToAbsoluteTrackingPose(vr.TrackingUniverseStanding, 0,
                                                       vr.k_unMaxTrackedDeviceCount)
        self._count_received()
        indices, valid, raw = [], [], []
        for index, pose in enumerate(poses):
            if not pose.bDeviceIsConnected:
                self._serials.pop(index, None)
                continue
            m = pose.mDeviceToAbsoluteTracking.m
            indices.append(index)
            valid.append(bool(pose.bPoseIsValid))
            raw.append([[float(m[r][c]) for c in range(4)] for r in range(3)])
        frames_out: dict[str, RigidPose] = {}
        devices = []
        if indices:
            matrices = blender_from_openvr_pose(np.array(raw))
            for index, ok, matrix in zip(indices, valid, matrices, strict=True):
                kind, serial = self._identity(index)
                role = self._role(kind, serial)
                position = matrix[:3, 3]
                devices.append(OpenVRDevice(index, kind, serial,
                                            (float(position[0]), float(position[1]),
                                             float(position[2])), role))
                if role is not None:
                    frames_out[role] = RigidPose(matrix, ok)
        self._devices = tuple(devices)
        self._publish(TrackerFrame(self.clock(), frames_out))
        self._stop_event.wait(self.read_timeout)


def source_from_spec(spec: SourceSpec) -> OpenVRSource:
    unknown = set(spec.options) - {"roles", "rate", "stale"}
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; openvr:// takes "
                          "roles=PATH, rate=HZ and stale=SECONDS")
    role_map = None
    if spec.option("roles"):
        try:
            role_map = load_role_map(spec.option("roles"))  # type: ignore[arg-type]
        except ValueError as exc:
            raise SourceError(f"{spec.text}: {exc}") from None
    return OpenVRSource(spec.text, role_map, spec.number("rate", 90.0, 1.0, 1000.0),
                        stale_after=spec.number("stale", 0.5, minimum=0.01))
