"""Shared data of the bpy tests: the bundled avatars' paths, the virtual performer's true profile,
a short stretch of its contact script as a take, and a bundled avatar calibrated in the open
scene."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from selfcontact_retarget.core.formats.profiles import UserProfile
from selfcontact_retarget.core.formats.take import Take, TakeHeader
from selfcontact_retarget.simulation.session import RATE, simulate

AVATARS = Path(__file__).resolve().parents[2] / "assets" / "avatars"
WOMAN = AVATARS / "mpfb_female_average_game_engine.blend"
MIXAMO = AVATARS / "mpfb_female_average_mixamo.blend"
RIG = "Human.rig"


@lru_cache(maxsize=1)
def _session():
    return simulate("default", seed=0, script="contacts", noise="realistic", calibration=False)


def true_avatar():
    """The performer's own body as an avatar profile (rig preset "simulated")."""
    return _session().avatar


@lru_cache(maxsize=4)
def performance(start: int = 90, frames: int = 300) -> tuple[UserProfile, Take]:
    """The true performer and ``frames`` frames of the contact script (the clap among them)."""
    session = _session()
    rec = session.performance
    assert rec is not None
    s = rec.streams
    sl = slice(start, start + frames)
    header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                        splays=s.splay_names, rate=RATE, metadata={"script": "contacts"})
    n = len(rec.times[sl])
    take = Take(header, rec.times[sl].copy(), s.poses[sl].copy(), s.pose_valid[sl].copy(),
                s.markers[sl].copy(), s.marker_valid[sl].copy(), s.curls[sl].copy(),
                s.splays[sl].copy(), np.zeros(n, dtype=np.uint64))
    return session.profile, take


def calibrated(path: Path = WOMAN):
    """Open ``path`` and calibrate its armature; returns (armature, avatar profile)."""
    import bpy

    from selfcontact_retarget.blender.avatar_ops import calibrate_armature, open_avatar_file

    open_avatar_file(path)
    armature = bpy.data.objects[RIG]
    calibration, _ = calibrate_armature(armature)
    return armature, calibration.profile


def solved_on(path: Path = WOMAN):
    """``performance()`` solved onto the calibrated avatar of ``path``: (user, take, avatar
    profile, solved frames); the avatar stays open and calibrated in the scene."""
    from selfcontact_retarget.production.solving import build_solver

    user, take = performance()
    _armature, profile = calibrated(path)
    return user, take, profile, build_solver(user, profile).solve(take)


def pose_matrices(armature) -> dict[str, np.ndarray]:
    """Every pose bone's matrix (4, 4) in armature space, read with foreach_get."""
    bones = armature.pose.bones
    flat = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix", flat)
    mats = flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
    return {b.name: m for b, m in zip(bones, mats, strict=True)}


def bases(armature) -> np.ndarray:
    bones = armature.pose.bones
    flat = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix_basis", flat)
    return flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
