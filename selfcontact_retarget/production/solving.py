"""Building the solver for a performer and an avatar, as every production path does."""

from __future__ import annotations

from ..core.formats.profiles import AvatarProfile, UserProfile
from ..core.retarget.solver import RetargetSolver

__all__ = ["build_solver"]


def build_solver(user: UserProfile, avatar: AvatarProfile, skin: bool = False) -> RetargetSolver:
    """The retargeting solver of ``user`` onto ``avatar`` (bake, batch, live and the demo all
    make theirs here, so they solve alike); ``skin`` the opt-in skin keep-out
    (``RetargetSolver``'s)."""
    return RetargetSolver(user, avatar, skin=skin)
