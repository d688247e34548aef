"""The figures of docs/clips.md: every clip of the shared motion folder onto every bundled
avatar, with and without the skin keep-out, measured on the avatar's skin at every frame.

Run ``python scripts/clip_figures.py --profiles DIR --out DIR`` from a source checkout with
Blender's ``bpy`` installed: the avatars' profiles are calibrated from their .blend files into
``--profiles`` (once; kept there for later runs), each report is written to ``--out`` and the
markdown table printed. One solve at a time (a clip onto one avatar takes seconds; measuring
every frame's skin some 10 to 40 s).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from selfcontact_retarget.core.formats.profiles import load_avatar_profile  # noqa: E402
from selfcontact_retarget.production.clips import (  # noqa: E402
    clip_quality,
    clip_report,
    load_clip_source,
    solve_clip,
)

MOTION = ROOT.parent / "shared" / "assets" / "motion"
CLIPS = (("cmu_005_03_folding_arms.bvh", "CMU 005_03 folding arms"),
         ("bandai_bow_happy_001.bvh", "Bandai bow, hands clasped"),
         ("hdm05_tr_elbowToKnee_021.amc", "HDM05 elbow to knee"))
AVATARS = (("mpfb_child_game_engine", "child"), ("mpfb_female_average_game_engine", "woman"),
           ("mpfb_male_short_heavy_game_engine", "short heavy man"),
           ("mpfb_female_average_mixamo", "woman, Mixamo rig"),
           ("mpfb_female_average_rigify", "woman, Rigify"))
EVERY_FRAME = (1, 1)


def profile(folder: Path, avatar: str) -> Path:
    """The avatar's profile in ``folder``, calibrated from its .blend file if not there."""
    path = folder / f"{avatar}.json"
    if not path.is_file():
        subprocess.run([sys.executable, "-m", "selfcontact_retarget", "calibrate-avatar",
                        str(ROOT / "assets" / "avatars" / f"{avatar}.blend"), "--out",
                        str(path)], check=True, cwd=ROOT)
    return path


def report(clip: str, avatar_path: Path, skin: bool) -> dict:
    avatar = load_avatar_profile(avatar_path)
    source = load_clip_source(MOTION / clip)
    solver, frames, details, fps = solve_clip(source, avatar, skin=skin)
    quality = clip_quality(solver, details, avatar, EVERY_FRAME)
    return clip_report(solver, quality, source, fps, int(frames.held.sum()), EVERY_FRAME)


def _new(figures: dict) -> str:
    if not figures["frames_measured"]:
        return "no frame"
    return f"{figures['max_mm']:.1f} ({figures['frames_over_10_mm']})"


def row(name: str, avatar: str, default: dict, kept: dict) -> str:
    """One table row: ours (the rotation copy), then with the keep-out."""
    at, at_kept = default["at_source_contacts"], kept["at_source_contacts"]
    new = f"{_new(at['new_penetration'])} [{_new(at['baseline_new_penetration'])}]"
    new_kept = _new(at_kept["new_penetration"]) if kept["skin_keep_out"] else "not run"
    if at["contact_frames"] == 0:
        return f"| {name} | {avatar} | no source contact | | | | {new} | {new_kept} |"
    ours, base, ours_kept = at["retargeted"], at["baseline"], at_kept["retargeted"]

    def gap(side: dict, q: str) -> float:
        return side["contact_gap_mm"][q]

    def pen(side: dict) -> float:
        return side["penetration_mm"]["p95"]

    keep = f"{gap(ours_kept, 'p95'):.1f}, {pen(ours_kept):.1f}" if kept["skin_keep_out"] \
        else "not run"
    return (f"| {name} | {avatar} | {gap(ours, 'median'):.1f} ({gap(base, 'median'):.1f}) | "
            f"{gap(ours, 'p95'):.1f} ({gap(base, 'p95'):.1f}) | {pen(ours):.1f} ({pen(base):.1f})"
            f" | {keep} | {new} | {new_kept} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profiles", type=Path, required=True,
                        help="where the avatars' profiles are (calibrated there if missing)")
    parser.add_argument("--out", type=Path, required=True, help="where to write the reports")
    args = parser.parse_args()
    args.profiles.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    lines = ["| clip (contact frames) | avatar | skin gap median | skin gap p95 | skin "
             "penetration p95 | with keep-out: gap p95, penetration p95 | new penetration, "
             "max (frames > 10 mm) | with keep-out |", "| --- " * 8 + "|"]
    for clip, clip_name in CLIPS:
        for k, (avatar, avatar_name) in enumerate(AVATARS):
            docs = []
            for skin in (False, True):
                doc = report(clip, profile(args.profiles, avatar), skin)
                stem = f"{Path(clip).stem}__{avatar}{'__keep_out' if skin else ''}.json"
                (args.out / stem).write_text(json.dumps(doc, indent=1))
                docs.append(doc)
            at = docs[0]["at_source_contacts"]
            name = f"{clip_name} ({at['contact_frames']} of {at['frames']})" if k == 0 else ""
            lines.append(row(name, avatar_name, *docs))
            print(lines[-1], file=sys.stderr, flush=True)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
