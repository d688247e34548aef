"""The avatar's rig as the solver poses it: its bones, limbs and fingers as arrays built once
(:class:`AvatarRig`, with its forward kinematics), the limbs solved together
(:class:`LimbStack`), and the constants of the compiled kernels' calls (``kernels.solver``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..geometry import transforms as tf
from ..kernels import solver as solver_kernels
from ..kernels.arrays import writable
from ..model.body_model import BodyModel
from ..model.humanoid import FINGERS, SIDES, Topology, finger_bone_name
from ..model.pose import BodyPose
from .arm_contacts import HandFingers, Limb
from .egocentric import EgocentricMap
from .ik import THUMB_TURN, FingerChains, rotation_about
from .reconstruction import finger_chains_of

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class RawPoseArrays:
    """The raw pose's constants as ``solver_kernels.raw_pose_kernel`` takes them (built
    once): the pelvis's turn from the performer's (3, 3), its rest rotation (3, 3), the
    vertebrae's (N, 3, 3) and lengths (1, N), the clavicles' bones (2, 4) (performer's
    clavicle, its parent, avatar's clavicle, its parent) and the performer's rest rotations
    relative to their parents (B_u, 3, 3)."""

    pelvis_from_user: Array
    pelvis_rest: Array
    spine_rest: Array
    spine_lengths: Array
    clavicles: NDArray[np.int64]
    user_rest_relative: Array


@dataclass(frozen=True, eq=False)
class LimbStack:
    """L limbs solved together (:meth:`RetargetSolver._solve_limbs`): their bones, targets and
    lengths as arrays over the limb axis (L,), built once per set of limbs. ``frame_targets``
    (L, 3), ``frame_local`` (L, 3, 3); ``arms`` the positions of the arms among them and
    ``arm_limbs`` those limbs."""

    upper: NDArray[np.int64]
    lower: NDArray[np.int64]
    effector: NDArray[np.int64]
    frame_targets: NDArray[np.int64]
    frame_local: Array
    pole_targets: NDArray[np.int64]
    user_upper: NDArray[np.int64]
    upper_lengths: Array
    lower_lengths: Array
    arms: NDArray[np.int64]
    arm_limbs: list[Limb]
    children: NDArray[np.int64]
    """(L, C) each effector's children, -1 padded (the compiled path's)."""
    contact_targets: NDArray[np.int64]
    """The targets whose nearness to a contact can start a reach assist: the hands'
    fingertips and the arms' elbows (the compiled path runs the assists only then)."""

    @classmethod
    def of(cls, av: AvatarRig, limbs: list[Limb]) -> LimbStack:
        def ints(values: list[int]) -> NDArray[np.int64]:
            return np.array(values, dtype=np.int64)

        upper = ints([limb.upper for limb in limbs])
        lower = ints([limb.lower for limb in limbs])
        arms = [k for k, limb in enumerate(limbs) if limb.clavicle >= 0]
        width = max(limb.children.size for limb in limbs)
        children = np.full((len(limbs), width), -1, dtype=np.int64)
        for k, limb in enumerate(limbs):
            children[k, :limb.children.size] = limb.children
        contact = [limbs[k].pole_target for k in arms]
        if av.fingers is not None:
            contact += [t for limb in limbs if limb.side
                        for t in av.fingers[limb.side].tip_targets.tolist()]
        return cls(upper, lower, ints([limb.effector for limb in limbs]),
                   ints(np.stack([limb.frame_targets for limb in limbs])),
                   np.ascontiguousarray(np.stack([limb.frame_local for limb in limbs]),
                                        dtype=np.float64),
                   ints([limb.pole_target for limb in limbs]),
                   ints([limb.user_upper for limb in limbs]),
                   np.ascontiguousarray(av.lengths[upper], dtype=np.float64),
                   np.ascontiguousarray(av.lengths[lower], dtype=np.float64), ints(arms),
                   [limbs[k] for k in arms], children, ints(contact))


@dataclass(frozen=True, eq=False)
class FingerArrays:
    """One hand's fingers as ``solver_kernels.place_limbs_kernel`` takes them: whether there
    are any, the metacarpals (5,), phalanges (5, 3) and tip targets (5,), and the chains'
    arrays (``FingerChains.kernel_arrays``)."""

    fingers: bool
    metacarpals: NDArray[np.int64]
    phalanges: NDArray[np.int64]
    tip_targets: NDArray[np.int64]
    chains: tuple[Array, ...]

    @staticmethod
    def of(hand: HandFingers) -> FingerArrays:
        return FingerArrays(True, np.ascontiguousarray(hand.metacarpals, dtype=np.int64),
                            np.ascontiguousarray(hand.phalanges, dtype=np.int64),
                            np.ascontiguousarray(hand.tip_targets, dtype=np.int64),
                            hand.chains.kernel_arrays)

    @staticmethod
    def none() -> FingerArrays:
        """No fingers: arrays of the kernel's types that it does not read."""
        ints = np.zeros(5, dtype=np.int64)
        return FingerArrays(False, ints, np.zeros((5, 3), dtype=np.int64), ints,
                            (np.zeros((5, 3, 3, 3)), np.zeros((5, 3)), np.zeros((5, 3, 3)),
                              np.zeros(5), np.zeros((5, 4)), np.zeros((5, 5)), np.zeros(5)))



@dataclass(frozen=True, eq=False)
class AvatarRig:
    topology: Topology
    bone_count: int
    rest_offsets: Array
    rest_rot: Array
    rest_world: Array
    lengths: Array
    copied: NDArray[np.int64]
    copied_from: NDArray[np.int64]
    user_pelvis: int
    pelvis: int
    pelvis_length: float
    spine: NDArray[np.int64]
    spine_lengths: Array
    limbs: dict[str, tuple[Limb, ...]]
    fingers: dict[str, HandFingers] | None
    clavicles: tuple[tuple[int, int, int, int], ...]
    parents: NDArray[np.int64]
    _frame_lengths: dict[int, Array] = field(default_factory=dict)
    """The bone lengths broadcast to (F, B), per frame count F (a pose's, every step)."""

    @classmethod
    def build(cls, body: BodyModel, ego: EgocentricMap, user_body: BodyModel) -> AvatarRig:
        topo = body.topology
        user_topology = user_body.topology
        sk = body.skeleton
        user_topo_index = user_topology.bone_index
        parents = np.array(topo.parent_indices)
        if not (np.all(parents[1:] < np.arange(1, len(parents))) and (parents[1:] >= 0).all()):
            # the kernels' forward kinematics walk the bones in order
            raise ValueError("expected an avatar skeleton whose bones come after their parents "
                             f"(the canonical order), got parents {topo.parent_indices}")
        rest = sk.rest_frames
        rel = rest.copy()
        rel[1:] = tf.rigid_inverse(rest[parents[1:]]) @ rest[1:]
        spine = np.array([topo.bone_index[n] for n in topo.spine_bone_names], dtype=np.int64)
        copied = [i for i, b in enumerate(topo.bones) if i not in set(spine.tolist())]
        missing = [topo.bones[i].name for i in copied if topo.bones[i].name not in
                   user_topo_index]
        if missing:
            raise ValueError(f"the avatar has bones {missing} that the performer model lacks")
        names = [t.name for t in ego.targets]
        index = topo.bone_index

        def target(name: str) -> int:
            return names.index(name)

        limbs = {}
        for s in SIDES:
            arm_children = np.array([index[finger_bone_name(f, "metacarpal", s)]
                                     for f in FINGERS] if topo.fingers else [], dtype=np.int64)
            hand_len = sk.lengths[index[f"hand_{s}"]]
            foot_len = sk.lengths[index[f"foot_{s}"]]
            hand_targets = [target(f"wrist_{s}"), target(f"hand_end_{s}"),
                            target(f"hand_side_{s}")]
            foot_targets = [target(f"ankle_{s}"), target(f"toe_{s}"), target(f"foot_side_{s}")]

            def local(targets: list[int], length: float) -> Array:
                return np.array([[ego.targets[t].across * length, 0.0,
                                  ego.targets[t].along * length] for t in targets])

            tips = [target(f"{f}_tip_{s}") for f in FINGERS if f"{f}_tip_{s}" in names]
            limbs[s] = (
                Limb(index[f"upperarm_{s}"], index[f"forearm_{s}"], index[f"hand_{s}"],
                      arm_children, np.array(hand_targets), local(hand_targets, hand_len),
                      target(f"elbow_{s}"), user_topo_index[f"upperarm_{s}"],
                      index[f"clavicle_{s}"], np.array(hand_targets + tips), s),
                Limb(index[f"thigh_{s}"], index[f"shin_{s}"], index[f"foot_{s}"],
                      np.zeros(0, dtype=np.int64), np.array(foot_targets),
                      local(foot_targets, foot_len), target(f"knee_{s}"),
                      user_topo_index[f"thigh_{s}"], -1, np.array(foot_targets), ""),
            )
        fingers = None
        if topo.fingers and all(f"{f}_tip_{s}" in names for f in FINGERS for s in SIDES):
            fingers = {}
            for s in SIDES:
                fingers[s] = HandFingers(
                    np.array([index[finger_bone_name(f, "metacarpal", s)] for f in FINGERS]),
                    np.array([[index[finger_bone_name(f, seg, s)] for seg in ("01", "02", "03")]
                              for f in FINGERS]),
                    np.array([target(f"{f}_tip_{s}") for f in FINGERS]),
                    neutral_finger_chains(finger_chains_of(topo, rest, sk.lengths, s), body,
                                          user_body, s))
        return cls(
            topology=topo, bone_count=len(topo.bones), rest_offsets=rel[:, :3, 3].copy(),
            rest_rot=rel[:, :3, :3].copy(), rest_world=rest[:, :3, :3].copy(),
            lengths=sk.lengths.copy(),
            copied=np.array(copied, dtype=np.int64),
            copied_from=np.array([user_topo_index[topo.bones[i].name] for i in copied],
                                 dtype=np.int64),
            user_pelvis=user_topo_index["pelvis"], pelvis=index["pelvis"],
            pelvis_length=float(sk.lengths[index["pelvis"]]), spine=spine,
            spine_lengths=sk.lengths[spine].copy(), limbs=limbs, fingers=fingers,
            clavicles=tuple(
                (user_topo_index[f"clavicle_{s}"],
                 user_topology.parent_indices[user_topo_index[f"clavicle_{s}"]],
                 index[f"clavicle_{s}"], topo.parent_indices[index[f"clavicle_{s}"]])
                for s in SIDES),
            parents=np.maximum(parents, 0))

    def forward(self, rot: Array, root: Array) -> BodyPose:
        """World frames (F, B, 4, 4) from world rotations (F, B, 3, 3) and the root's head
        (F, 3): each bone's head at its rest offset in its parent's frame."""
        frames = np.empty((*rot.shape[:2], 4, 4))
        solver_kernels.forward_kernel(writable(rot), writable(root), self.parents,
                                      self.rest_offsets, frames)
        return BodyPose(self.topology, frames, self.frame_lengths(rot.shape[0]))

    def frame_lengths(self, count: int) -> Array:
        """The bone lengths broadcast to (F, B) for ``count`` frames (built once per count)."""
        lengths = self._frame_lengths.get(count)
        if lengths is None:
            lengths = np.broadcast_to(self.lengths, (count, self.bone_count))
            self._frame_lengths[count] = lengths
        return lengths


def neutral_finger_chains(chains: FingerChains, avatar: BodyModel, user: BodyModel,
                          side: str) -> FingerChains:
    """The avatar's finger chains of one hand with the performer's extended fingers as their
    neutral: each first phalanx rests where the performer's does relative to the hand, and the
    two distal joints rest straight (a rig's rest pose usually curls its fingers).

    Eq. 3 takes the distance of a straight finger to its tip, and the realignment's caps are
    about the extended finger; measured from a rig's curled rest they would allow a curled
    finger less flexion and no straightening (a clap's flat fingers were capped 20 to 30
    degrees short), and a thumb whose rig rest is turned away from the palm would always sit
    at its yaw cap."""
    rest_local = chains.rest_local.copy()
    a_rest = avatar.skeleton.rest_frames[:, :3, :3]
    u_rest = user.skeleton.rest_frames[:, :3, :3]
    a_index, u_index = avatar.topology.bone_index, user.topology.bone_index
    hand = f"hand_{side}"
    for f, finger in enumerate(FINGERS):
        meta, first = (finger_bone_name(finger, seg, side) for seg in ("metacarpal", "01"))
        in_hand = u_rest[u_index[hand]].T @ u_rest[u_index[first]]
        rest_local[f, 0] = a_rest[a_index[meta]].T @ a_rest[a_index[hand]] @ in_hand
    # straighten the distal joints: undo each one's rest flexion about its parent's +X
    z = rest_local[:, 1:, :, 2]
    flexion = np.arctan2(-z[..., 1], z[..., 2])
    rest_local[:, 1:] = rotation_about(np.array([1.0, 0.0, 0.0]), -flexion) @ rest_local[:, 1:]
    turn = np.where([f == "thumb" for f in FINGERS], THUMB_TURN, 0.0) * chains.yaw_sign
    measure = rest_local[:, 0] @ rotation_about(np.array([0.0, 0.0, 1.0]), turn)
    return FingerChains(rest_local, chains.lengths, measure, chains.yaw_sign, chains.limits)
