"""Building the solver for a performer and an avatar, as every production path does."""

from __future__ import annotations

import dataclasses

from ..core.body_model import BodyModel
from ..core.profiles import AvatarProfile, UserProfile
from ..core.solver import RetargetSolver

__all__ = ["aligned_avatar", "build_solver"]


def _ordered_like(reference: BodyModel, body: BodyModel) -> BodyModel:
    """``body`` with its capsules, spheres and crude meshes listed in ``reference``'s order
    (parts ``reference`` lacks last), so both bodies give their surface elements in the same
    order whatever order their calibrations stored them in."""
    def order(names: list[str]) -> dict[str, int]:
        return {n: i for i, n in enumerate(names)}

    caps = order([c.name for c in reference.capsules])
    spheres = order([s.name for s in reference.spheres])
    meshes = order([m.name for m in reference.meshes])
    last = len(caps) + len(spheres) + len(meshes)
    return dataclasses.replace(
        body,
        capsules=tuple(sorted(body.capsules, key=lambda c: caps.get(c.name, last))),
        spheres=tuple(sorted(body.spheres, key=lambda s: spheres.get(s.name, last))),
        meshes=tuple(sorted(body.meshes, key=lambda m: meshes.get(m.name, last))))


def aligned_avatar(user: UserProfile, avatar: AvatarProfile) -> AvatarProfile:
    """``avatar`` with its body's parts in the performer's order (the same model)."""
    return dataclasses.replace(avatar, body=_ordered_like(user.body, avatar.body))


def build_solver(user: UserProfile, avatar: AvatarProfile) -> RetargetSolver:
    """The retargeting solver of ``user`` onto ``avatar``."""
    return RetargetSolver(user, aligned_avatar(user, avatar))
