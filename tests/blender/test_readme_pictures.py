"""The README's clip pictures (``scripts/readme_pictures.py``). The before/after: the Bandai
bow's clasp on the short heavy man, baked two ways. Each armature plays the solve it stands for
at the shown frame (the rotation copy the solver's raw pose, the other its final pose), the
labels' figures are the clip report's at that frame, and the picture is written within its
size. clip.png: the CMU clip's direct solve, baked."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import stored_avatar_profile  # noqa: E402
from selfcontact_retarget.blender.overlay import posed_canonical_frames  # noqa: E402
from selfcontact_retarget.blender.scene_arrays import matrix_array  # noqa: E402
from selfcontact_retarget.core.retarget.metrics import quality_report  # noqa: E402
from selfcontact_retarget.production.clips import load_clip_source, solve_clip  # noqa: E402

from .bake_support import pose_matrices  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "readme_pictures.py"

# the picture registers the extension into a fresh scene; the fixture leaves it as it was
pytestmark = [pytest.mark.blender, pytest.mark.slow, pytest.mark.usefixtures("registered")]


def _script():
    spec = importlib.util.spec_from_file_location("readme_pictures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_before_after_picture_shows_both_solves_at_the_clasp(tmp_path) -> None:
    pictures = _script()
    if not pictures.BOW.is_file():
        pytest.skip(f"{pictures.BOW} is not here (the shared motion clips)")
    line, figures = pictures.before_after_picture(tmp_path, tmp_path, pictures.BOW,
                                                  pictures.HEAVY, pictures.BOW_FRAME, 250.0)
    path = tmp_path / "clip_before_after.png"
    assert str(path) in line and path.stat().st_size <= 250 * 1024
    image = bpy.data.images.load(str(path))
    try:
        width, height = image.size
    finally:
        bpy.data.images.remove(image)
    assert width <= 1260 and height > 0

    # the same solve, bpy-free, as the ground truth of what each armature plays
    copy, ours = bpy.data.objects["rotation copy"], bpy.data.objects["retargeted"]
    profile = stored_avatar_profile(copy)
    solver, _, details, _ = solve_clip(load_clip_source(pictures.BOW), profile)
    frame = pictures.BOW_FRAME
    chunk, row = divmod(frame, solver.chunk)
    names = profile.body.topology.bone_names
    mapped = [i for i, b in enumerate(names) if b in profile.rig.bone_map]
    for armature, pose in ((copy, details[chunk].raw), (ours, details[chunk].avatar)):
        got = posed_canonical_frames(profile, matrix_array(armature.matrix_world),
                                     pose_matrices(armature))
        assert np.abs(got[mapped] - pose.frames[row][mapped]).max() < 1e-4, armature.name

    report = quality_report(solver.ego, details)
    hand = [t.name for t in solver.ego.targets].index(pictures.HAND)
    assert figures["rotation copy"]["hand_to_palm_mm"] == pytest.approx(
        report.baseline_gap[frame, hand] * 1000.0)
    assert figures["retargeted"]["hand_to_palm_mm"] == pytest.approx(
        report.gap[frame, hand] * 1000.0)
    assert figures["retargeted"]["penetration_mm"] == pytest.approx(
        report.penetration[frame] * 1000.0)
    # the clasp the picture is for: the retargeting keeps the hands far closer than the copy
    assert figures["retargeted"]["hand_to_palm_mm"] < 0.5 * figures["rotation copy"][
        "hand_to_palm_mm"]


def test_a_frame_outside_the_clip_or_off_the_clasp_is_refused(tmp_path) -> None:
    pictures = _script()
    if not pictures.BOW.is_file():
        pytest.skip(f"{pictures.BOW} is not here (the shared motion clips)")
    with pytest.raises(ValueError, match="has frames 0 to 137"):
        pictures.before_after_picture(tmp_path, tmp_path, pictures.BOW, pictures.HEAVY, 500,
                                      250.0)
    with pytest.raises(ValueError, match="pick a frame of the clasp"):
        pictures.before_after_picture(tmp_path, tmp_path, pictures.BOW, pictures.HEAVY, 5,
                                      250.0)
    assert not (tmp_path / "clip_before_after.png").exists()


def test_the_clip_picture_bakes_the_clips_direct_solve(tmp_path) -> None:
    """clip.png: the CMU clip retargeted directly (no virtual performer in between): the woman
    plays, at the last frame rendered, the pose the clip's own solve gives there."""
    pictures = _script()
    if not pictures.CLIP.is_file():
        pytest.skip(f"{pictures.CLIP} is not here (the shared motion clips)")
    line = pictures.clip_picture(tmp_path, tmp_path, pictures.CLIP, 250.0)
    path = tmp_path / "clip.png"
    assert str(path) in line and path.stat().st_size <= 250 * 1024
    woman = bpy.data.objects["woman"]
    profile = stored_avatar_profile(woman)
    source = load_clip_source(pictures.CLIP, fps=30.0)
    solver, _, details, _ = solve_clip(source, profile)
    scene = bpy.context.scene
    strip = woman.animation_data.nla_tracks[-1].strips[0]
    k = int(scene.frame_current - strip.frame_start)  # the last frame rendered
    chunk, row = divmod(k, solver.chunk)
    names = profile.body.topology.bone_names
    mapped = [i for i, b in enumerate(names) if b in profile.rig.bone_map]
    got = posed_canonical_frames(profile, matrix_array(woman.matrix_world), pose_matrices(woman))
    assert np.abs(got[mapped] - details[chunk].avatar.frames[row][mapped]).max() < 1e-4
