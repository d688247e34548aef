"""Readable summaries of the project's files (profiles and takes) for ``inspect``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .core.formats.profiles import AvatarProfile, ProfileError, UserProfile, load_profile
from .core.formats.take import MAGIC, read_take


@dataclass(frozen=True)
class FileSummary:
    """What a file is and its headline facts, as (label, value) rows."""

    path: str
    kind: str
    rows: tuple[tuple[str, Any], ...] = field(default=())

    def as_json(self) -> dict[str, Any]:
        return {"path": self.path, "kind": self.kind, **dict(self.rows)}

    def as_text(self) -> str:
        width = max((len(label) for label, _ in self.rows), default=0)
        lines = [f"{self.path}: {self.kind}"]
        for label, value in self.rows:
            text = ", ".join(map(str, value)) if isinstance(value, list | tuple) else str(value)
            lines.append(f"  {label.ljust(width)}  {text}")
        return "\n".join(lines)


def summarize_file(path: Path) -> FileSummary:
    """Summary of a profile or take at ``path``; ValueError if it is neither."""
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; expected a profile (.json) or a take (.take)")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, "rb") as f:
        start = f.read(len(MAGIC))
    if start == MAGIC:
        return _summarize_take(path)
    if not start.lstrip().startswith(b"{"):
        raise ValueError(f"{path}: neither a take file nor a JSON profile (expected a file "
                         f"starting with {MAGIC!r} or a JSON object)")
    try:
        return _summarize_profile(path)
    except ProfileError as exc:
        raise ValueError(f"invalid profile: {exc}") from None


def _summarize_take(path: Path) -> FileSummary:
    take = read_take(path)
    h = take.header
    rows: list[tuple[str, Any]] = [
        ("format version", 1), ("frames", len(take)), ("duration_s", round(take.duration, 3)),
        ("rate_hz", h.rate), ("roles", list(h.roles)), ("markers", list(h.markers)),
        ("curls", list(h.curls)), ("splays", list(h.splays)), ("buttons", list(h.buttons)),
        ("metadata", dict(h.metadata)),
    ]
    if take.problems:
        rows.append(("problems", list(take.problems)))
    return FileSummary(str(path), "take", tuple(rows))


def _summarize_profile(path: Path) -> FileSummary:
    profile = load_profile(path)
    body = profile.body
    topo = body.topology
    rows: list[tuple[str, Any]] = [
        ("name", profile.name), ("schema version", 1),
        ("vertebrae", topo.vertebrae), ("fingers", topo.fingers),
        ("bones", len(topo.bones)), ("capsules", len(body.capsules)),
        ("spheres", len(body.spheres)), ("crude meshes", [m.name for m in body.meshes]),
        ("sacrum height_m", round(profile.sacrum_height, 4)),
    ]
    if isinstance(profile, UserProfile):
        rows.append(("tracker roles", [t.role for t in profile.trackers]))
        rows.append(("glove channels", [c.channel for c in profile.curls]))
        kind = "user profile"
    else:
        assert isinstance(profile, AvatarProfile)
        rows += [("armature", profile.rig.armature), ("rig preset", profile.rig.preset),
                 ("mapped bones", len(profile.rig.bone_map))]
        kind = "avatar profile"
    if body.missing:
        rows.append(("missing", [f"{m.name} ({m.reason})" for m in body.missing]))
    return FileSummary(str(path), kind, tuple(rows))
