"""The compiled kernels made ready ahead, on a thread of their own (bpy-free).

numba compiles a kernel at its first call, 20 to 60 s for the whole solver on a first run on a
machine, and loads it from its cache in a second or two after that. Done inside a bake or at the
start of a live session that is a silent freeze; done here, it runs while the animator does
something else: :meth:`KernelWarmup.start` solves a few frames of the virtual performer on a
daemon thread (the batch solve, the live step and key reduction, the paths a bake and a live
session take), and anything that needs the kernels asks :attr:`KernelWarmup.status` or waits
with :meth:`KernelWarmup.wait`, which reports progress as it goes. The kernels release the GIL
while they run; numba's compiler holds it only in short stretches, so the thread that draws the
interface keeps running meanwhile.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core import compiled

__all__ = ["WARMUP", "KernelWarmup", "WarmupStatus", "compile_kernels"]

logger = logging.getLogger(__name__)

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class WarmupStatus:
    """Where the kernels stand: ``state`` is ``idle`` (not started), ``compiling``, ``ready``,
    ``numpy`` (no numba: nothing to compile) or ``failed``; ``fraction`` done (0 to 1), a line
    a person can read, and the seconds it has taken."""

    state: str
    fraction: float
    message: str
    seconds: float

    @property
    def ready(self) -> bool:
        """Whether a solve runs now without compiling anything first."""
        return self.state in ("ready", "numpy", "failed")


def compile_kernels(progress: Progress) -> None:
    """Compile (or load from the cache) every kernel a bake and a live session call: a few
    frames of the virtual performer solved in batch and live onto its own body, and a key
    reduction."""
    from ..core.formats.take import Take, TakeHeader
    from ..simulation.session import RATE, simulate
    from .keys import reduce_bone_keys
    from .solving import build_solver

    progress(0.05, "preparing a short take of the virtual performer")
    session = simulate("default", seed=0, script="free", noise="none", calibration=False)
    rec = session.performance
    assert rec is not None
    s, n = rec.streams, 4
    header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                        splays=s.splay_names, rate=RATE)
    take = Take(header, rec.times[:n].copy(), s.poses[:n].copy(), s.pose_valid[:n].copy(),
                s.markers[:n].copy(), s.marker_valid[:n].copy(), s.curls[:n].copy(),
                s.splays[:n].copy(), np.zeros(n, dtype=np.uint64))
    progress(0.2, "compiling the batch solver")
    solver = build_solver(session.profile, session.avatar)
    solved = solver.solve(take)
    progress(0.6, "compiling the live step")
    live = build_solver(session.profile, session.avatar)
    for k in range(n):
        live.step(take.frame(k))
    progress(0.9, "compiling key reduction")
    frames = np.arange(n, dtype=np.float64)
    quats = solved.local_quats[:, :3]
    reduce_bone_keys(frames, quats, "QUATERNION", 0.5, solved.root[:, None].repeat(3, 1))


class KernelWarmup:
    """Compiles the kernels once per process on a daemon thread (see the module docstring)."""

    def __init__(self, work: Callable[[Progress], None] = compile_kernels) -> None:
        self._work = work
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._status = WarmupStatus("idle", 0.0, "compiled kernels not prepared yet", 0.0)
        self._start = 0.0

    @property
    def status(self) -> WarmupStatus:
        with self._lock:
            status = self._status
        if status.state == "compiling":
            return WarmupStatus(status.state, status.fraction, status.message,
                                time.perf_counter() - self._start)
        return status

    def _set(self, state: str, fraction: float, message: str) -> None:
        with self._lock:
            self._status = WarmupStatus(state, fraction, message,
                                        time.perf_counter() - self._start)

    def start(self) -> WarmupStatus:
        """Start compiling on a daemon thread (once; later calls only return the status)."""
        with self._lock:
            if self._thread is not None:
                return self._status
            self._start = time.perf_counter()
            if not compiled.running_compiled():
                self._status = WarmupStatus("numpy", 1.0, "numba is not in use: the solver "
                                            "runs its numpy code", 0.0)
                self._thread = threading.current_thread()
                return self._status
            self._status = WarmupStatus("compiling", 0.0, "compiling the solver's kernels",
                                        0.0)
            self._thread = threading.Thread(target=self._run, name="selfcontact-kernels",
                                            daemon=True)
            self._thread.start()
            return self._status

    def _run(self) -> None:
        try:
            self._work(lambda fraction, text: self._set("compiling", fraction, text))
        except Exception as error:  # the solve compiles on demand instead; say why
            logger.warning("preparing the compiled kernels failed (%s); they compile at their "
                           "first use instead", error)
            self._set("failed", 1.0, f"kernel preparation failed: {error}")
            return
        seconds = time.perf_counter() - self._start
        self._set("ready", 1.0, f"compiled kernels ready ({seconds:.1f} s)")
        logger.info("compiled kernels ready in %.1f s", seconds)

    def wait(self, say: Callable[[str], None] | None = None, every: float = 0.5,
             timeout: float | None = None, heartbeat: float = 15.0) -> bool:
        """Start if need be and wait until ready (or ``timeout`` seconds), looking every
        ``every`` seconds and telling ``say`` each new stage (and every ``heartbeat`` seconds
        of one); returns whether the kernels are ready."""
        status = self.start()
        deadline = None if timeout is None else time.perf_counter() + timeout
        told, told_at = "", 0.0
        while not status.ready:
            now = time.perf_counter()
            if say is not None and (status.message != told or now - told_at >= heartbeat):
                say(f"{status.message} ({100 * status.fraction:.0f}%, {status.seconds:.0f} s; "
                    "the first run on a machine compiles them, later ones load them)")
                told, told_at = status.message, now
            thread = self._thread
            left = every if deadline is None else min(every, deadline - time.perf_counter())
            if left <= 0:
                return False
            if isinstance(thread, threading.Thread) and thread is not threading.current_thread():
                thread.join(left)
            status = self.status
        return True


WARMUP = KernelWarmup()
"""The process's kernel preparation (the extension starts it when it is enabled)."""
