"""The file job: a take file retargeted onto an avatar, the poses and the quality report
written (:func:`solve_take_files`, the command line's ``retarget``)."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable

import numpy as np

from ..formats.profiles import AvatarProfile
from .solver import AvatarFrames, RetargetSolver

log = logging.getLogger(__name__)


def solve_take_files(user_path: str, avatar_path: str, take_path: str, out_path: str,
                     report_path: str | None = None,
                     progress: Callable[[int, int], None] | None = None,
                     skin: bool = False) -> dict:
    """Retarget a take file onto an avatar and write the poses (``.npz``: ``bone_names``,
    ``rig_bones`` (the avatar rig's bone for each canonical bone, "" when unmapped),
    ``times``, ``local_quats`` (F, B, 4) (w, x, y, z), ``root`` (F, 3), ``held`` (F,)) and,
    with ``report_path``, the quality report (JSON); ``skin`` keeps the hands and forearms
    out of the avatar's skin too (``RetargetSolver``'s). Returns the report document (with
    ``frames_per_s``, the solve's throughput without the report's own work)."""
    from ..formats.profiles import load_avatar_profile, load_user_profile
    from ..formats.take import read_take
    from .metrics import quality_report

    user = load_user_profile(user_path)
    avatar = load_avatar_profile(avatar_path)
    take = read_take(take_path)
    for problem in take.problems:
        log.warning("%s: %s", take_path, problem)
    solver = RetargetSolver(user, avatar, skin=skin)
    t0 = time.perf_counter()
    frames, details = solver.solve_with_detail(take, progress, detail=report_path is not None)
    elapsed = time.perf_counter() - t0
    fps = len(frames.times) / elapsed if elapsed > 0 else float("inf")
    write_poses(out_path, frames, avatar)
    doc: dict = {"frames": len(frames.times), "frames_per_s": fps,
                 "held_frames": int(frames.held.sum())}
    if report_path is not None:
        doc = quality_report(solver.ego, details, avatar).to_json(fps)
        doc["held_frames"] = int(frames.held.sum())
        doc["user"] = user.name
        doc["avatar"] = avatar.name
        write_json(report_path, doc)
    return doc


def write_poses(out_path: str, frames: AvatarFrames, avatar: AvatarProfile) -> None:
    """The poses as ``solve`` writes them (``.npz``: ``bone_names``, ``rig_bones`` (the avatar
    rig's bone for each canonical bone, "" when unmapped), ``times``, ``local_quats``
    (F, B, 4) (w, x, y, z), ``root`` (F, 3), ``held`` (F,)), replacing the file atomically."""
    from ..formats.files import atomic_output

    rig_bones = np.array([avatar.rig.bone_map.get(b, "") for b in frames.bone_names])
    with atomic_output(out_path) as f:  # a unique temporary file, synced, renamed over
        np.savez(f, bone_names=np.array(frames.bone_names), rig_bones=rig_bones,
                 times=frames.times, local_quats=frames.local_quats, root=frames.root,
                 held=frames.held)


def write_json(path: str, doc: dict) -> None:
    """A report document written to ``path`` atomically."""
    from ..formats.files import write_text_atomically

    write_text_atomically(path, json.dumps(doc, indent=1))
