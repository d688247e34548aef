#!/usr/bin/env python3
"""Render the README's pictures headless from the real add-on (bpy module, Workbench).

    .venv/bin/python scripts/readme_pictures.py [--out docs/pictures] [--clip CLIP.bvh]

Every picture is made by the add-on's own code paths, nothing is staged by hand:

- ``hero.png``: the bundled avatars side by side at the clasped-hands moment of the virtual
  performer's contact script, each calibrated, retargeted and baked (the demo's own run);
- ``batch.png``: the demo's contact renders, every scripted contact on every avatar: what a
  batch of takes onto avatars gives to look at;
- ``live.png``: the average woman puppeteered frame by frame by the live session's own step
  (``LiveSession.tick`` with the live operator's pose writer) from the performer's trackers and
  gloves, the trackers drawn as spheres where they are;
- ``clip.png``: a mocap clip (CMU 05_03, folding arms, BVH) performed by the virtual performer,
  baked onto the woman as an action that plays from the NLA: four of its frames;
- ``skin_closeup.png``: the demo's close-up of each avatar's worst contact measured on the skin
  (what the quality report's skin figures look like).

Each picture is cropped to what was rendered (the white around it cut, the same box for every
tile of one picture), its colours rounded to 64 levels, written as RGB at PNG's strongest
compression and box-downscaled by whole factors until it fits ``--max-kb`` (default 250 KB).
``--demo DIR`` keeps the demo's run in DIR, and a later call with the same DIR renders from it
without running the demo again.
It takes a few minutes (the demo is most of it). Run from the repo root.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from selfcontact_retarget import register  # noqa: E402
from selfcontact_retarget.blender import demo  # noqa: E402
from selfcontact_retarget.blender.avatar_ops import calibrate_armature  # noqa: E402
from selfcontact_retarget.blender.bake import bake_frames, rig_pose_map  # noqa: E402
from selfcontact_retarget.blender.live_ops import ArmaturePoseWriter  # noqa: E402
from selfcontact_retarget.core.formats.profiles import load_user_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import read_take  # noqa: E402
from selfcontact_retarget.production.live import LiveSession  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

WOMAN = REPO / "assets" / "avatars" / "mpfb_female_average_game_engine.blend"
CLIP = REPO.parent / "shared" / "assets" / "motion" / "cmu_005_03_folding_arms.bvh"

log = logging.getLogger("readme_pictures")

MAX_KB = 250.0
"""The most kilobytes one picture may take (``--max-kb``)."""

LEVELS = 64
"""Levels per colour channel in the written pictures (Workbench's shading needs no more)."""


def _one_avatar_scene(out: Path, fps: float) -> tuple[bpy.types.Object, object]:
    """A fresh scene with the calibrated woman, set up to render like the demo."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    armature = demo._append_avatar(WOMAN, "woman")
    bpy.context.view_layer.update()
    profile = calibrate_armature(armature)[0].profile
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = round(fps), round(fps) / fps
    demo._setup_render(out)
    demo._setup_camera(1, float(profile.body.skeleton.frame("head")[2, 3]) + 0.25)
    return armature, profile


def content_box(tiles: list[np.ndarray], margin: int = 12) -> tuple[int, int, int, int]:
    """The rows and columns (r0, r1, c0, c1) holding anything but the white background in any
    of ``tiles`` (RGBA images (H, W, 4) of one size), widened by ``margin`` pixels."""
    drawn = np.zeros(tiles[0].shape[:2], dtype=bool)
    for tile in tiles:
        drawn |= (tile[..., :3] < 0.98).any(axis=-1)
    rows, cols = np.flatnonzero(drawn.any(axis=1)), np.flatnonzero(drawn.any(axis=0))
    if rows.size == 0:
        return 0, drawn.shape[0], 0, drawn.shape[1]
    return (max(0, rows[0] - margin), min(drawn.shape[0], rows[-1] + 1 + margin),
            max(0, cols[0] - margin), min(drawn.shape[1], cols[-1] + 1 + margin))


def cropped(tiles: list[np.ndarray]) -> list[np.ndarray]:
    """``tiles`` cut to their common :func:`content_box`."""
    r0, r1, c0, c1 = content_box(tiles)
    return [tile[r0:r1, c0:c1] for tile in tiles]


def downscale(pixels: np.ndarray, factor: int) -> np.ndarray:
    """An image (H, W, C) -> (H // factor, W // factor, C), each pixel the mean of its
    ``factor`` x ``factor`` block (the last rows and columns that fill no block are dropped)."""
    if factor < 1:
        raise ValueError(f"downscale factor {factor}: expected a whole number >= 1")
    h, w, c = pixels.shape
    h, w = h // factor * factor, w // factor * factor
    blocks = pixels[:h, :w].reshape(h // factor, factor, w // factor, factor, c)
    return blocks.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def save_small(pixels: np.ndarray, path: Path, max_width: int, max_kb: float) -> str:
    """Write ``pixels`` (H, W, 4, bottom row first) to ``path`` as an RGB PNG at most
    ``max_width`` pixels wide, downscaled further until the file is at most ``max_kb``;
    returns a line saying what was written."""
    scene = bpy.context.scene
    scene.view_settings.view_transform = "Standard"  # the pixels are written as they are
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.compression = "PNG", "RGB", 100
    factor = max(1, -(-pixels.shape[1] // max_width))
    while True:
        small = downscale(pixels, factor)
        small[..., :3] = np.round(small[..., :3] * (LEVELS - 1)) / (LEVELS - 1)
        h, w, _ = small.shape
        image = bpy.data.images.new(path.stem, w, h, alpha=True)
        try:
            image.pixels.foreach_set(np.ascontiguousarray(small).ravel())
            image.save_render(str(path), scene=scene)
        finally:
            bpy.data.images.remove(image)
        size_kb = path.stat().st_size / 1024
        if size_kb <= max_kb or w <= 64:
            break
        factor += 1
    return f"wrote {path}: {w} x {h} pixels, {size_kb:.0f} KB"


def _render(path: Path) -> np.ndarray:
    bpy.context.scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return demo._read_png(path)


def live_picture(work: Path, demo_dir: Path, out: Path, key_time: float, max_kb: float) -> str:
    """The woman live at ``key_time`` of the demo's take, ticked frame by frame."""
    take = read_take(demo_dir / "session" / "performance.take")
    user = load_user_profile(demo_dir / "user.json")
    armature, profile = _one_avatar_scene(work, float(take.header.rate))
    writer = ArmaturePoseWriter(armature, rig_pose_map(armature, profile))
    session = LiveSession(build_solver(user, profile), None, writer)
    session.start()
    last = int(np.searchsorted(take.times, take.times[0] + key_time))
    for k in range(last + 1):
        session.tick(take.frame(k))
    frame = take.frame(last)
    session.stop()
    material_colour = (0.9, 0.35, 0.1, 1.0)
    for role, pose in frame.poses.items():
        if not pose.valid:
            continue
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.025, location=pose.matrix[:3, 3])
        sphere = bpy.context.active_object
        sphere.name, sphere.color = f"tracker {role}", material_colour
    return save_small(cropped([_render(work / "live.png")])[0], out / "live.png", 840, max_kb)


def clip_picture(work: Path, out: Path, clip: Path, user_path: Path, max_kb: float
                 ) -> str:
    """A BVH clip performed by the virtual performer, baked onto the woman, four frames."""
    from selfcontact_retarget.simulation.session import simulate_session

    paths = simulate_session(work / "clip", body="default", seed=0, script=f"bvh:{clip}",
                             noise="realistic")
    assert paths.performance is not None
    take = read_take(paths.performance)
    armature, profile = _one_avatar_scene(work, 30.0)
    solved = build_solver(load_user_profile(user_path), profile).solve(take)
    bake = bake_frames(armature, profile, solved, clip.stem)
    scene = bpy.context.scene
    tiles = []
    for k, fraction in enumerate((0.1, 0.35, 0.6, 0.85)):
        scene.frame_set(round(bake.frame_start + fraction * (bake.frame_end - bake.frame_start)))
        tiles.append(_render(work / f"clip_{k}.png"))
    return save_small(demo.tile_images(cropped(tiles), columns=4), out / "clip.png", 1260,
                      max_kb)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Render the README's pictures headless.")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "pictures",
                        help="the folder to write the pictures to (default: docs/pictures)")
    parser.add_argument("--clip", type=Path, default=CLIP, help="the BVH clip of clip.png")
    parser.add_argument("--demo", type=Path, default=None,
                        help="a folder for the demo's run, reused when it already holds one "
                             "(default: a temporary folder)")
    parser.add_argument("--max-kb", type=float, default=MAX_KB,
                        help=f"the most kilobytes one picture may take (default {MAX_KB:g})")
    args = parser.parse_args(argv)
    if not args.max_kb > 0:
        print(f"--max-kb {args.max_kb}: expected a positive number of kilobytes", file=sys.stderr)
        return 1
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    if not args.clip.is_file():
        print(f"--clip {args.clip}: no such file; expected a BVH clip", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        demo_dir = args.demo if args.demo is not None else work / "demo"
        report_path = demo_dir / "report.json"
        if report_path.is_file():
            report = json.loads(report_path.read_text(encoding="utf-8"))
            print(f"using the demo's run in {demo_dir}")
        else:
            report = demo.run_demo(demo_dir, say=print)
        keys = report["key_frames"]
        clasp = next(k for k in keys if "clasp" in k["name"])
        frames = demo_dir / "frames"
        hero = next(frames.glob(f"*{clasp['name']}.png"))
        contacts = [demo._read_png(next(frames.glob(f"{i:02d}_{k['name']}.png")))
                    for i, k in enumerate(keys)]
        written = [
            save_small(cropped([demo._read_png(hero)])[0], args.out / "hero.png", 840,
                       args.max_kb),
            save_small(demo.tile_images(cropped(contacts), columns=3), args.out / "batch.png",
                       1260, args.max_kb),
            save_small(demo._read_png(demo_dir / "skin_closeups.png"),
                       args.out / "skin_closeup.png", 1260, args.max_kb),
            live_picture(work, demo_dir, args.out, float(clasp["time"]), args.max_kb),
            clip_picture(work, args.out, args.clip, demo_dir / "user.json", args.max_kb),
        ]
        (args.out / "pictures.json").write_text(json.dumps(
            {"hero": clasp, "made_by": "scripts/readme_pictures.py"}, indent=1),
            encoding="utf-8")
    for line in written:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
