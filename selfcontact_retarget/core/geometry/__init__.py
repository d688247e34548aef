"""Geometry on plain arrays: rotations, rigid transforms, fitting, closest points, winding numbers.
Shapes in every docstring; nothing here knows a skeleton, a body or a file.
May import: core.conventions, core.compiled, core.kernels."""
