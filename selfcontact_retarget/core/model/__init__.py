"""The humanoid model: canonical topology, body models, poses, surface elements, rig name tables.
What a user or an avatar *is*, in arrays and small frozen dataclasses.
May import: core.conventions, core.compiled, core.kernels, core.geometry."""
