#!/usr/bin/env python3
"""Render the README's pictures headless from the real add-on (bpy module, Workbench).

    .venv/bin/python scripts/readme_pictures.py [--out docs/pictures] [--clip CLIP.bvh]

Every picture is made by the add-on's own code paths, nothing is staged by hand:

- ``hero.png``: the bundled avatars side by side at the clasped-hands moment of the virtual
  performer's contact script, each calibrated, retargeted and baked (the demo's own run);
- ``batch.png``: the demo's contact sheet, every scripted contact on every avatar: what a batch
  of takes onto avatars gives to look at;
- ``live.png``: the average woman puppeteered frame by frame by the live session's own step
  (``LiveSession.tick`` with the live operator's pose writer) from the performer's trackers and
  gloves, the trackers drawn as spheres where they are;
- ``clip.png``: a mocap clip (CMU 05_03, folding arms, BVH) performed by the virtual performer,
  baked onto the woman as an action that plays from the NLA: four of its frames.

It takes a few minutes (the demo is most of it). Run from the repo root.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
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


def _render(path: Path) -> np.ndarray:
    bpy.context.scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return demo._read_png(path)


def live_picture(work: Path, out: Path, key_time: float) -> None:
    """The woman live at ``key_time`` of the demo's take, ticked frame by frame."""
    take = read_take(work / "demo" / "session" / "performance.take")
    user = load_user_profile(work / "demo" / "user.json")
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
    _render(out / "live.png")


def clip_picture(work: Path, out: Path, clip: Path, user_path: Path) -> None:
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
    demo._write_png(demo.tile_images(tiles, columns=4), out / "clip.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Render the README's pictures headless.")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "pictures",
                        help="the folder to write the pictures to (default: docs/pictures)")
    parser.add_argument("--clip", type=Path, default=CLIP, help="the BVH clip of clip.png")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    if not args.clip.is_file():
        print(f"--clip {args.clip}: no such file; expected a BVH clip", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        report = demo.run_demo(work / "demo", say=print)
        keys = report["key_frames"]
        clasp = next(k for k in keys if "clasp" in k["name"])
        shutil.copy(next((work / "demo" / "frames").glob(f"*{clasp['name']}.png")),
                    args.out / "hero.png")
        shutil.copy(work / "demo" / "contact_sheet.png", args.out / "batch.png")
        live_picture(work, args.out, float(clasp["time"]))
        clip_picture(work, args.out, args.clip, work / "demo" / "user.json")
        (args.out / "pictures.json").write_text(json.dumps(
            {"hero": clasp, "made_by": "scripts/readme_pictures.py"}, indent=1),
            encoding="utf-8")
    for name in ("hero.png", "batch.png", "live.png", "clip.png"):
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
