"""The kernels prepared on a thread of their own: the status goes idle -> compiling -> ready with
its progress, a waiter is told each stage, a failure leaves the kernels to compile at first use,
and a real numba compilation on that thread leaves the calling thread free (no gap over 1 s)."""

from __future__ import annotations

import importlib.util
import threading
import time

import numpy as np
import pytest

from selfcontact_retarget.core import compiled
from selfcontact_retarget.production.warmup import KernelWarmup


def _gaps_while(warmup: KernelWarmup, seconds: float = 120.0) -> float:
    """The longest gap between two iterations of a 10 ms loop on this thread (the interface's
    stand-in) while ``warmup`` runs; fails past ``seconds``."""
    worst, last, deadline = 0.0, time.perf_counter(), time.perf_counter() + seconds
    while not warmup.status.ready:
        time.sleep(0.01)
        now = time.perf_counter()
        worst, last = max(worst, now - last), now
        assert now < deadline, "the warm-up did not finish"
    return worst


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")
def test_stages_are_reported_and_the_status_ends_ready():
    release = threading.Event()

    def work(progress):
        progress(0.25, "stage one")
        release.wait(5)
        progress(0.75, "stage two")

    warmup = KernelWarmup(work)
    assert warmup.status.state == "idle" and not warmup.status.ready
    warmup.start()
    deadline = time.perf_counter() + 5
    while warmup.status.message != "stage one":
        assert time.perf_counter() < deadline
        time.sleep(0.01)
    assert warmup.status.state == "compiling" and warmup.status.fraction == 0.25
    assert not warmup.wait(timeout=0.05)
    release.set()
    told: list[str] = []
    assert warmup.wait(say=told.append, every=0.01)
    assert warmup.status.state == "ready" and warmup.status.fraction == 1.0
    assert all("the first run on a machine compiles them" in line for line in told)
    assert warmup.start().state == "ready"  # once per process


def test_a_failed_preparation_says_so_and_counts_as_ready(caplog):
    def work(progress):
        raise RuntimeError("no performer")

    warmup = KernelWarmup(work)
    if not compiled.kernels_in_use():
        assert warmup.start().state == "numpy"
        return
    assert warmup.wait()
    assert warmup.status.state == "failed" and "no performer" in warmup.status.message
    assert "compile at their first use" in caplog.text


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")
def test_a_real_compilation_on_the_thread_leaves_this_thread_free(tmp_path, monkeypatch):
    monkeypatch.setattr(compiled, "_CACHE_FOLDER", tmp_path / "cache")
    source = tmp_path / "fresh_kernels.py"
    source.write_text(
        "import math\n"
        "from selfcontact_retarget.core.compiled import jit\n\n"
        "@jit\n"
        "def spread(x, out):\n"
        "    for i in range(x.shape[0]):\n"
        "        s = 0.0\n"
        "        for j in range(x.shape[1]):\n"
        "            s += math.sin(x[i, j]) * math.cos(x[i, j]) + math.sqrt(abs(x[i, j]))\n"
        "        out[i] = s\n")

    def work(progress):
        spec = importlib.util.spec_from_file_location("fresh_kernels", source)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        progress(0.5, "compiling")
        x, out = np.ones((3, 4)), np.empty(3)
        module.spread(x, out)
        assert out[0] == pytest.approx(4 * (np.sin(1) * np.cos(1) + 1))

    warmup = KernelWarmup(work)
    warmup.start()
    assert _gaps_while(warmup) < 1.0
    assert warmup.status.state == "ready"
    assert list((tmp_path / "cache").rglob("*.nbi"))  # it did compile, into the cache
