"""Axes, units, quaternion order and tolerances: the one place they are said.

- World: right-handed, Z up, metres, characters face -Y, floor at z = 0. A character's left
  side is at +X (Blender's ``.L`` bones).
- Quaternions are (w, x, y, z) wherever the project stores or passes them.
- Every bone has a frame: origin at its proximal joint, +Z along the bone toward its distal joint,
  +X the flexion axis (oriented so that a positive rotation about +X flexes the joint the
  anatomical way), +Y = Z x X. The frames are anatomical, so they mean the same on bodies with
  different rest poses: upper arms share the elbow's hinge (the character's right with the
  palms forward), thighs the knee's (the character's left); hands and metacarpals take the
  fingers' curl axis, Z x volar (a positive turn curls toward the palm); trunk, head and feet
  the character's left; clavicles forward.
- Times are seconds (float64, monotonic).
"""

from __future__ import annotations

import numpy as np

UP = np.array([0.0, 0.0, 1.0])
"""World up, (3,)."""

FORWARD = np.array([0.0, -1.0, 0.0])
"""The direction a character faces in its rest pose, (3,)."""

LEFT = np.array([1.0, 0.0, 0.0])
"""The character's left in its rest pose, (3,)."""

FLOOR_HEIGHT = 0.0
"""Height of the floor plane, metres."""

LENGTH_UNIT = "m"
TIME_UNIT = "s"
QUATERNION_ORDER = "wxyz"

ORTHONORMAL_TOLERANCE = 1e-6
"""Largest accepted |R^T R - I| entry for a stored rotation."""

DISTANCE_EPSILON = 1e-4
"""Metres. |v| is clamped below at this when weighting, so touching elements dominate without
dividing by zero."""

UNIT_EPSILON = 1e-12
"""Norms below this are treated as zero-length when normalising directions."""
