"""UserProfile and AvatarProfile, and their JSON files.

Both profiles are a :class:`BodyModel` plus what their side needs. A file carries a schema name
and version and is validated on load: a bad file gives one :class:`ProfileError` naming the field
(``body.bones.forearm_l.x_axis[1]: expected a finite number, got NaN``), never a traceback from
deep inside. Floats are written with ``repr`` precision, so a save/load round trip is exact.

Values are finite and within bounds no body reaches (:data:`MAX_EXTENT`, :data:`MIN_SIZE`,
:data:`MAX_VERTEBRAE`, ...): a sacrum 1e300 m high or a 1e6 m pelvis is an error naming the
bound, not a body to solve. Files are read through core/formats/files.py (encodings, nesting,
numbers beyond any float) and written atomically under a unique temporary name.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from ..conventions import ORTHONORMAL_TOLERANCE
from ..geometry import transforms
from ..model.body_model import (
    MESH_LAYOUTS,
    BodyModel,
    Capsule,
    CrudeMesh,
    MeshPoint,
    MissingPart,
    Skeleton,
    Sphere,
)
from ..model.humanoid import Topology
from .avatar_skin import AvatarSkin, read_skin, skin_to_json
from .files import parse_json, read_text, write_text_atomically
from .frame import TRACKER_ROLES

Array = NDArray[np.float64]
T = TypeVar("T")

USER_SCHEMA = "selfcontact_retarget.user_profile"
AVATAR_SCHEMA = "selfcontact_retarget.avatar_profile"
SCHEMA_VERSION = 1
"""The user profile's schema version."""
AVATAR_SCHEMA_VERSION = 3
"""The avatar profile's schema version (2: the skin; 3: the skin's rig, the bones driven by
constraints and the B-bones it deforms with)."""

_AVATAR_VERSION_ADDS = {1: "the avatar's skin", 2: "the skin's B-bones and constraint-driven "
                        "bones (a Rigify skin that matches what Blender shows)"}
"""What each avatar schema version after an old one adds, for the message that says to
recalibrate."""

MAX_EXTENT = 100.0
"""Metres: no bone head, length, radius, point or tracker offset in a profile is larger."""
MIN_SIZE = 1e-4
"""Metres: no bone length or radius is smaller."""
MAX_RIG_VALUE = 1e6
"""Largest entry of a rig's rest and armature matrices (armature units, whatever their scale)."""
MAX_READING = 1e9
"""Largest raw flex-sensor reading of a glove calibration."""
MAX_FLEXION = 2.0 * math.pi
"""Radians: the largest flexion a fist may give."""
MAX_VERTEBRAE = 64
"""The most vertebrae a profile's spine may have."""


class ProfileError(ValueError):
    """A profile file or document that does not match its schema; the message names the field."""


# ---------------------------------------------------------------------------- profile types


@dataclass(frozen=True, eq=False)
class TrackerMount:
    """How one tracker sits on the performer, measured at calibration.

    ``bone`` is the bone it rides on; ``bone_in_tracker`` (4, 4) is that bone's frame in the
    tracker's frame; ``joints`` maps joint names to their positions (3,) in the tracker's frame
    (for example the elbow seen from the upper-arm tracker)."""

    role: str
    bone: str
    bone_in_tracker: Array
    joints: Mapping[str, Array] = field(default_factory=dict)


@dataclass(frozen=True)
class CurlCalibration:
    """A flex-sensor channel's open-hand and fist readings and the flexion (radians) a fist
    gives; readings in between map linearly."""

    channel: str
    open_value: float
    fist_value: float
    fist_flexion: float

    def flexion(self, reading: float) -> float:
        """Flexion angle (radians) for a raw sensor ``reading``, clamped to [0, fist]."""
        span = self.fist_value - self.open_value
        if span == 0:
            return 0.0
        t = min(max((reading - self.open_value) / span, 0.0), 1.0)
        return t * self.fist_flexion


@dataclass(frozen=True, eq=False)
class UserProfile:
    """The calibrated performer: body model, tracker mounts, standing sacrum height (metres),
    glove calibration, and free-form ``metadata`` (strings and numbers)."""

    body: BodyModel
    trackers: tuple[TrackerMount, ...] = ()
    sacrum_height: float = 1.0
    curls: tuple[CurlCalibration, ...] = ()
    name: str = "performer"
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def tracker(self, role: str) -> TrackerMount | None:
        return next((t for t in self.trackers if t.role == role), None)


@dataclass(frozen=True, eq=False)
class RigBinding:
    """How an avatar's armature maps onto the canonical humanoid.

    ``bone_map`` maps canonical bone names to rig bone names (only mapped bones are driven);
    ``rig_rest`` maps rig bone names to their rest matrices (4, 4) in armature space;
    ``armature_matrix`` (4, 4) is the armature object's world matrix at calibration."""

    armature: str
    preset: str
    bone_map: Mapping[str, str]
    rig_rest: Mapping[str, Array] = field(default_factory=dict)
    armature_matrix: Array = field(default_factory=lambda: np.eye(4))
    source_file: str = ""


@dataclass(frozen=True, eq=False)
class AvatarProfile:
    """A calibrated avatar: body model, rig binding, standing sacrum height (metres),
    free-form ``metadata`` and its ``skin`` (None for a profile made without a mesh)."""

    body: BodyModel
    rig: RigBinding
    sacrum_height: float
    name: str = "avatar"
    metadata: Mapping[str, Any] = field(default_factory=dict)
    skin: AvatarSkin | None = None


Profile = UserProfile | AvatarProfile


# ------------------------------------------------------------------------------- writing


def _vec(v: Array) -> list[float]:
    return [float(x) for x in np.asarray(v).ravel()]


def _matrix(m: Array) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(m)]


def body_to_json(body: BodyModel) -> dict[str, Any]:
    """The JSON document of a body model."""
    sk = body.skeleton
    topo = sk.topology
    bones = {}
    for i, bone in enumerate(topo.bones):
        f = sk.rest_frames[i]
        bones[bone.name] = {"head": _vec(f[:3, 3]), "x_axis": _vec(f[:3, 0]),
                            "y_axis": _vec(f[:3, 1]), "z_axis": _vec(f[:3, 2]),
                            "length": float(sk.lengths[i])}
    return {
        "topology": {"vertebrae": topo.vertebrae, "clavicle_vertebra": topo.clavicle_vertebra,
                     "fingers": topo.fingers},
        "bones": bones,
        "capsules": {c.name: {"bone": c.bone, "radius_head": float(c.radius_head),
                              "radius_tail": float(c.radius_tail)} for c in body.capsules},
        "spheres": {s.name: {"bone": s.bone, "center": _vec(s.center),
                             "radius": float(s.radius)} for s in body.spheres},
        "meshes": {m.name: {"points": {p.name: {"bone": p.bone, "position": _vec(p.position)}
                                       for p in m.points},
                            "triangles": [[int(i) for i in t] for t in m.triangles]}
                   for m in body.meshes},
        "missing": {m.name: m.reason for m in body.missing},
    }


def profile_to_json(profile: Profile) -> dict[str, Any]:
    """The JSON document of a user or avatar profile."""
    if isinstance(profile, UserProfile):
        return {
            "schema": USER_SCHEMA, "version": SCHEMA_VERSION, "name": profile.name,
            "body": body_to_json(profile.body),
            "trackers": {t.role: {"bone": t.bone, "bone_in_tracker": _matrix(t.bone_in_tracker),
                                  "joints": {j: _vec(p) for j, p in t.joints.items()}}
                         for t in profile.trackers},
            "sacrum_height": float(profile.sacrum_height),
            "curls": {c.channel: {"open": float(c.open_value), "fist": float(c.fist_value),
                                  "fist_flexion": float(c.fist_flexion)} for c in profile.curls},
            "metadata": dict(profile.metadata),
        }
    rig = profile.rig
    return {
        "schema": AVATAR_SCHEMA, "version": AVATAR_SCHEMA_VERSION, "name": profile.name,
        "body": body_to_json(profile.body),
        "rig": {"armature": rig.armature, "preset": rig.preset, "source_file": rig.source_file,
                "bone_map": dict(rig.bone_map),
                "rig_rest": {b: _matrix(m) for b, m in rig.rig_rest.items()},
                "armature_matrix": _matrix(rig.armature_matrix)},
        "sacrum_height": float(profile.sacrum_height),
        "metadata": dict(profile.metadata),
        "skin": None if profile.skin is None else skin_to_json(profile.skin,
                                                               profile.body.topology),
    }


def dumps_profile(profile: Profile) -> str:
    """Profile as JSON text (``allow_nan`` off: a NaN can never be written)."""
    return json.dumps(profile_to_json(profile), indent=1, allow_nan=False)


def save_profile(profile: Profile, path: str | os.PathLike[str]) -> None:
    """Write ``profile`` to ``path`` atomically (a unique temporary file in the same folder,
    synced, renamed over it: concurrent savers never fail, the last one wins)."""
    write_text_atomically(path, dumps_profile(profile))


# ------------------------------------------------------------------------------- reading


class _Field:
    """A JSON value and its path, with typed accessors that raise ProfileError naming it."""

    def __init__(self, value: Any, path: str) -> None:
        self.value = value
        self.path = path

    def fail(self, expected: str) -> ProfileError:
        return ProfileError(f"{self.path}: expected {expected}, got {_describe(self.value)}")

    def __getitem__(self, key: str) -> _Field:
        obj = self.object()
        if key not in obj:
            raise ProfileError(f"{self._child(key)}: missing field")
        return _Field(obj[key], self._child(key))

    def get(self, key: str, default: Any) -> _Field:
        obj = self.object()
        return _Field(obj.get(key, default), self._child(key))

    def _child(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def object(self) -> dict[str, Any]:
        if not isinstance(self.value, dict):
            raise self.fail("an object")
        return self.value

    def items(self) -> list[tuple[str, _Field]]:
        return [(k, _Field(v, self._child(k))) for k, v in self.object().items()]

    def list(self) -> list[_Field]:
        if not isinstance(self.value, list):
            raise self.fail("a list")
        return [_Field(v, f"{self.path}[{i}]") for i, v in enumerate(self.value)]

    def string(self) -> str:
        if not isinstance(self.value, str):
            raise self.fail("a string")
        return self.value

    def boolean(self) -> bool:
        if not isinstance(self.value, bool):
            raise self.fail("true or false")
        return self.value

    def integer(self) -> int:
        if isinstance(self.value, bool) or not isinstance(self.value, int):
            raise self.fail("an integer")
        return self.value

    def number(self, bound: float | None = None) -> float:
        """A finite number, within +-``bound`` if given."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail("a finite number")
        try:
            x = float(v)
        except OverflowError:  # an integer beyond any float
            raise self.fail("a finite number") from None
        if not math.isfinite(x):
            raise self.fail("a finite number")
        if bound is not None and abs(x) > bound:
            raise self.fail(f"a number within +-{bound:g}")
        return x

    def length(self) -> float:
        """A length or radius in metres, in [MIN_SIZE, MAX_EXTENT]."""
        x = self.number()
        if not MIN_SIZE <= x <= MAX_EXTENT:
            raise self.fail(f"a length in metres in [{MIN_SIZE:g}, {MAX_EXTENT:g}]")
        return x

    def vector(self, size: int, bound: float | None = None) -> Array:
        items = self.list()
        if len(items) != size:
            raise self.fail(f"a list of {size} finite numbers")
        return np.array([item.number(bound) for item in items])

    def matrix(self, rows: int, cols: int, bound: float | None = None) -> Array:
        items = self.list()
        if len(items) != rows:
            raise self.fail(f"a {rows} x {cols} matrix (a list of {rows} rows)")
        return np.array([row.vector(cols, bound) for row in items])


def _describe(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    try:
        text = json.dumps(value, allow_nan=True) if not isinstance(value, float) else \
            repr(value)
    except ValueError:  # an integer too long to print
        return "an integer of thousands of digits"
    return text if len(text) <= 60 else text[:57] + "..."


def _bone_name(field_: _Field, topology: Topology) -> str:
    name = field_.string()
    if name not in topology.bone_index:
        raise ProfileError(f"{field_.path}: '{name}' is not a bone of {topology.describe()}")
    return name


def _read_topology(f: _Field) -> Topology:
    vertebrae = f["vertebrae"].integer()
    if vertebrae > MAX_VERTEBRAE:
        raise f["vertebrae"].fail(f"at most {MAX_VERTEBRAE} vertebrae")
    clavicle = f["clavicle_vertebra"].integer()
    fingers = f["fingers"].boolean()
    try:
        return Topology(vertebrae=vertebrae, clavicle_vertebra=clavicle, fingers=fingers)
    except ValueError as exc:
        raise ProfileError(f"{f.path}: {exc}") from exc


def _read_skeleton(f: _Field, topology: Topology) -> Skeleton:
    bones = f.object()
    unknown = [name for name in bones if name not in topology.bone_index]
    if unknown:
        raise ProfileError(f"{f.path}.{unknown[0]}: '{unknown[0]}' is not a bone of "
                           f"{topology.describe()}")
    frames = np.zeros((len(topology.bones), 4, 4))
    lengths = np.zeros(len(topology.bones))
    for i, bone in enumerate(topology.bones):
        b = f[bone.name]
        axes = [b[key].vector(3, 2.0) for key in ("x_axis", "y_axis", "z_axis")]
        rotation = np.stack(axes, axis=-1)
        if not transforms.is_rotation(rotation, ORTHONORMAL_TOLERANCE):
            raise ProfileError(f"{b.path}: x_axis, y_axis and z_axis must be orthonormal and "
                               "right-handed (y = z cross x)")
        frames[i] = transforms.rigid_from_rotation_translation(rotation,
                                                               b["head"].vector(3, MAX_EXTENT))
        lengths[i] = b["length"].length()
    return Skeleton(topology, frames, lengths)


def _read_capsules(f: _Field, topology: Topology) -> tuple[Capsule, ...]:
    capsules = []
    for name, c in f.items():
        bone = _bone_name(c["bone"], topology)
        if bone != name:
            raise ProfileError(f"{c.path}.bone: a capsule is named after its bone; expected "
                               f"'{name}', got '{bone}'")
        capsules.append(Capsule(bone, c["radius_head"].length(), c["radius_tail"].length()))
    return tuple(capsules)


def _read_spheres(f: _Field, topology: Topology) -> tuple[Sphere, ...]:
    return tuple(Sphere(name, _bone_name(s["bone"], topology), s["center"].vector(3, MAX_EXTENT),
                        s["radius"].length()) for name, s in f.items())


def _read_meshes(f: _Field, topology: Topology) -> tuple[CrudeMesh, ...]:
    meshes = []
    for name, m in f.items():
        layout = MESH_LAYOUTS.get(name)
        if layout is None:
            raise ProfileError(f"{m.path}: '{name}' is not a crude mesh (expected one of "
                               f"{sorted(MESH_LAYOUTS)})")
        points_field = m["points"]
        stored = points_field.object()
        wrong = [p for p in stored if p not in layout.point_names]
        if wrong:
            raise ProfileError(f"{points_field.path}.{wrong[0]}: not a point of the {name} mesh "
                               f"(expected {list(layout.point_names)})")
        points = []
        for point_name in layout.point_names:
            p = points_field[point_name]
            points.append(MeshPoint(point_name, _bone_name(p["bone"], topology),
                                    p["position"].vector(3, MAX_EXTENT)))
        triangles = []
        for t in m["triangles"].list():
            items = t.list()
            if len(items) != 3:
                raise t.fail("3 point indices")
            index = [i.integer() for i in items]
            if min(index) < 0 or max(index) >= len(points):
                raise t.fail(f"indices in 0..{len(points) - 1}")
            triangles.append(index)
        if not triangles:
            raise m["triangles"].fail("at least one triangle")
        meshes.append(CrudeMesh(name, tuple(points), np.array(triangles, dtype=np.int64)))
    return tuple(meshes)


def _read_body(f: _Field) -> BodyModel:
    topology = _read_topology(f["topology"])
    skeleton = _read_skeleton(f["bones"], topology)
    missing = tuple(MissingPart(name, reason.string())
                    for name, reason in f.get("missing", {}).items())
    try:
        return BodyModel(skeleton, _read_capsules(f["capsules"], topology),
                         _read_spheres(f["spheres"], topology),
                         _read_meshes(f["meshes"], topology), missing)
    except ValueError as exc:
        if isinstance(exc, ProfileError):
            raise
        raise ProfileError(f"{f.path}: {exc}") from exc


def _read_rigid(f: _Field, bound: float) -> Array:
    m = f.matrix(4, 4, bound)
    if not (transforms.is_rotation(m[:3, :3], ORTHONORMAL_TOLERANCE)
            and np.allclose(m[3], [0, 0, 0, 1])):
        raise f.fail("a rigid 4 x 4 matrix (orthonormal rotation, last row 0 0 0 1)")
    return m


def _read_trackers(f: _Field, topology: Topology) -> tuple[TrackerMount, ...]:
    mounts = []
    for role, t in f.items():
        if role not in TRACKER_ROLES:
            raise ProfileError(f"{t.path}: '{role}' is not a tracker role (expected one of "
                               f"{list(TRACKER_ROLES)})")
        joints = {}
        for joint, p in t["joints"].items():
            if joint not in topology.joint_owner:
                raise ProfileError(f"{p.path}: '{joint}' is not a joint of "
                                   f"{topology.describe()}")
            joints[joint] = p.vector(3, MAX_EXTENT)
        mounts.append(TrackerMount(role, _bone_name(t["bone"], topology),
                                   _read_rigid(t["bone_in_tracker"], MAX_EXTENT), joints))
    return tuple(mounts)


def _read_curls(f: _Field) -> tuple[CurlCalibration, ...]:
    return tuple(CurlCalibration(channel, c["open"].number(MAX_READING),
                                 c["fist"].number(MAX_READING),
                                 c["fist_flexion"].number(MAX_FLEXION))
                 for channel, c in f.items())


def _read_metadata(f: _Field) -> dict[str, Any]:
    return dict(f.object())


def _read_user(doc: _Field) -> UserProfile:
    body = _read_body(doc["body"])
    return UserProfile(
        body=body,
        trackers=_read_trackers(doc["trackers"], body.topology),
        sacrum_height=doc["sacrum_height"].length(),
        curls=_read_curls(doc.get("curls", {})),
        name=doc["name"].string(),
        metadata=_read_metadata(doc.get("metadata", {})),
    )


def _read_avatar(doc: _Field) -> AvatarProfile:
    body = _read_body(doc["body"])
    r = doc["rig"]
    bone_map = {}
    for canonical, rig_name in r["bone_map"].items():
        _bone_name(_Field(canonical, rig_name.path), body.topology)
        bone_map[canonical] = rig_name.string()
    rig = RigBinding(
        armature=r["armature"].string(), preset=r["preset"].string(), bone_map=bone_map,
        rig_rest={name: _read_rigid(m, MAX_RIG_VALUE)
                  for name, m in r.get("rig_rest", {}).items()},
        armature_matrix=r["armature_matrix"].matrix(4, 4, MAX_RIG_VALUE),
        source_file=r.get("source_file", "").string(),
    )
    skin = doc.get("skin", None)
    return AvatarProfile(body=body, rig=rig, sacrum_height=doc["sacrum_height"].length(),
                         name=doc["name"].string(),
                         metadata=_read_metadata(doc.get("metadata", {})),
                         skin=None if skin.value is None else read_skin(skin, body.topology))


_READERS: dict[str, Callable[[_Field], Profile]] = {USER_SCHEMA: _read_user,
                                                   AVATAR_SCHEMA: _read_avatar}


def profile_from_json(data: Any, expect: type[T] | None = None) -> Profile:
    """Profile from a parsed JSON document; ``expect`` (UserProfile or AvatarProfile) refuses the
    other kind with a clear error."""
    doc = _Field(data, "")
    schema = doc["schema"].string()
    reader = _READERS.get(schema)
    if reader is None:
        raise ProfileError(f"schema: '{schema}' is not a profile schema (expected "
                           f"'{USER_SCHEMA}' or '{AVATAR_SCHEMA}')")
    version = doc["version"].integer()
    expected = AVATAR_SCHEMA_VERSION if schema == AVATAR_SCHEMA else SCHEMA_VERSION
    if schema == AVATAR_SCHEMA and version < expected:
        adds = _AVATAR_VERSION_ADDS.get(version, "the avatar's skin")
        raise ProfileError(f"version: this avatar profile has schema version {version}, "
                           f"without {adds} that version {expected} adds; "
                           "recalibrate the avatar (Calibrate Avatar in the Self-Contact "
                           "panel, or python -m selfcontact_retarget calibrate-avatar)")
    if version != expected:
        raise ProfileError(f"version: schema version {version} is not supported (this version "
                           f"of selfcontact_retarget reads version {expected})")
    profile = reader(doc)
    if expect is not None and not isinstance(profile, expect):
        raise ProfileError(f"schema: expected a {expect.__name__}, got '{schema}'")
    return profile


def loads_profile(text: str, source: str = "<text>", expect: type[T] | None = None) -> Profile:
    """Profile from JSON text; ``source`` names it in errors."""
    # NaN and Infinity parse here so that the field check below can name where they are.
    data = parse_json(text, source, ProfileError)
    try:
        return profile_from_json(data, expect)
    except ProfileError as exc:
        raise ProfileError(f"{source}: {exc}") from exc


def load_profile(path: str | os.PathLike[str], expect: type[T] | None = None) -> Profile:
    """Read and validate a profile file."""
    p = Path(path)
    return loads_profile(read_text(p, ProfileError), str(p), expect)


def load_user_profile(path: str | os.PathLike[str]) -> UserProfile:
    profile = load_profile(path, UserProfile)
    assert isinstance(profile, UserProfile)
    return profile


def load_avatar_profile(path: str | os.PathLike[str]) -> AvatarProfile:
    profile = load_profile(path, AvatarProfile)
    assert isinstance(profile, AvatarProfile)
    return profile
