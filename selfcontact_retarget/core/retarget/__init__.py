"""The retargeting method: reconstruction, egocentric encode/decode, IK, solver stages, metrics.
One frame (live) or a whole take (batch) through the same functions.
May import: every other subpackage of core (it is the top of core)."""
