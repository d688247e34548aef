"""The demo: a simulated performer's contacts retargeted onto the bundled avatars.

:func:`run_demo` simulates a performer session (calibration captures and the contact script),
calibrates the performer from their self-touch captures, puts the bundled sample avatars side by
side in one scene and calibrates each, retargets the contact script onto every avatar and bakes
it into an action, and writes into ``OUT``:

- ``demo.blend``: the avatars with their baked actions (NLA strips named after the take);
- ``report.json``: per avatar, the contact gap of the retargeting and of the baseline that only
  copies the performer's bone orientations (millimetres), and the other quality figures;
- ``contact_sheet.png``: a Workbench render of the avatars side by side at the middle of each
  scripted contact's hold;
- ``session/`` (the simulated captures and take) and ``user.json`` (the calibrated performer).

Only data bundled with the project is used (``assets/avatars``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.formats.profiles import AvatarProfile, save_profile
from ..core.formats.take import read_take
from .bake import BakeResult, bake_frames

__all__ = ["AVATAR_DIR", "DemoAvatar", "KeyFrame", "contact_key_frames", "run_demo",
           "tile_images"]

logger = logging.getLogger(__name__)

AVATAR_DIR = Path(__file__).resolve().parents[2] / "assets" / "avatars"
"""The bundled sample avatars (a source checkout; the built extension leaves them out)."""

SPACING = 0.85
"""Metres between two avatars standing side by side."""

TILE = (840, 500)
"""Pixels of one contact's render (width, height)."""


@dataclass(frozen=True)
class KeyFrame:
    """A moment to show: the contact's name, its take time (s) and the scene frame."""

    name: str
    time: float
    frame: float


@dataclass(frozen=True)
class DemoAvatar:
    """One avatar of the demo: its file, armature, profile and bake."""

    name: str
    source: Path
    armature: str
    profile: AvatarProfile
    bake: BakeResult | None = None


def contact_key_frames(contacts: Sequence[object], first_time: float, frame_start: float,
                       fps: float) -> list[KeyFrame]:
    """The middle of each scripted contact's hold (contacts held at the same time, like both
    hands on the hips, make one key frame named after both), in time order."""
    by_time: dict[float, list[str]] = {}
    for c in contacts:
        mid = round(0.5 * (float(c.start_time) + float(c.end_time)), 6)  # type: ignore[attr-defined]
        by_time.setdefault(mid, []).append(str(c.name))  # type: ignore[attr-defined]
    out = []
    for t, names in sorted(by_time.items()):
        out.append(KeyFrame(_common_name(names), t, frame_start + (t - first_time) * fps))
    return out


def _common_name(names: list[str]) -> str:
    if len(names) == 1:
        return names[0]
    prefix = names[0]
    for n in names[1:]:
        while not n.startswith(prefix):
            prefix = prefix[:-1]
    prefix = prefix.rstrip("_")
    return prefix if len(prefix) >= 4 else " + ".join(names)


def tile_images(tiles: Sequence[np.ndarray], columns: int, background: float = 1.0
                ) -> np.ndarray:
    """RGBA images (H, W, 4) of one size -> one sheet (rows*H, columns*W, 4), row by row from
    the top (images are stored bottom row first, as Blender's pixels are)."""
    if not tiles:
        raise ValueError("no images to tile")
    h, w, c = tiles[0].shape
    for k, t in enumerate(tiles):
        if t.shape != (h, w, c):
            raise ValueError(f"image {k} is {t.shape}, expected {(h, w, c)} like the first")
    rows = math.ceil(len(tiles) / columns)
    sheet = np.full((rows * h, columns * w, c), background, dtype=np.float32)
    for k, t in enumerate(tiles):
        r, col = divmod(k, columns)
        top = (rows - 1 - r) * h  # bottom-up storage: the first row goes to the top
        sheet[top:top + h, col * w:(col + 1) * w] = t
    return sheet


# ------------------------------------------------------------------------------- scene


def _append_avatar(path: Path, name: str) -> bpy.types.Object:
    """Append every object of the .blend at ``path`` into a new collection ``name``; returns
    its armature (renamed ``name``)."""
    with bpy.data.libraries.load(str(path), link=False) as (data_from, data_to):
        data_to.objects = list(data_from.objects)
    collection = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(collection)
    armatures = []
    for obj in data_to.objects:
        if obj is None:
            continue
        collection.objects.link(obj)
        if obj.type == "ARMATURE":
            armatures.append(obj)
    if len(armatures) != 1:
        raise ValueError(f"{path}: expected one armature, found {len(armatures)}")
    armature = armatures[0]
    armature.name = name
    # A profile stored in the file belongs to its armature name there; calibrate afresh.
    armature.selfcontact.avatar_profile_json = ""
    return armature


def _setup_camera(count: int, height: float) -> bpy.types.Object:
    scene = bpy.context.scene
    cam_data = bpy.data.cameras.new("Demo Camera")
    cam_data.type = "ORTHO"
    width = SPACING * count + 0.3
    aspect = TILE[0] / TILE[1]
    cam_data.ortho_scale = max(width, (height + 0.35) * aspect)
    camera = bpy.data.objects.new("Demo Camera", cam_data)
    scene.collection.objects.link(camera)
    # Facing the avatars (they face -Y) from their front, a little from above.
    centre_x = SPACING * (count - 1) / 2.0
    tilt = math.radians(8.0)
    camera.location = (centre_x, -6.0, 0.5 * height + 6.0 * math.tan(tilt) + 0.05)
    camera.rotation_euler = (math.pi / 2 - tilt, 0.0, 0.0)
    scene.camera = camera
    return camera


def _setup_render(out: Path) -> None:
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = TILE
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.film_transparent = False
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "OBJECT"
    shading.show_cavity = True
    world = scene.world or bpy.data.worlds.new("Demo World")
    scene.world = world
    world.color = (1.0, 1.0, 1.0)
    # a white background stays white (the default view transform greys it)
    scene.view_settings.view_transform = "Standard"
    scene.render.filepath = str(out / "frames" / "tile")


def _label(text_obj: bpy.types.Object, text: str) -> None:
    text_obj.data.body = text


def _make_label(x: float, z: float, size: float) -> bpy.types.Object:
    curve = bpy.data.curves.new("Demo Label", "FONT")
    curve.size = size
    curve.align_x = "CENTER"
    label = bpy.data.objects.new("Demo Label", curve)
    label.location = (x, 0.3, z)
    label.rotation_euler = (math.pi / 2, 0.0, 0.0)
    label.color = (0.1, 0.1, 0.1, 1.0)
    bpy.context.scene.collection.objects.link(label)
    return label


def _read_png(path: Path) -> np.ndarray:
    image = bpy.data.images.load(str(path))
    try:
        w, h = image.size
        pixels = np.empty(w * h * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(h, w, 4)
    finally:
        bpy.data.images.remove(image)


def _write_png(pixels: np.ndarray, path: Path) -> None:
    h, w, _ = pixels.shape
    image = bpy.data.images.new("Contact Sheet", w, h, alpha=True)
    try:
        image.pixels.foreach_set(np.ascontiguousarray(pixels, dtype=np.float32).ravel())
        image.filepath_raw = str(path)
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


# -------------------------------------------------------------------------------- demo


def run_demo(out_dir: str | Path, say: Callable[[str], None] = print,
             avatar_files: Sequence[Path] | None = None, body: str = "default", seed: int = 0,
             columns: int = 3) -> dict:
    """Run the whole demo into ``out_dir`` (see the module docstring); returns the report."""
    from .. import register
    from ..calibration.user import calibrate_session
    from ..core.retarget.metrics import quality_report
    from ..production.solving import build_solver
    from ..simulation.session import simulate_session
    from .avatar_ops import calibrate_armature

    start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = sorted(AVATAR_DIR.glob("*.blend")) if avatar_files is None else list(avatar_files)
    if not files:
        raise ValueError(f"no avatars to retarget onto: expected .blend files in {AVATAR_DIR}")
    for stale in ("demo.blend", "report.json", "contact_sheet.png", "user.json"):
        (out / stale).unlink(missing_ok=True)
    session_dir = out / "session"
    if session_dir.exists():
        import shutil

        shutil.rmtree(session_dir)

    def step(text: str) -> None:
        say(f"[{time.perf_counter() - start:6.1f} s] {text}")

    step(f"simulating the performer '{body}' (calibration gestures and the contact script)")
    paths = simulate_session(session_dir, body=body, seed=seed, script="contacts",
                             noise="realistic")
    step("calibrating the performer from their self-touch captures")
    calibration = calibrate_session(session_dir)
    user = calibration.profile
    save_profile(user, out / "user.json")
    if calibration.failures:
        for name, why in calibration.failures.items():
            say(f"  calibration step {name}: {why}")
    assert paths.performance is not None
    take = read_take(paths.performance)
    contacts = json.loads(paths.contacts.read_text(encoding="utf-8"))["contacts"]

    register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    scene = bpy.context.scene
    rate = float(take.header.rate)
    scene.render.fps = max(1, round(rate))
    scene.render.fps_base = scene.render.fps / rate
    scene.frame_start = 1

    avatars: list[DemoAvatar] = []
    for k, path in enumerate(files):
        name = path.stem.removeprefix("mpfb_")
        step(f"calibrating avatar {k + 1}/{len(files)}: {path.name}")
        armature = _append_avatar(path, name)
        bpy.context.view_layer.update()
        result, _ = calibrate_armature(armature)
        avatars.append(DemoAvatar(name, path, armature.name, result.profile))
        # Calibrated where it stood; now stepped aside so the avatars stand in a row.
        armature.location.x += SPACING * k
    bpy.context.view_layer.update()

    report: dict = {"take": paths.performance.name, "frames": len(take),
                    "performer": body, "contact_script": [c["name"] for c in contacts],
                    "avatars": {}}
    baked = []
    for av in avatars:
        step(f"retargeting {len(take)} frames onto {av.name}")
        solver = build_solver(user, av.profile)
        solved, details = solver.solve_with_detail(take)
        quality = quality_report(solver.ego, details).to_json()
        armature = bpy.data.objects[av.armature]
        bake = bake_frames(armature, av.profile, solved, "contacts")
        step(f"  baked into {bake.action!r}: {bake.keys} keys in {bake.seconds:.2f} s; contact "
             f"gap median {quality['contact_gap_mm']['median']:.1f} mm (baseline "
             f"{quality['baseline_contact_gap_mm']['median']:.1f} mm)")
        report["avatars"][av.name] = {
            "file": av.source.name, "armature": av.armature, "action": bake.action,
            "contact_gap_mm": quality["contact_gap_mm"],
            "baseline_contact_gap_mm": quality["baseline_contact_gap_mm"],
            "penetration_mm": quality["penetration_mm"],
            "baseline_penetration_mm": quality["baseline_penetration_mm"],
            "jitter_mm": quality["jitter_mm"], "held_frames": int(solved.held.sum()),
        }
        baked.append(bake)
    scene.frame_end = math.ceil(max(b.frame_end for b in baked))

    step("rendering the contact sheet (Workbench)")
    height = max(float(a.profile.body.skeleton.frame("head")[2, 3]) for a in avatars) + 0.25
    _setup_render(out)
    _setup_camera(len(avatars), height)
    centre_x = SPACING * (len(avatars) - 1) / 2.0
    label = _make_label(centre_x, height + 0.05, 0.12)
    keys = contact_key_frames([_Contact(**c) for c in contacts], float(take.times[0]),
                              float(scene.frame_start), float(scene.render.fps)
                              / float(scene.render.fps_base))
    frames_dir = out / "frames"
    frames_dir.mkdir(exist_ok=True)
    tiles = []
    for i, key in enumerate(keys):
        whole = math.floor(key.frame)
        scene.frame_set(whole, subframe=key.frame - whole)
        _label(label, key.name.replace("_", " "))
        tile_path = frames_dir / f"{i:02d}_{key.name}.png"
        scene.render.filepath = str(tile_path)
        bpy.ops.render.render(write_still=True)
        tiles.append(_read_png(tile_path))
        step(f"  rendered {key.name} (t = {key.time:.2f} s)")
    _write_png(tile_images(tiles, columns), out / "contact_sheet.png")
    report["key_frames"] = [{"name": k.name, "time": k.time, "frame": k.frame} for k in keys]
    scene.frame_set(int(keys[0].frame) if keys else 1)
    _label(label, "")

    blend = out / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
    report["seconds"] = time.perf_counter() - start
    (out / "report.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    step(f"wrote {blend}, {out / 'report.json'} and {out / 'contact_sheet.png'}")
    return report


@dataclass(frozen=True)
class _Contact:
    """A scripted contact as ``truth/contacts.json`` lists it (only the fields used here)."""

    name: str
    start_time: float
    end_time: float

    def __init__(self, name: str, start_time: float, end_time: float, **_: object) -> None:
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "start_time", start_time)
        object.__setattr__(self, "end_time", end_time)
