"""Device-layer benchmark: VMC on loopback at a fixed packet rate, packets lost and poll cost.

A sender process sends full-body VMC bundles (11 tracker/HMD poses and 30 finger bones, about
3 kB each) to a :class:`~.vmc.VmcSource` on 127.0.0.1 at ``rate`` packets per second, paced on
absolute deadlines (a process of its own, as a real sender is: a thread would share the reader's
interpreter lock and fall short of the rate); the main thread polls the source as a viewport
would (every ``poll_interval`` seconds) and times each ``poll()`` call. Printed by
``python -m selfcontact_retarget devices-bench``; it measures, it does not assert.

Besides loss it reports the frames the source published per second and how fresh they were:
each bench packet puts the headset somewhere else, so the headset of a published frame names
the packet it came from, and ``lag`` is how many packets had been sent after that one when the
frame went out (0: the newest). Under overload the reader skips older packets
(``superseded``) to keep publishing the newest.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import multiprocessing.synchronize
import os
import platform
import socket
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..core.formats.frame import STANDARD_ROLES, TrackerFrame
from . import osc
from .axes import unity_pose_from_blender
from .vmc import FINGER_BONES, VmcSource

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VmcBenchResult:
    """Figures of one run. Latencies in microseconds."""

    seconds: float
    target_rate: float
    sent: int
    received: int
    lost: int
    malformed: int
    send_rate: float
    frames_published: int
    frames_per_s: float
    superseded: int
    lag_p50_packets: float
    lag_p99_packets: float
    polls: int
    poll_p50_us: float
    poll_p99_us: float
    poll_max_us: float
    packet_bytes: int
    machine: str

    def as_json(self) -> dict[str, object]:
        return asdict(self)

    def as_text(self) -> str:
        return "\n".join([
            f"VMC over UDP loopback, {self.seconds:.1f} s at {self.target_rate:.0f} packets/s "
            f"({self.packet_bytes} bytes each) on {self.machine}",
            f"  sent {self.sent} ({self.send_rate:.0f}/s), received {self.received}, lost "
            f"{self.lost}, malformed {self.malformed}, frames published {self.frames_published}",
            f"  published {self.frames_per_s:.0f} frames/s, {self.superseded} packets superseded "
            f"unparsed, lag behind the newest packet sent: p50 {self.lag_p50_packets:.0f}, p99 "
            f"{self.lag_p99_packets:.0f} packets",
            f"  poll(): {self.polls} calls, p50 {self.poll_p50_us:.1f} us, p99 "
            f"{self.poll_p99_us:.1f} us, max {self.poll_max_us:.1f} us",
        ])


def machine_description() -> str:
    cpus = os.cpu_count() or 0
    return f"{platform.machine()} {cpus} CPU(s), Python {platform.python_version()}"


def bench_packets(count: int, seed: int = 0) -> list[bytes]:
    """``count`` distinct full-body VMC bundles (poses wander so every packet differs)."""
    rng = np.random.default_rng(seed)
    packets = []
    roles = [r for r in STANDARD_ROLES if r != "hmd"]
    for k in range(count):
        frames = np.tile(np.eye(4), (len(roles) + 1, 1, 1))
        frames[:, :3, 3] = rng.uniform(-1.0, 1.0, (len(frames), 3)) + np.array([0.0, 0.0, 1.0])
        positions, quats = unity_pose_from_blender(frames)
        messages = [osc.encode_message("/VMC/Ext/Hmd/Pos",
                                       ["HMD", *map(float, positions[0]), *map(float, quats[0])])]
        for i, role in enumerate(roles, start=1):
            messages.append(osc.encode_message(
                "/VMC/Ext/Tra/Pos", [role, *map(float, positions[i]), *map(float, quats[i])]))
        half = (0.3 + 0.2 * np.sin(k / 50.0)) / 2.0
        sin, cos = float(np.sin(half)), float(np.cos(half))
        for bone in FINGER_BONES:
            messages.append(osc.encode_message("/VMC/Ext/Bone/Pos",
                                               [bone, 0.0, 0.0, 0.0, sin, 0.0, 0.0, cos]))
        messages.append(osc.encode_message("/VMC/Ext/T", [float(k)]))
        packets.append(osc.encode_bundle(messages))
    return packets


def _packet_keys(packets: list[bytes]) -> dict[tuple[float, ...], int]:
    """The headset position (rounded) each packet gives a fresh receiver -> packet index."""
    keys = {}
    for k, packet in enumerate(packets):
        probe = VmcSource("vmc://probe")
        probe.feed(packet, 0.0)
        keys[_hmd_key(probe.state.frame(0.0, 1.0))] = k
    return keys


def _hmd_key(frame: TrackerFrame) -> tuple[float, ...]:
    pose = frame.poses.get("hmd")
    return () if pose is None else tuple(np.round(pose.matrix[:3, 3], 6).tolist())


def _send_packets(packets: list[bytes], port: int, total: int, rate: float,
                  sent: ctypes.c_longlong, span: ctypes.c_double,
                  ready: multiprocessing.synchronize.Event,
                  go: multiprocessing.synchronize.Event) -> None:
    """The sender process: ``total`` packets to ``port`` at ``rate``/s; counts into ``sent``."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ready.set()
    go.wait()
    start = time.monotonic()
    try:
        for k in range(total):
            due = start + k / rate
            while (wait := due - time.monotonic()) > 0:
                time.sleep(min(wait, 0.002))
            sock.sendto(packets[k % len(packets)], ("127.0.0.1", port))
            sent.value = k + 1
    finally:
        span.value = time.monotonic() - start
        sock.close()


def run_vmc_benchmark(seconds: float = 5.0, rate: float = 1000.0, poll_interval: float = 0.001,
                      progress: Callable[[float], None] | None = None) -> VmcBenchResult:
    """Send ``rate`` packets/s for ``seconds`` to a VMC source on loopback; count and time."""
    source = VmcSource("vmc://127.0.0.1:0", "127.0.0.1", 0, stale_after=1.0)
    source.open()
    try:
        deadline = time.monotonic() + 3.0
        while source.bound_port is None:
            if time.monotonic() > deadline:
                raise OSError(f"the VMC source did not bind: {source.status}")
            time.sleep(0.005)
        port = source.bound_port
        packets = bench_packets(200)
        keys = _packet_keys(packets)
        total = round(seconds * rate)
        context = multiprocessing.get_context("spawn")
        shared_sent = context.Value("q", 0, lock=False)
        lags: list[int] = []

        def on_frame(frame: TrackerFrame) -> None:
            k, sent = keys.get(_hmd_key(frame)), shared_sent.value
            if k is not None and sent:
                # signed, as the sender may count a packet only after the reader published it
                half = len(packets) // 2
                lags.append(max(0, (sent - 1 - k + half) % len(packets) - half))

        source.add_listener(on_frame)
        send_span = context.Value("d", 0.0, lock=False)
        ready, go = context.Event(), context.Event()
        sender = context.Process(
            target=_send_packets, name="vmc bench sender", daemon=True,
            args=(packets, port, total, rate, shared_sent, send_span, ready, go))
        sender.start()
        if not ready.wait(30.0):
            sender.kill()
            raise OSError("the VMC bench sender process did not start")
        durations: list[int] = []
        first_frames = source.status.frames
        last_report = time.monotonic()
        go.set()
        while sender.is_alive():
            t0 = time.perf_counter_ns()
            source.poll()
            durations.append(time.perf_counter_ns() - t0)
            time.sleep(poll_interval)
            if progress is not None and time.monotonic() - last_report >= 1.0:
                last_report = time.monotonic()
                progress(shared_sent.value / max(total, 1))
        sender.join(5.0)
        sent = shared_sent.value
        sending_frames = source.status.frames - first_frames
        # Let the reader drain what is still queued.
        drain_deadline = time.monotonic() + 2.0
        while source.status.received < sent and time.monotonic() < drain_deadline:
            time.sleep(0.01)
        status = source.status
    finally:
        source.close()
    d = np.array(durations, dtype=np.float64) / 1000.0
    lag = np.array(lags, dtype=np.float64)
    return VmcBenchResult(
        seconds=seconds, target_rate=rate, sent=sent, received=status.received,
        lost=sent - status.received, malformed=status.malformed,
        send_rate=sent / send_span.value if send_span.value > 0 else 0.0,
        frames_published=status.frames,
        frames_per_s=sending_frames / send_span.value if send_span.value > 0 else 0.0,
        superseded=source.superseded,
        lag_p50_packets=float(np.percentile(lag, 50)) if len(lag) else 0.0,
        lag_p99_packets=float(np.percentile(lag, 99)) if len(lag) else 0.0,
        polls=len(d),
        poll_p50_us=float(np.percentile(d, 50)) if len(d) else 0.0,
        poll_p99_us=float(np.percentile(d, 99)) if len(d) else 0.0,
        poll_max_us=float(d.max()) if len(d) else 0.0,
        packet_bytes=len(packets[0]), machine=machine_description(),
    )
