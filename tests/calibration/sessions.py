"""Simulated calibration sessions for the user-calibration tests, in memory and cached.

The virtual performer (``selfcontact_retarget.simulation``) gives every capture and the true
profile; here its recordings become the take arrays a real session folder would hold.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from selfcontact_retarget.calibration.captures import LoadedCaptures, captures_from_takes
from selfcontact_retarget.core.formats.profiles import UserProfile
from selfcontact_retarget.core.formats.take import Take, TakeHeader
from selfcontact_retarget.simulation.session import Recording, simulate


def take_of(recording: Recording) -> Take:
    """The take a capture of ``recording`` writes (the same arrays, no file)."""
    s = recording.streams
    header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                        splays=s.splay_names, rate=90.0,
                        metadata={"step": recording.name})
    n = len(recording.times)
    return Take(header, np.asarray(recording.times, dtype=np.float64), s.poses.copy(),
                s.pose_valid.copy(), s.markers.copy(), s.marker_valid.copy(), s.curls.copy(),
                s.splays.copy(), np.zeros(n, dtype=np.uint64))


@lru_cache(maxsize=4)
def calibration_session(body: str = "default", seed: int = 0,
                        noise: str = "realistic") -> tuple[LoadedCaptures, UserProfile]:
    """The captures of a simulated calibration and the performer's true profile."""
    session = simulate(body, seed, script="calibration", noise=noise)
    takes = {r.name: take_of(r) for r in session.calibration}
    return captures_from_takes(takes), session.profile
