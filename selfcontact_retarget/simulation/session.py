"""A simulated session: the performer calibrates and performs, wearing their devices, and every
frame comes with its ground truth.

In memory: :func:`simulate` returns a :class:`Session` (the performer, their devices, the true
user and avatar profiles, one :class:`Recording` per calibration step and one for the
performance). On disk: :func:`write_session` (or :func:`simulate_session`) writes::

    DIR/calibration/<step>.take     one take per calibration step, metadata["step"] = its name
    DIR/performance.take            the scripted performance (not for script "calibration")
    DIR/truth/profile.json          the true body and exact mounts, as a UserProfile
    DIR/truth/avatar.json           the same body as an AvatarProfile (rig preset "simulated")
    DIR/truth/poses.npz             performance truth: times (F,), frames (F, B, 4, 4),
                                    lengths (F, B), bone_names (B,), contact_names (K,),
                                    contact_gaps (F, K) metres
    DIR/truth/contacts.json         per scripted contact: its hold, target and true gaps

Scripts: ``calibration`` (the calibration only), ``contacts`` (calibration, then the scripted
self-contacts), ``free`` (calibration, then free motion), ``all`` (calibration, contacts and free
motion) and ``bvh:PATH`` (calibration, then a BVH clip). The same arguments give the same bytes.
"""

from __future__ import annotations

import io
import json
import logging
import os
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..core.formats.profiles import AvatarProfile, RigBinding, UserProfile, save_profile
from ..core.formats.take import TakeHeader, write_take_arrays
from ..core.model.calibration_steps import CALIBRATION_STEPS, CalibrationStep
from ..core.model.surface import SurfaceElements
from .bodies import Performer, performer_body
from .motion_calibration import calibration_clip
from .motion_contacts import CONTACT_SCRIPTS, contact_clip
from .motions import FREE_SCRIPTS, RATE, Clip, ContactSpec, Stage, free_clip, neutral_clip, sequence
from .touch import Toucher
from .wearables import (
    DeviceStreams,
    NoiseSettings,
    Wearables,
    curl_calibrations,
    draw_wearables,
    read_devices,
    tracker_mounts,
)

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

SCRIPTS = ("calibration", "contacts", "free", "all")
CONTACT_DISTANCE = 0.002
"""Metres: a gap at or below this counts as touching."""
STEP_PAUSE = 1.5
"""Seconds between two calibration captures on the session clock."""


@dataclass(frozen=True, eq=False)
class ContactTruth:
    """A scripted contact's ground truth: hold times (seconds) and frames (inclusive), the
    target's label and element, and the true gap (F,) metres at every frame of its recording
    (signed: negative is inside)."""

    name: str
    toucher: str
    target: str
    element: str
    hold_start: int
    hold_end: int
    start_time: float
    end_time: float
    gaps: Array
    holding: NDArray[np.bool_]
    """(F,) frames where this toucher is scripted on this element (this hold or another)."""

    @property
    def max_gap_during_hold(self) -> float:
        return float(np.max(np.abs(self.gaps[self.hold_start:self.hold_end + 1])))

    @property
    def min_gap_outside_hold(self) -> float:
        """The smallest gap where no hold of this toucher on this element is scripted."""
        outside = self.gaps[~self.holding]
        return float(np.min(outside)) if outside.size else float("inf")


@dataclass(frozen=True, eq=False)
class Recording:
    """One stream: ``times`` (F,), the true pose ``frames`` (F, B, 4, 4) and ``lengths``
    (F, B), the local rotations it was built from (F, B, 3, 3), the device readings, and the
    contacts scripted in it."""

    name: str
    step: CalibrationStep | None
    times: Array
    frames: Array
    lengths: Array
    local: Array
    streams: DeviceStreams
    contacts: tuple[ContactTruth, ...] = ()

    def __len__(self) -> int:
        return len(self.times)


@dataclass(frozen=True, eq=False)
class Session:
    """Everything simulated: who, what they wear, their true profiles and the recordings."""

    performer: Performer
    wearables: Wearables
    profile: UserProfile
    avatar: AvatarProfile
    calibration: tuple[Recording, ...]
    performance: Recording | None
    seed: int
    script: str
    noise: str

    def recording(self, step: str) -> Recording:
        for r in self.calibration:
            if r.name == step:
                return r
        raise KeyError(f"the session has no calibration capture '{step}'")


@dataclass(frozen=True)
class SessionPaths:
    """What :func:`write_session` wrote."""

    root: Path
    calibration: tuple[Path, ...]
    performance: Path | None
    profile: Path
    avatar: Path
    poses: Path
    contacts: Path

    def all(self) -> tuple[Path, ...]:
        extra = () if self.performance is None else (self.performance,)
        return (*self.calibration, *extra, self.profile, self.avatar, self.poses, self.contacts)


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(name.encode())]))


def true_profiles(performer: Performer, wearables: Wearables) -> tuple[UserProfile,
                                                                        AvatarProfile]:
    """The true body as a UserProfile (exact mounts, true curl ranges) and as an
    AvatarProfile (rig preset "simulated", every canonical bone mapped to itself)."""
    name = performer.name
    profile = UserProfile(performer.body, tracker_mounts(performer, wearables),
                          performer.sacrum_height, curl_calibrations(wearables) if
                          wearables.curls else (), name=f"simulated {name}",
                          metadata={"source": "simulation", "body": name})
    sk = performer.skeleton
    bones = sk.topology.bone_names
    rig = RigBinding(armature=f"simulated_{name}", preset="simulated",
                     bone_map={b: b for b in bones},
                     rig_rest={b: sk.rest_frames[i] for i, b in enumerate(bones)})
    avatar = AvatarProfile(performer.body, rig, performer.sacrum_height,
                           name=f"simulated {name}", metadata={"source": "simulation",
                                                                "body": name})
    return profile, avatar


def simulate(body: str | Performer = "default", seed: int = 0, script: str = "all",
             noise: str | NoiseSettings = "realistic", calibration: bool = True,
             steps: tuple[CalibrationStep, ...] | None = None, splay: bool = False,
             progress: Callable[[str], None] | None = None) -> Session:
    """Simulate a session in memory (see the module docstring for ``script``).

    ``calibration`` False skips the calibration captures (faster when only a performance is
    wanted); ``steps`` limits them to some steps; ``progress`` is called with a line of text
    as each part is done."""
    performer = body if isinstance(body, Performer) else performer_body(body)
    settings = noise if isinstance(noise, NoiseSettings) else NoiseSettings.named(noise)
    noise_name = noise if isinstance(noise, str) else "custom"
    clip = performance_clip(performer, script)
    wearables = draw_wearables(performer, _rng(seed, "wearables"), splay=splay)
    profile, avatar = true_profiles(performer, wearables)
    stage = Stage(performer)
    recordings = []
    if calibration:
        clock = 0.0
        for k, step in enumerate(steps if steps is not None else CALIBRATION_STEPS):
            c = calibration_clip(stage, step, phase=0.7 * k)
            recordings.append(_record(performer, wearables, stage, c, step, clock, settings,
                                      _rng(seed, step.name)))
            clock += len(c) / RATE + STEP_PAUSE
        if progress:
            progress(f"calibration: {len(recordings)} captures")
    performance = None
    if clip is not None:
        performance = _record(performer, wearables, stage, clip, None, 0.0, settings,
                              _rng(seed, "performance"))
        if progress:
            progress(f"performance: {len(performance)} frames, "
                     f"{len(performance.contacts)} scripted contacts")
    return Session(performer, wearables, profile, avatar, tuple(recordings), performance, seed,
                   script, noise_name)


def performance_clip(performer: Performer, script: str) -> Clip | None:
    """The performance of ``script`` (None for "calibration")."""
    if script.startswith("bvh:"):
        from .bvh import bvh_clip, read_bvh

        path = script[4:]
        if not path:
            raise ValueError("script 'bvh:PATH' needs a path after 'bvh:'")
        return bvh_clip(Stage(performer), read_bvh(path))
    if script not in SCRIPTS:
        raise ValueError(f"unknown script '{script}'; expected one of {list(SCRIPTS)} or "
                         "'bvh:PATH'")
    if script == "calibration":
        return None
    stage = Stage(performer)
    clips = [neutral_clip(stage, 45)]
    if script in ("contacts", "all"):
        for k, (name, setup) in enumerate(CONTACT_SCRIPTS):
            clips.append(contact_clip(stage, name, setup))
            # Back to standing at ease between contacts, so no two holds blend into a
            # path that brushes a hand past another target.
            clips.append(neutral_clip(stage, 20, phase=0.5 * k))
    if script in ("free", "all"):
        for name, build, seconds in FREE_SCRIPTS:
            clips.append(free_clip(stage, name, build, seconds))
    clips.append(neutral_clip(stage, 45, phase=1.0))
    return sequence(clips)


def _record(performer: Performer, wearables: Wearables, stage: Stage, clip: Clip,
            step: CalibrationStep | None, start: float, noise: NoiseSettings,
            rng: np.random.Generator) -> Recording:
    pose = stage.rig.pose(clip.local, clip.root)
    times = start + np.arange(len(clip)) / RATE
    streams = read_devices(performer, wearables, pose.frames, clip.local, RATE, noise, rng)
    contacts = contact_truth(performer, pose.frames, pose.lengths, clip.contacts, times)
    return Recording(clip.name if step is None else step.name, step, times, pose.frames,
                     np.array(pose.lengths), clip.local, streams, contacts)


def toucher_points(performer: Performer, frames: Array, spec: ContactSpec) -> Array:
    """World position (F, 3) of a contact's toucher point."""
    if spec.toucher.startswith("elbow_"):
        index = performer.topology.bone_index[f"forearm_{spec.toucher[-1]}"]
        return frames[:, index, :3, 3]
    parts = spec.toucher.split("_")
    if parts[0] == "palm":
        return Toucher(parts[1]).world(performer.body, frames)
    return Toucher(parts[2], parts[0]).world(performer.body, frames)


def contact_truth(performer: Performer, frames: Array, lengths: Array,
                  specs: tuple[ContactSpec, ...], times: Array) -> tuple[ContactTruth, ...]:
    """The true gap of each scripted contact at every frame, from the true body: the signed
    distance from the toucher point to the target element (for a crude mesh, its nearest
    triangle), less the toucher's radius."""
    if not specs:
        return ()
    from ..core.model.pose import BodyPose

    everything = SurfaceElements.from_body(performer.body)
    pose = BodyPose(performer.topology, frames, lengths)
    out = []
    for spec in specs:
        element = spec.target.element
        wanted = [n for k, n in enumerate(everything.names)
                  if n == element or everything.meshes[k] == element]
        if not wanted:
            raise ValueError(f"contact '{spec.name}': no surface element '{element}'")
        # Only the target's elements (and the floor, which every set has).
        elements = SurfaceElements.from_body(performer.body, only=wanted)
        posed = elements.at_pose(pose)
        columns = [elements.index[n] for n in wanted]
        points = toucher_points(performer, frames, spec)
        closest = posed.closest(points[:, None, :])
        d = closest.distances[:, 0, columns]
        nearest = np.argmin(np.abs(d), axis=-1)
        gaps = d[np.arange(len(d)), nearest]
        if any(elements.meshes[k] == element for k in columns):
            # A crude mesh is an open sheet: "behind" a triangle far away is not "inside".
            gaps = np.abs(gaps)
        gaps = gaps - spec.toucher_radius
        mid = (spec.hold_start + spec.hold_end) // 2
        holding = np.zeros(len(frames), dtype=bool)
        for other in specs:
            if other.toucher == spec.toucher and other.target.element == element:
                holding[other.hold_start:other.hold_end + 1] = True
        out.append(ContactTruth(spec.name, spec.toucher, spec.target.label,
                                elements.names[columns[nearest[mid]]], spec.hold_start,
                                spec.hold_end, float(times[spec.hold_start]),
                                float(times[spec.hold_end]), gaps, holding))
    return tuple(out)


# ------------------------------------------------------------------------------- writing


def _header(session: Session, recording: Recording) -> TakeHeader:
    s = recording.streams
    metadata = {"generator": "selfcontact_retarget.simulation", "body": session.performer.name,
                "seed": session.seed, "noise": session.noise, "script": session.script}
    if recording.step is not None:
        metadata["step"] = recording.step.name
    return TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                      splays=s.splay_names, rate=RATE, metadata=metadata)


def write_recording(session: Session, recording: Recording, path: Path) -> None:
    s = recording.streams
    write_take_arrays(path, _header(session, recording), recording.times, s.poses,
                      s.pose_valid, s.markers, s.marker_valid, s.curls, s.splays)


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An .npz with fixed member timestamps, so the same arrays give the same bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buffer.getvalue())


def _check_free(root: Path) -> None:
    calib_dir = root / "calibration"
    existing = [p for p in (root / "performance.take", root / "truth" / "profile.json")
                if p.exists()] + (sorted(calib_dir.glob("*.take")) if calib_dir.exists()
                                  else [])
    if existing:
        raise FileExistsError(f"{root} already holds a session ({existing[0]}); choose a new "
                              "folder")
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")


def write_session(session: Session, out_dir: str | os.PathLike[str]) -> SessionPaths:
    """Write a session folder (see the module docstring). Existing takes are never
    overwritten: the folder must not already hold a session."""
    root = Path(out_dir)
    calib_dir = root / "calibration"
    truth_dir = root / "truth"
    _check_free(root)
    calib_dir.mkdir(parents=True, exist_ok=True)
    truth_dir.mkdir(parents=True, exist_ok=True)
    calibration = []
    for recording in session.calibration:
        path = calib_dir / f"{recording.name}.take"
        write_recording(session, recording, path)
        calibration.append(path)
    performance_path = None
    perf = session.performance
    if perf is not None:
        performance_path = root / "performance.take"
        write_recording(session, perf, performance_path)
    profile_path = truth_dir / "profile.json"
    avatar_path = truth_dir / "avatar.json"
    save_profile(session.profile, profile_path)
    save_profile(session.avatar, avatar_path)
    poses_path = truth_dir / "poses.npz"
    contacts_path = truth_dir / "contacts.json"
    bones = np.array(session.performer.topology.bone_names)
    if perf is not None:
        names = np.array([c.name for c in perf.contacts], dtype=str)
        gaps = (np.stack([c.gaps for c in perf.contacts], axis=-1) if perf.contacts
                else np.zeros((len(perf), 0)))
        _write_npz(poses_path, {"times": perf.times, "frames": perf.frames,
                                "lengths": perf.lengths, "bone_names": bones,
                                "contact_names": names, "contact_gaps": gaps})
    else:
        _write_npz(poses_path, {"times": np.zeros(0), "frames": np.zeros((0, len(bones), 4, 4)),
                                "lengths": np.zeros((0, len(bones))), "bone_names": bones,
                                "contact_names": np.array([], dtype=str),
                                "contact_gaps": np.zeros((0, 0))})
    contacts_doc = {
        "format": "selfcontact_retarget.simulated_contacts", "version": 1,
        "contact_distance": CONTACT_DISTANCE,
        "contacts": [] if perf is None else [
            {"name": c.name, "toucher": c.toucher, "target": c.target, "element": c.element,
             "start_time": c.start_time, "end_time": c.end_time,
             "start_frame": c.hold_start, "end_frame": c.hold_end,
             "max_gap_during_hold": c.max_gap_during_hold,
             "min_gap_outside_hold": c.min_gap_outside_hold}
            for c in perf.contacts],
    }
    contacts_path.write_text(json.dumps(contacts_doc, indent=1), encoding="utf-8")
    return SessionPaths(root, tuple(calibration), performance_path, profile_path, avatar_path,
                        poses_path, contacts_path)


def simulate_session(out_dir: str | os.PathLike[str], body: str = "default", seed: int = 0,
                     script: str = "all", noise: str = "realistic",
                     progress: Callable[[str], None] | None = None) -> SessionPaths:
    """Simulate and write a session folder; returns the paths written."""
    _check_free(Path(out_dir))  # before minutes of work, not after
    session = simulate(body, seed, script, noise, progress=progress)
    return write_session(session, out_dir)
