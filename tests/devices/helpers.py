"""Shared helpers for the device tests: waiting with a deadline, random rigid poses, a manual
clock."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from selfcontact_retarget.core.geometry import transforms

WAIT = 3.0
"""Seconds any test waits for a thread to do something before failing (never hangs)."""


def wait_until(predicate: Callable[[], object], timeout: float = WAIT,
               interval: float = 0.005) -> object:
    """Poll ``predicate`` until it returns something truthy; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(interval)


def random_rigid(rng: np.random.Generator, n: int, reach: float = 2.0) -> np.ndarray:
    """``n`` random rigid frames (n, 4, 4) within ``reach`` metres of the origin."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return transforms.rigid_from_position_quat_wxyz(rng.uniform(-reach, reach, (n, 3)), q)


class ManualClock:
    """A clock tests move by hand."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds
