#!/usr/bin/env python3
"""Render the README's pictures headless from the real add-on (bpy module, Workbench).

    .venv/bin/python scripts/readme_pictures.py [--out docs/pictures] [--clip CLIP.bvh]
        [--only PICTURE ...] [--bow CLIP.bvh] [--avatar AVATAR.blend] [--frame N]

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
- ``clip_before_after.png``: a mocap clip retargeted directly (the Bandai bow, its hands
  clasped) onto the short heavy man at one source frame of the clasp, by the rotation copy with
  the root scaled by leg length (the clip report's baseline, the solver's raw pose baked like
  any solve) and by the retargeting, side by side, the source's body beside them; each
  labelled with the clip report's figures at that frame (also in ``pictures.json``).

Each picture is cropped to what was rendered (the white around it cut, the same box for every
tile of one picture), its colours rounded to 64 levels, written as RGB at PNG's strongest
compression and box-downscaled by whole factors until it fits ``--max-kb`` (default 250 KB).
``--demo DIR`` keeps the demo's run in DIR, and a later call with the same DIR renders from it
without running the demo again.
``--only`` renders just the pictures named; ``--only clip_before_after`` needs no demo (about
10 s). All of them take several minutes (the demo is most of it). Run from the repo root.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Vector  # noqa: E402

from selfcontact_retarget import register  # noqa: E402
from selfcontact_retarget.blender import demo  # noqa: E402
from selfcontact_retarget.blender.avatar_ops import calibrate_armature  # noqa: E402
from selfcontact_retarget.blender.bake import bake_frames, rig_pose_map  # noqa: E402
from selfcontact_retarget.blender.demo_closeups import fit_label, label_card  # noqa: E402
from selfcontact_retarget.blender.live_ops import ArmaturePoseWriter  # noqa: E402
from selfcontact_retarget.blender.scene_arrays import (  # noqa: E402
    evaluated_vertices,
    skinned_meshes,
)
from selfcontact_retarget.core.formats.profiles import load_user_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import read_take  # noqa: E402
from selfcontact_retarget.core.model.pose import BodyPose, local_from_world  # noqa: E402
from selfcontact_retarget.core.model.surface import PosedSurface  # noqa: E402
from selfcontact_retarget.core.retarget.metrics import SolveDetail, quality_report  # noqa: E402
from selfcontact_retarget.core.retarget.solver import AvatarFrames, RetargetSolver  # noqa: E402
from selfcontact_retarget.production.clips import load_clip_source, solve_clip  # noqa: E402
from selfcontact_retarget.production.live import LiveSession  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

WOMAN = REPO / "assets" / "avatars" / "mpfb_female_average_game_engine.blend"
CLIP = REPO.parent / "shared" / "assets" / "motion" / "cmu_005_03_folding_arms.bvh"

BOW = REPO.parent / "shared" / "assets" / "motion" / "bandai_bow_happy_001.bvh"
HEAVY = REPO / "assets" / "avatars" / "mpfb_male_short_heavy_game_engine.blend"
BOW_FRAME = 122
"""The middle of the bow's clasp: source frames 108 to 137 have the right hand's edge on the
left palm (the clip report's ``source_contacts``)."""
HAND, PALM = "hand_side_r", "palm_l[2]"
"""The clasp's target and element, as the clip report names them."""
BEFORE_AFTER_TILE = (640, 720)
"""Pixels of each side of ``clip_before_after.png`` (width, height)."""
BEFORE_AFTER_SCALE = 1.4
"""Metres across the larger side of each view."""
INSET = 0.6
"""The source's view beside them, as a part of theirs (the same metres across: smaller)."""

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


def clip_picture(work: Path, out: Path, clip: Path, max_kb: float) -> str:
    """A BVH clip retargeted directly (its bone frames are the source poses: no trackers, no
    virtual performer) onto the woman and baked, four of its frames."""
    armature, profile = _one_avatar_scene(work, 30.0)
    source = load_clip_source(clip, fps=30.0)
    _, solved, _, _ = solve_clip(source, profile, detail=False)
    bake = bake_frames(armature, profile, solved, clip.stem)
    scene = bpy.context.scene
    tiles = []
    for k, fraction in enumerate((0.1, 0.35, 0.6, 0.85)):
        scene.frame_set(round(bake.frame_start + fraction * (bake.frame_end - bake.frame_start)))
        tiles.append(_render(work / f"clip_{k}.png"))
    return save_small(demo.tile_images(cropped(tiles), columns=4), out / "clip.png", 1260,
                      max_kb)


def baseline_frames(solver: RetargetSolver, details: list[SolveDetail], times: np.ndarray
                    ) -> AvatarFrames:
    """The rotation copy's poses (the solver's raw pose, the quality report's baseline) of a
    solve with ``details``, as the solver gives its own: local rotations and the root."""
    raw = [d.raw for d in details]
    pose = BodyPose(raw[0].topology, np.concatenate([r.frames for r in raw]),
                    np.concatenate([r.lengths for r in raw]))
    quats, root = local_from_world(solver.avatar_body.skeleton, pose)
    return AvatarFrames(solver.bone_names, times, quats, root, np.zeros(len(times), dtype=bool))


def _hands_centre(armature: bpy.types.Object, profile: object) -> np.ndarray:
    """The middle (3,) of both hands' skin on ``armature`` as the scene shows it now."""
    topo = profile.body.topology
    skin = profile.skin
    hands = np.isin(skin.dominant, [topo.bone_index["hand_l"], topo.bone_index["hand_r"]])
    return evaluated_vertices(skinned_meshes(armature))[skin.source_vertices[hands]].mean(axis=0)


def _view_from(camera: bpy.types.Object, centre: np.ndarray, azimuth: float, tilt: float,
               scale: float) -> None:
    """Point the orthographic ``camera`` at ``centre`` from ``azimuth`` degrees round from the
    front (the avatars face -Y; positive: from their left) and ``tilt`` degrees above."""
    a, t = math.radians(azimuth), math.radians(tilt)
    direction = np.array([math.sin(a) * math.cos(t), -math.cos(a) * math.cos(t), math.sin(t)])
    camera.location = tuple(centre + 6.0 * direction)
    camera.rotation_euler = (math.pi / 2 - t, 0.0, a)
    camera.data.ortho_scale = scale


def _template(make: str, **options: object) -> tuple[np.ndarray, list[list[int]]]:
    """A bmesh primitive (``create_cone``, ``create_uvsphere``) made once: its vertices (N, 3)
    and faces, to be copied with numpy for every element (each bmesh call is tens of ms)."""
    import bmesh  # only once bpy is imported

    bm = bmesh.new()
    try:
        getattr(bmesh.ops, make)(bm, **options)
        verts = np.array([v.co[:] for v in bm.verts], dtype=np.float64)
        faces = [[v.index for v in f.verts] for f in bm.faces]
    finally:
        bm.free()
    return verts, faces


def source_body_object(posed: PosedSurface, name: str) -> bpy.types.Object:
    """The surface elements of ``posed`` (one pose, no frame axis) as one mesh object: each
    capsule a tapered cylinder closed by a sphere at either end, each sphere, and the crude
    meshes' triangles, the torso's closed over its neck and waist as the solver closes it."""
    import bmesh  # only once bpy is imported

    elements = posed.elements
    cylinder, cylinder_faces = _template("create_cone", cap_ends=False, segments=16,
                                         radius1=1.0, radius2=1.0, depth=1.0)
    ball, ball_faces = _template("create_uvsphere", u_segments=16, v_segments=8, radius=1.0)
    verts: list[np.ndarray] = []
    faces: list[list[int]] = []

    def add(points: np.ndarray, template_faces: list[list[int]]) -> None:
        offset = sum(len(v) for v in verts)
        verts.append(points)
        faces.extend([i + offset for i in f] for f in template_faces)

    for head, axis, length, (r0, r1) in zip(posed.capsule_heads, posed.capsule_axes,
                                             posed.capsule_lengths, elements.capsule_radii,
                                             strict=True):
        turn = np.array(Vector((0.0, 0.0, 1.0)).rotation_difference(Vector(axis)).to_matrix())
        low = cylinder[:, 2:] < 0.0  # radius1's end, at the head
        local = np.hstack([cylinder[:, :2] * np.where(low, r0, r1), cylinder[:, 2:] * length])
        add((head + 0.5 * length * axis) + local @ turn.T, cylinder_faces)
        add(head + r0 * ball, ball_faces)
        add(head + length * axis + r1 * ball, ball_faces)
    for centre, radius in zip(posed.sphere_centers, elements.sphere_radii, strict=True):
        add(centre + radius * ball, ball_faces)
    shell = elements.torso_shell
    corners = (posed.triangles if shell is None else np.concatenate(
        [np.delete(posed.triangles, shell.faces, axis=0), shell.at_pose(posed)]))
    points, index = np.unique(corners.reshape(-1, 3), axis=0, return_inverse=True)
    add(points, index.reshape(-1, 3).tolist())
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.concatenate(verts).tolist(), [], faces)
    bm = bmesh.new()
    try:
        bm.from_mesh(mesh)
        bmesh.ops.recalc_face_normals(bm, faces=bm.faces[:])
        bm.to_mesh(mesh)
    finally:
        bm.free()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def before_after_picture(work: Path, out: Path, clip: Path, avatar: Path, frame: int,
                         max_kb: float) -> tuple[str, dict]:
    """Source frame ``frame`` of ``clip`` on ``avatar`` two ways, side by side: the rotation
    copy (the clip report's baseline) and the retargeting, each baked as an action and
    labelled with what the clip report measures at that frame (the right hand's distance to
    the left palm, the deepest penetration); beside them, smaller, the source's body (its
    surface elements, :func:`source_body_object`) at that frame. Returns the line written and
    the figures."""
    source = load_clip_source(clip)
    if not 0 <= frame < len(source):
        raise ValueError(f"frame {frame}: {clip.name} has frames 0 to {len(source) - 1}")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = round(source.rate), round(source.rate) / source.rate
    scene.frame_start = 1
    copy = demo._append_avatar(avatar, "rotation copy")
    bpy.context.view_layer.update()
    profile = calibrate_armature(copy)[0].profile
    ours = demo._append_avatar(avatar, "retargeted")
    solver, solved, details, _ = solve_clip(source, profile)
    bake_frames(copy, profile, baseline_frames(solver, details, source.times), clip.stem)
    bake_frames(ours, profile, solved, clip.stem)
    report = quality_report(solver.ego, details)
    hand = [t.name for t in solver.ego.targets].index(HAND)
    palm = solver.ego.names.index(PALM)
    if report.contact[frame, hand] != palm:
        raise ValueError(f"frame {frame} of {clip.name}: {HAND} does not touch {PALM} on the "
                         "source; pick a frame of the clasp")
    figures = {"frame": frame, "avatar": avatar.stem, "clip": clip.name,
               "source_gap_mm": float(report.source_gap[frame, hand] * 1000.0)}
    demo._setup_render(work)
    camera = demo._setup_camera(1, 1.7)
    scene.frame_set(scene.frame_start + frame)
    label = demo._make_label(0.0, 0.0, 0.05)
    label.parent, label.location, label.rotation_euler = camera, (0.0, 0.0, -1.0), (0, 0, 0)

    def render(shown: list[bpy.types.Object], text: str, size: float, pixels: tuple[int, int],
               centre: np.ndarray) -> np.ndarray:
        """Only ``shown`` rendered, from the picture's angle around ``centre``, labelled."""
        for obj in scene.objects:
            obj.hide_render = obj not in shown and obj not in (label, camera)
        scene.render.resolution_x, scene.render.resolution_y = pixels
        _view_from(camera, centre, azimuth=-35.0, tilt=8.0, scale=BEFORE_AFTER_SCALE)
        width, height = (BEFORE_AFTER_SCALE * side / max(pixels) for side in pixels)
        fit_label(label, text, size, 0.9 * width)
        label.location.y = -0.5 * height + 0.17  # over the shins, below the hands
        card = label_card(label)
        try:
            return _render(work / f"before_after_{text.split(',')[0]}.png")
        finally:
            mesh = card.data
            bpy.data.objects.remove(card)
            bpy.data.meshes.remove(mesh)

    chunk, row = divmod(frame, solver.chunk)
    user = details[chunk].user[row]
    body = source_body_object(solver.ego.source_elements.at_pose(user), "source body")
    body.color = (0.75, 0.8, 0.9, 1.0)
    wrists = 0.5 * (user.joint("wrist_l") + user.joint("wrist_r"))
    inset = render([body], f"the source's body, frame {frame}\nright hand "
                           f"{figures['source_gap_mm']:.0f} mm off the left palm", 0.07,
                   tuple(round(INSET * side) for side in BEFORE_AFTER_TILE), wrists)
    centre = _hands_centre(ours, profile)
    tiles = []
    for shown, gap, depth in ((copy, report.baseline_gap, report.baseline_penetration),
                              (ours, report.gap, report.penetration)):
        mm = gap[frame, hand] * 1000.0, depth[frame] * 1000.0
        figures[shown.name] = {"hand_to_palm_mm": float(mm[0]), "penetration_mm": float(mm[1])}
        tiles.append(render(list(bpy.data.collections[shown.name].objects),
                            f"{shown.name}, source frame {frame}\nright hand {mm[0]:.0f} mm "
                            f"off the left palm\ndeepest point {mm[1]:.0f} mm inside", 0.05,
                            BEFORE_AFTER_TILE, centre))
    pair = demo.tile_images(cropped(tiles), columns=2)
    inset = cropped([inset])[0]
    column = np.ones((pair.shape[0], inset.shape[1], 4), dtype=np.float32)
    column[-inset.shape[0]:] = inset  # at the top (the rows are stored bottom first)
    line = save_small(np.concatenate([column, pair], axis=1), out / "clip_before_after.png",
                      1260, max_kb)
    return line, figures


PICTURES = ("hero", "batch", "skin_closeup", "live", "clip", "clip_before_after")
"""Every picture, by its file's stem."""

WITHOUT_DEMO = ("clip", "clip_before_after")
"""The pictures made without the demo's run (the others are rendered from it)."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Render the README's pictures headless.")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "pictures",
                        help="the folder to write the pictures to (default: docs/pictures)")
    parser.add_argument("--only", nargs="+", choices=PICTURES, default=list(PICTURES),
                        metavar="PICTURE", help="render only these pictures (of "
                        f"{', '.join(PICTURES)}; the demo runs only if one needs it)")
    parser.add_argument("--clip", type=Path, default=CLIP, help="the BVH clip of clip.png")
    parser.add_argument("--bow", type=Path, default=BOW,
                        help="the clip of clip_before_after.png (default: the Bandai bow)")
    parser.add_argument("--avatar", type=Path, default=HEAVY,
                        help="the avatar of clip_before_after.png (default: the short heavy man)")
    parser.add_argument("--frame", type=int, default=BOW_FRAME,
                        help=f"the source frame of clip_before_after.png (default {BOW_FRAME})")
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
    for option, path in (("--clip", args.clip), ("--bow", args.bow), ("--avatar", args.avatar)):
        if not path.is_file():
            print(f"{option} {path}: no such file; expected a "
                  f"{'.blend avatar' if option == '--avatar' else 'BVH clip'}", file=sys.stderr)
            return 1
    args.out.mkdir(parents=True, exist_ok=True)
    index_path = args.out / "pictures.json"
    index = (json.loads(index_path.read_text(encoding="utf-8")) if index_path.is_file()
             else {})
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        written = []
        if set(args.only) - set(WITHOUT_DEMO):
            written += demo_pictures(work, args, index)
        if "clip" in args.only:
            written.append(clip_picture(work, args.out, args.clip, args.max_kb))
        if "clip_before_after" in args.only:
            try:
                line, figures = before_after_picture(work, args.out, args.bow, args.avatar,
                                                     args.frame, args.max_kb)
            except ValueError as error:
                print(f"clip_before_after: {error}", file=sys.stderr)
                return 1
            written.append(line)
            index["clip_before_after"] = figures
    index["made_by"] = "scripts/readme_pictures.py"
    index_path.write_text(json.dumps(index, indent=1), encoding="utf-8")
    for line in written:
        print(line)
    return 0


def demo_pictures(work: Path, args: argparse.Namespace, index: dict) -> list[str]:
    """The pictures of ``args.only`` made from the demo's run (run here unless ``args.demo``
    holds one); ``index`` gets the hero's key frame."""
    demo_dir = args.demo if args.demo is not None else work / "demo"
    report_path = demo_dir / "report.json"
    if report_path.is_file():
        report = json.loads(report_path.read_text(encoding="utf-8"))
        print(f"using the demo's run in {demo_dir}")
    else:
        report = demo.run_demo(demo_dir, say=print)
    keys = report["key_frames"]
    clasp = next(k for k in keys if "clasp" in k["name"])
    index["hero"] = clasp
    frames = demo_dir / "frames"
    written = []
    if "hero" in args.only:
        hero = next(frames.glob(f"*{clasp['name']}.png"))
        written.append(save_small(cropped([demo._read_png(hero)])[0], args.out / "hero.png",
                                  840, args.max_kb))
    if "batch" in args.only:
        contacts = [demo._read_png(next(frames.glob(f"{i:02d}_{k['name']}.png")))
                    for i, k in enumerate(keys)]
        written.append(save_small(demo.tile_images(cropped(contacts), columns=3),
                                  args.out / "batch.png", 1260, args.max_kb))
    if "skin_closeup" in args.only:
        written.append(save_small(demo._read_png(demo_dir / "skin_closeups.png"),
                                  args.out / "skin_closeup.png", 1260, args.max_kb))
    if "live" in args.only:
        written.append(live_picture(work, demo_dir, args.out, float(clasp["time"]),
                                    args.max_kb))
    return written


if __name__ == "__main__":
    sys.exit(main())
