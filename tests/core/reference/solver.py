"""The numpy reference of the solver's kernels (``core/kernels/solver.py``): the raw pose,
forward kinematics, the limbs placed from their fitted frames, the targets kept out of the
solid elements, the performer's smoothed nearness and the first hand's fingertips decoded again,
in whole-array numpy, in the same order of operations as the kernels, which the agreement tests
hold them to (to rounding). :func:`installed` swaps them in for a whole solve."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest
from numpy.typing import NDArray

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.surface import ClosestPoints, PosedSurface
from selfcontact_retarget.core.retarget import limb_stages, solid, solver
from selfcontact_retarget.core.retarget.arm_contacts import (
    FingersUnderElbow,
    Limb,
    contact_weight,
)
from selfcontact_retarget.core.retarget.avatar_rig import AvatarRig, LimbStack
from selfcontact_retarget.core.retarget.egocentric import EgocentricMap
from selfcontact_retarget.core.retarget.ik import bent_spine, rigid_fit, solve_two_bone
from selfcontact_retarget.core.retarget.live_state import DEFAULT_CHUNK, LiveState
from selfcontact_retarget.core.retarget.nearness import NEARNESS_FAR, NEARNESS_SMOOTHING
from selfcontact_retarget.core.retarget.reconstruction import UserPose
from selfcontact_retarget.core.retarget.solid import SolidElements
from selfcontact_retarget.core.retarget.solver import RetargetSolver

Array = NDArray[np.float64]


def nearness(touchable: NDArray[np.bool_], distances: Array, times: Array,
             state: LiveState) -> Array:
    """``nearness.nearness``: :func:`source_nearness` through :func:`smoothed_nearness`."""
    return smoothed_nearness(source_nearness(touchable, distances), times, state)


def raw_pose(solver: RetargetSolver, user: UserPose) -> BodyPose:
    """``RetargetSolver._raw_pose``: the performer's world bone orientations on the avatar
    skeleton (F frames)."""
    av = solver._avatar
    u = user.pose
    f = u.frames.shape[0]
    rot = np.empty((f, av.bone_count, 3, 3))
    rot[:, av.copied] = u.frames[:, av.copied_from, :3, :3]
    rot[:, av.pelvis] = u.frames[:, av.user_pelvis, :3, :3] @ solver._pelvis_from_user
    root = u.frames[:, av.user_pelvis, :3, 3] * solver.scale
    # the spine: the performer's uniform bend spread over the avatar's own vertebrae
    pelvis_rot = rot[:, av.pelvis]
    delta = pelvis_rot @ av.rest_world[av.pelvis].T
    spine_root = root + av.pelvis_length * pelvis_rot[:, :, 2]
    spine_rot, _ = bent_spine(delta, spine_root, av.rest_world[av.spine],
                              av.spine_lengths, user.spine_bend)
    rot[:, av.spine] = spine_rot
    # Clavicles keep their rotation from rest relative to the vertebra they hang from:
    # the clavicle vertebra sits at different heights of different spines, so a world copy
    # of the performer's (long, steep) clavicle would lift a short-backed avatar's
    # shoulders.
    for user_c, user_parent, avatar_c, avatar_parent in av.clavicles:
        user_local = (solver.rig.rest_relative[user_c, :3, :3].T
                      @ np.swapaxes(u.frames[:, user_parent, :3, :3], -1, -2)
                      @ u.frames[:, user_c, :3, :3])
        rot[:, avatar_c] = rot[:, avatar_parent] @ av.rest_rot[avatar_c] @ user_local
    return forward(av, rot, root)


def fingertips_again(solver: RetargetSolver, distances: Array) -> FingersUnderElbow | None:
    """``RetargetSolver._fingertips_again`` from the performer's signed ``distances``
    (F, P, E)."""
    if solver._again is None:
        return None
    tips, other_arm, resting, elbow, fingers = solver._again
    far = np.full(distances.shape[:1] + tips.shape, np.inf)
    tip_near = (np.min(np.abs(distances[:, tips][..., other_arm]), axis=-1)
                if other_arm.size else far)
    near = np.abs(distances[:, resting])
    held = np.stack([np.min(near[..., e], axis=(-2, -1)) if e.size else far[:, 0]
                     for e in fingers], axis=-1)
    at_elbow = np.abs(distances[:, elbow])
    under = np.stack([np.min(at_elbow[..., e], axis=-1) if e.size else far[:, 0]
                      for e in fingers], axis=-1)
    return FingersUnderElbow(contact_weight(tip_near), contact_weight(held),
                             contact_weight(under))


def forward(av: AvatarRig, rot: Array, root: Array) -> BodyPose:
    """``AvatarRig.forward``: world frames (F, B, 4, 4) from world rotations (F, B, 3, 3) and
    the root's head (F, 3)."""
    # Every bone's head offset in the world at once (its rest offset turned by its
    # parent), then each head as the root plus the offsets along its ancestry: one
    # product with a fixed 0/1 matrix instead of a loop over the tree's depth levels.
    r = rot[:, av.parents]
    off = av.rest_offsets
    world = (r[..., 0] * off[:, 0:1] + r[..., 1] * off[:, 1:2] + r[..., 2] * off[:, 2:3])
    org = root[:, None, :] + ancestry(av.topology.parent_indices) @ world
    frames = tf.rigid_from_rotation_translation(rot, org)
    return BodyPose(av.topology, frames, av.frame_lengths(rot.shape[0]))


def ancestry(parents: tuple[int, ...]) -> Array:
    """(B, B) 0/1: entry (b, a) is 1 where bone a is b itself or an ancestor of b below the
    root (the root's own offset is its head, so it is left out)."""
    b = len(parents)
    out = np.zeros((b, b))
    for bone in range(b):
        a = bone
        while a > 0:
            out[bone, a] = 1.0
            a = parents[a]
    return out


def penetration(solid: SolidElements, posed: PosedSurface, points: Array,
                res: ClosestPoints) -> tuple[Array, Array]:
    """``solid.penetration``: the deepest penetration (F, P) of targets ``points`` (F, P, 3)
    into the solid elements they may touch and the surface point (F, P, 3) it is measured to,
    from their closest points ``res`` on ``solid``'s elements."""
    depth = np.where(solid.touching, np.maximum(-res.distances, 0.0), 0.0)
    deepest = np.argmax(depth, axis=-1)
    amount = np.maximum.reduce(depth, axis=-1)  # the depth at ``deepest``
    # each target's point at ``deepest``, by one gather from the (F P E, 3) points
    elements = res.points.shape[-2]
    rows = np.arange(0, deepest.size * elements, elements) + deepest.reshape(-1)
    surface = res.points.reshape(-1, 3)[rows].reshape(*deepest.shape, 3)
    if solid.shell is not None:
        if solid.torso_queried:
            torso = solid.torso
            inside, nearest = solid.shell.penetration(posed, points, res.distances[..., torso],
                                                      res.points[..., torso, :])
        else:
            inside, nearest = solid.shell.penetration(posed, points)
        if not solid.torso_everywhere:
            inside = np.where(solid.torso_active, inside, 0.0)
        deeper = inside > amount
        if deeper.any():
            amount = np.where(deeper, inside, amount)
            surface = np.where(deeper[..., None], nearest, surface)
    return amount, surface


def pushed_out(ego: EgocentricMap, solid: SolidElements, points: Array, pose: BodyPose,
               allowed: Array, posed: PosedSurface | None = None) -> Array:
    """``solid.pushed_out``: decoded targets (F, P, 3) moved toward the surface of the solid
    element they sink deepest into at ``pose``, so that they sink no deeper than ``allowed``."""
    if posed is None:
        posed = ego.destination_elements.at_pose(pose)
    res = posed.closest(points, solid.triangles, full=False)  # depths and points only
    amount, surface = penetration(solid, posed, points, res)
    excess = amount - allowed
    share = np.where(excess > 0, excess / np.where(amount > 0, amount, 1.0), 0.0)
    return points + share[..., None] * (surface - points)


def source_nearness(touchable: NDArray[np.bool_], distances: Array) -> Array:
    """How near (F, P) each of the performer's targets is to the nearest element it may touch,
    metres, from their signed ``distances`` (F, P, E) to the performer's elements;
    ``touchable`` (P, E) the elements each may touch (its own limb and the floor left out)."""
    return np.minimum.reduce(np.where(touchable, np.abs(distances), np.inf), axis=-1)


def smoothed_nearness(near: Array, times: Array, state: LiveState) -> Array:
    """``near`` (F, P) through a one-pole exponential filter over the frames' ``times`` (F,),
    time constant :data:`NEARNESS_SMOOTHING`, continuing from ``state`` (updated in place):
    y_t = a_t y_(t-1) + (1 - a_t) x_t with a_t = exp(-dt_t / tau).

    The nearness of a target gliding along the torso's faces flickers by a centimetre from one
    frame to the next (the nearest face changes), and the elbow's contact weight, which turns
    the clavicle by up to 30 degrees, flickered with it: the shoulder shook by up to 6 cm a
    frame entering and leaving a hold (its jitter p95 over the heavy body's shoulder and
    arms-crossed holds 21 mm, 13 mm filtered, 8 mm without the assist). Each block of at most
    :data:`DEFAULT_CHUNK` frames is one product with the matrix of the recurrence's weights,
    so a batch of frames and frames one at a time give the same values."""
    x = np.where(np.isfinite(near), np.minimum(near, NEARNESS_FAR), NEARNESS_FAR)
    if len(times) <= DEFAULT_CHUNK:
        return filtered_block(x, times, state)
    return np.concatenate([filtered_block(x[k:k + DEFAULT_CHUNK], times[k:k + DEFAULT_CHUNK],
                                          state) for k in range(0, len(times), DEFAULT_CHUNK)])


def filtered_block(x: Array, times: Array, state: LiveState) -> Array:
    """:func:`smoothed_nearness` of one block of frames ``x`` (F, P) at ``times`` (F,)."""
    if len(times) == 0:
        return x
    previous = np.concatenate([[state.near_time], times[:-1]])
    decay = np.maximum(times - previous, 0.0) / NEARNESS_SMOOTHING  # -log a_t
    gain = 1.0 - np.exp(-decay)
    if state.near is None:
        gain[0] = 1.0  # the first frame starts the filter at its own value
    since = np.cumsum(np.concatenate([[0.0], decay[1:]]))  # -log of a_1 ... a_t
    lower = np.tril(np.exp(-np.maximum(since[:, None] - since[None, :], 0.0)))
    y = (lower * gain[None, :]) @ x
    if state.near is not None:
        y += np.exp(-(decay[0] + since))[:, None] * state.near[None, :]
    state.near = y[-1].copy()
    state.near_time = float(times[-1])
    return y


def solve_limbs(solver: RetargetSolver, rot: Array, pose: BodyPose, decoded: Array,
                near: Array, allowed: Array, user_frames: Array, limbs: list[Limb],
                finger_sides: list[str], track: object = None, touches: object = None
                ) -> None:
    """``RetargetSolver._solve_limbs``: two-bone IK and effector frames of ``limbs``, then the
    fingers of ``finger_sides``, writing world rotations into ``rot`` (F, B, 3, 3) (on the
    solver's elements: ``track``, the skin keep-out's state, and ``touches``, what its elbows
    touch, are for a skin it has not)."""
    if solver._skin_solid is not None:
        raise ValueError("the reference solves on the elements only, not with a skin solid")
    av = solver._avatar
    stack = LimbStack.of(av, limbs)
    upper, lower, effector = stack.upper, stack.lower, stack.effector
    world = decoded[:, stack.frame_targets]  # (F, L, 3, 3)
    frame_rot, frame_org = rigid_fit(np.broadcast_to(stack.frame_local, world.shape), world)
    root = pose.frames[:, upper][..., :3, 3]
    solver._reach_assists(stack, limbs, rot, pose, decoded, near, allowed, frame_rot,
                        frame_org, root)
    reference = user_frames[:, stack.user_upper][..., :3, 0]
    sol = solve_two_bone(root, rot[:, upper], stack.upper_lengths, stack.lower_lengths,
                         frame_org, decoded[:, stack.pole_targets], reference)
    rot[:, upper], rot[:, lower] = sol.upper, sol.lower
    previous = rot[:, effector].copy()
    rot[:, effector] = frame_rot
    for k, limb in enumerate(limbs):
        if limb.children.size:
            # metacarpals keep their orientation relative to the hand
            turn = frame_rot[:, k] @ np.swapaxes(previous[:, k], -1, -2)
            rot[:, limb.children] = turn[:, None] @ rot[:, limb.children]
    if av.fingers is None:
        return
    placed = forward(av, rot, pose.frames[:, 0, :3, 3])
    for s in finger_sides:
        solver._solve_fingers(rot, placed, decoded, allowed, near, s)


@contextlib.contextmanager
def installed(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The solver's stages by this reference for the time of the block (the egocentric step
    stays the kernels', which ``tests/core/reference/egocentric.py`` checks on its own)."""
    with monkeypatch.context() as patch:
        patch.setattr(AvatarRig, "forward", forward)
        patch.setattr(RetargetSolver, "_raw_pose", raw_pose)
        patch.setattr(RetargetSolver, "_fingertips_again", fingertips_again)
        patch.setattr(RetargetSolver, "_solve_limbs", solve_limbs)
        for module in (solver, limb_stages, solid):
            if hasattr(module, "pushed_out"):
                patch.setattr(module, "pushed_out", pushed_out)
        patch.setattr(solver, "penetration", penetration)
        patch.setattr(solver, "nearness", nearness)
        yield
