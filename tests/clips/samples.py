"""Small clip files written by code: a BVH skeleton and an ASF/AMC one, with known motion."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

MOTION = Path(__file__).resolve().parents[3] / "shared" / "assets" / "motion"
"""The real clips of the shared assets (tests needing them skip where they are missing)."""


def bvh_text(frames: int = 4, frame_time: str = "0.033333", hips_cm: float = 92.0) -> str:
    """A MotionBuilder-named T-pose skeleton (cm, Y up, facing +Z) whose left elbow bends by
    90 degrees over the clip, the hips walking forward (+Z) half a centimetre a frame."""
    def joint(name, offset, children="", end=None):
        site = f"End Site {{ OFFSET {end} }}" if end else ""
        return (f"JOINT {name} {{ OFFSET {offset} CHANNELS 3 Zrotation Xrotation Yrotation "
                f"{children} {site} }}")
    left_arm = joint("LeftShoulder", "5 40 0", joint("LeftArm", "12 0 0", joint(
        "LeftForeArm", "28 0 0", joint("LeftHand", "25 0 0", end="8 0 0"))))
    right_arm = joint("RightShoulder", "-5 40 0", joint("RightArm", "-12 0 0", joint(
        "RightForeArm", "-28 0 0", joint("RightHand", "-25 0 0", end="-8 0 0"))))
    legs = "".join(joint(f"{s}UpLeg", f"{x} 0 0", joint(f"{s}Leg", "0 -42 0", joint(
        f"{s}Foot", "0 -40 0", joint(f"{s}ToeBase", "0 -8 12", end="0 0 5"))))
                   for s, x in (("Left", 9), ("Right", -9)))
    spine = joint("Spine", "0 10 0", joint("Spine1", "0 15 0", left_arm + right_arm + joint(
        "Neck", "0 45 0", joint("Head", "0 10 0", end="0 18 0"))))
    text = ("HIERARCHY\nROOT Hips { OFFSET 0 0 0 CHANNELS 6 Xposition Yposition Zposition "
            f"Zrotation Xrotation Yrotation {legs} {spine} }}\n")
    channels = text.count("CHANNELS 3") * 3 + 6
    motion = np.zeros((frames, channels))
    motion[:, 1] = hips_cm
    motion[:, 2] = 0.5 * np.arange(frames)
    names = _names(text)
    column = 6 + 3 * (names.index("LeftForeArm") - 1)
    motion[:, column] = np.linspace(0, 90, frames)
    body = "\n".join(" ".join(f"{v:.4f}" for v in r) for r in motion)
    return text + f"MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n{body}\n"


def _names(text: str) -> list[str]:
    return re.findall(r"(?:ROOT|JOINT) (\w+)", text)


ASF = """# a two-bone arm on a root, lengths in 1/0.45 inch
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  written by the tests
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lhumerus
     direction 1 0 0
     length 4.5
     axis 0 0 0 XYZ
    dof rz
    limits (-180.0 180.0)
  end
  begin
     id 2
     name lradius
     direction 1 0 0
     length 4.5
     axis 0 0 90 XYZ
    dof rx
    limits (-10.0 170.0)
  end
  begin
     id 3
     name lhand
     direction 0 1 0
     length 2.25
     axis 0 0 0 XYZ
    dof {hand_dofs}
    limits (-90 90)
           (-90 90)
  end
:hierarchy
  begin
    root lhumerus
    lhumerus lradius
    lradius lhand
  end
"""


def asf_text(hand_dofs: str = "rx rz") -> str:
    return ASF.replace("{hand_dofs}", hand_dofs)


def amc_text(frames: list[dict[str, list[float]]]) -> str:
    """Frames of bone -> values; bones left out of a frame are written as zeros."""
    widths = {"root": 6, "lhumerus": 1, "lradius": 1, "lhand": 2}
    lines = [":FULLY-SPECIFIED", ":DEGREES"]
    for k, frame in enumerate(frames, 1):
        lines.append(str(k))
        for bone, width in widths.items():
            values = frame.get(bone, [0.0] * width)
            lines.append(bone + " " + " ".join(repr(float(v)) for v in values))
    return "\n".join(lines) + "\n"
