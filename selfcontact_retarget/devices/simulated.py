"""The virtual performer as a live source: ``sim://BODY?seed=0&script=all&noise=realistic``.

It streams the simulated performer's trackers, fingertip markers and glove curls in real time
through the source protocol, looping its script, so the add-on can be tried without any hardware.
``BODY`` is a performer preset (``default`` when empty); ``script`` is ``contacts``, ``free``,
``all`` or ``bvh:PATH``; ``speed`` plays faster or slower. The performance is generated once when
the source is made (about a second), then played like a take.
"""

from __future__ import annotations

import logging

import numpy as np

from ..core.take import Take, TakeHeader
from .replay import ReplaySource
from .sources import SourceError, SourceSpec

log = logging.getLogger(__name__)

OPTIONS = frozenset({"seed", "script", "noise", "speed", "loop", "stale"})


class SimulatedSource(ReplaySource):
    """Streams a simulated session's performance; see the module docstring."""

    def __init__(self, spec: str, body: str = "default", seed: int = 0, script: str = "all",
                 noise: str = "realistic", speed: float = 1.0, loop: bool = True,
                 stale_after: float = 0.5) -> None:
        from ..simulation.bodies import PRESETS
        from ..simulation.session import RATE, simulate

        if body not in PRESETS:
            raise SourceError(f"{spec}: unknown performer body '{body}'; expected one of "
                              f"{sorted(PRESETS)}")
        if script == "calibration":
            raise SourceError(f"{spec}: script 'calibration' has no performance to stream; use "
                              "contacts, free, all or bvh:PATH")
        try:
            session = simulate(body, seed=seed, script=script, noise=noise, calibration=False)
        except (ValueError, OSError) as exc:
            raise SourceError(f"{spec}: {exc}") from exc
        recording = session.performance
        assert recording is not None
        s = recording.streams
        header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                            splays=s.splay_names, rate=RATE,
                            metadata={"generator": "selfcontact_retarget.simulation",
                                      "body": body, "seed": seed, "script": script,
                                      "noise": noise})
        f = len(recording)
        take = Take(header, recording.times.copy(), s.poses, s.pose_valid, s.markers,
                    s.marker_valid, s.curls if s.curls.size else np.full((f, 0), np.nan),
                    s.splays if s.splays.size else np.full((f, 0), np.nan),
                    np.zeros(f, dtype=np.uint64))
        super().__init__(spec, take, speed=speed, loop=loop, stale_after=stale_after)
        self.session = session


def source_from_spec(spec: SourceSpec) -> SimulatedSource:
    unknown = set(spec.options) - OPTIONS
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; sim:// takes "
                          f"{', '.join(sorted(OPTIONS))}")
    body = spec.location.strip("/") or "default"
    seed = spec.integer("seed", 0, minimum=0)
    script = spec.option("script", "all") or "all"
    noise = spec.option("noise", "realistic") or "realistic"
    if noise not in ("realistic", "none"):
        raise SourceError(f"{spec.text}: noise must be 'realistic' or 'none', got '{noise}'")
    speed = spec.number("speed", 1.0, minimum=1e-3)
    loop = spec.flag("loop") if "loop" in spec.options else True
    stale_after = spec.number("stale", 0.5, minimum=0.01)
    return SimulatedSource(spec.text, body, seed, script, noise, speed, loop, stale_after)
