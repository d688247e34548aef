"""Data that crosses a process or a file: tracker frames, take files, user and avatar profiles,
and mocap clips (BVH, Acclaim ASF/AMC) read as skeleton frames. Schema versions and validation
with clear errors live here, beside the types they read.
May import: core.conventions, core.compiled, core.kernels, core.geometry, core.model."""
