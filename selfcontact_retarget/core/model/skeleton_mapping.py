"""Mapping a skeleton onto the canonical humanoid by its structure (bpy-free).

Used where bone names say nothing (``bone_017``, ``Skeleton_arm_joint_L__4_``): the hierarchy
and the rest geometry decide. The same mapper serves avatar rigs and source skeletons (BVH,
ASF): its input is plain arrays, bone names, parent indices and rest heads and tails.

How it reads a skeleton (Z up by default, any facing):

- the feet are the two lowest leaves whose common ancestor stands well above them; the head
  side is the highest leaf; the pelvis is the common ancestor of the feet and the head (the
  root of two leg chains and a spine);
- each leg chain's two longest consecutive bones are the thigh and the shin, then the foot and
  the toe;
- the arms are the two chains leaving the spine (between the pelvis and the head) that reach
  farthest sideways; the hand is the last bone of the chain where it splits (fingers), or its
  end; the two longest consecutive bones before it are the upper arm and the forearm, and the
  bone above the upper arm the clavicle;
- the head is the top bone of the central chain above the arms once face bones (barely rising
  above the bone below) and an end bone at the top of the head (a leaf on a bone that rises
  well above the neck) are passed over;
- left and right come from the rest positions (the side of the body a limb is on, the front
  given by the feet);
- each finger is a chain from the hand to a leaf; the thumb is the one leaving the hand nearest
  the wrist, the others are ordered across the knuckles from the thumb's side; a chain of four
  or five bones has a metacarpal when its first bone starts near the wrist, and a tip bone
  (a leaf past the last phalanx) otherwise or as its fifth bone.

Every canonical bone gets a confidence in [0, 1] and the reason for it, so a report can say
which guesses are weak. The result is an ordinary :class:`RigMapping` (preset ``structure``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .humanoid import FINGERS, SIDES, finger_joint_name
from .rig_bones import RigBones, RigMapping, canonical_of_slot
from .rig_matching import build_mapping

Array = NDArray[np.float64]
Slot = tuple[str, str | None, str | None]

STRUCTURE_PRESET = "structure"
"""The preset name of a mapping found from the hierarchy and rest geometry."""

FACE_RISE = 0.04
"""A bone at the top of the central chain rising less than this share of the torso (pelvis to
shoulders) above the bone below is a face bone (a facial root on the head joint, an eye)."""

END_BONE_RISE = 1.5
"""A leaf at the top of the central chain is an end bone at the top of the head when the bone
it hangs from (the head) rises at least this many times as much as the bone below that (a
neck); a head bone that is itself the leaf hangs from a neck that rises less than the spine
below it."""

__all__ = ["STRUCTURE_PRESET", "BoneMatch", "SkeletonRest", "StructureMapping", "map_by_structure"]


@dataclass(frozen=True, eq=False)
class SkeletonRest:
    """A skeleton in its rest pose: bone ``names`` (B,), ``parents`` (B,) (-1 for a root),
    ``heads`` and ``tails`` (B, 3) in one frame (metres or any unit), and that frame's ``up``
    (3,)."""

    names: tuple[str, ...]
    parents: NDArray[np.int64]
    heads: Array
    tails: Array
    up: Array = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self) -> None:
        n = len(self.names)
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if parents.shape != (n,):
            raise ValueError(f"SkeletonRest: {n} bone names but {parents.shape[0]} parents")
        if np.any((parents < -1) | (parents >= n)):
            raise ValueError(f"SkeletonRest: parent indices must be -1 or in 0..{n - 1}")
        object.__setattr__(self, "parents", parents)
        for label in ("heads", "tails", "up"):
            value = np.asarray(getattr(self, label), dtype=np.float64)
            shape = (3,) if label == "up" else (n, 3)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"SkeletonRest.{label}: expected finite numbers of shape "
                                 f"{shape}, got {value.shape}")
            object.__setattr__(self, label, value)
        norm = float(np.linalg.norm(self.up))
        if norm < 1e-9:
            raise ValueError("SkeletonRest.up: expected a non-zero direction")
        object.__setattr__(self, "up", self.up / norm)

    @classmethod
    def of(cls, names: Sequence[str], parents: ArrayLike, heads: ArrayLike, tails: ArrayLike,
           up: ArrayLike = (0.0, 0.0, 1.0)) -> SkeletonRest:
        return cls(tuple(names), np.asarray(parents), np.asarray(heads), np.asarray(tails),
                   np.asarray(up, dtype=np.float64))

    @property
    def bones(self) -> RigBones:
        return RigBones(self.names, tuple(int(p) for p in self.parents))


@dataclass(frozen=True)
class BoneMatch:
    """One canonical bone found by structure: the rig ``bone``, a ``confidence`` in [0, 1] and
    the ``reason``."""

    canonical: str
    bone: str
    confidence: float
    reason: str


@dataclass(frozen=True)
class StructureMapping:
    """The mapping found by structure and what each choice rests on."""

    mapping: RigMapping
    matches: tuple[BoneMatch, ...]

    @property
    def weakest(self) -> BoneMatch | None:
        return min(self.matches, key=lambda m: m.confidence) if self.matches else None

    def report(self) -> list[str]:
        """One line per canonical bone, weakest first, then the mapping's own problems."""
        lines = [f"{m.canonical} <- '{m.bone}' ({m.confidence:.2f}: {m.reason})"
                 for m in sorted(self.matches, key=lambda m: (m.confidence, m.canonical))]
        lines += [f"unmapped: {u}" for u in self.mapping.unmapped]
        lines += list(self.mapping.notes)
        return lines


class _Tree:
    """Hierarchy queries on a :class:`SkeletonRest`."""

    def __init__(self, rest: SkeletonRest) -> None:
        self.rest = rest
        n = len(rest.names)
        self.children: list[list[int]] = [[] for _ in range(n)]
        for i, p in enumerate(rest.parents):
            if p >= 0:
                self.children[int(p)].append(i)
        self.up = rest.up
        self.height = rest.heads @ self.up
        self.lengths = np.linalg.norm(rest.tails - rest.heads, axis=-1)

    def path_up(self, bone: int) -> list[int]:
        """``bone``, its parent, ... up to its root."""
        out = [bone]
        while self.rest.parents[out[-1]] >= 0 and len(out) <= len(self.rest.names):
            out.append(int(self.rest.parents[out[-1]]))
        return out

    def lca(self, bones: Sequence[int]) -> int | None:
        chains = [self.path_up(b) for b in bones]
        for candidate in chains[0]:
            if all(candidate in c for c in chains[1:]):
                return candidate
        return None

    def between(self, top: int, bottom: int) -> list[int]:
        """Bones below ``top`` down to ``bottom`` (inclusive), from the top down."""
        chain = self.path_up(bottom)
        return list(reversed(chain[:chain.index(top)])) if top in chain else []

    def chain_lengths(self, chain: Sequence[int]) -> Array:
        """(len(chain),) each bone's length along a chain: the distance to the next bone's head
        (a joint's first child need not be the next bone of the limb, as with twist bones),
        the last bone's own length."""
        heads = self.rest.heads[list(chain)]
        out = np.empty(len(chain))
        out[:-1] = np.linalg.norm(np.diff(heads, axis=0), axis=-1)
        out[-1] = self.lengths[chain[-1]]
        return out

    def leaves(self, root: int | None = None) -> list[int]:
        bones = range(len(self.rest.names)) if root is None else self.subtree(root)
        return [b for b in bones if not self.children[b]]

    def subtree(self, root: int) -> list[int]:
        out, stack = [], [root]
        while stack:
            b = stack.pop()
            out.append(b)
            stack.extend(self.children[b])
        return out


def _unit(v: Array) -> Array:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def _longest_pair(tree: _Tree, chain: Sequence[int], lengths: Array | None = None
                  ) -> tuple[int, float]:
    """Index i of the consecutive pair (chain[i], chain[i + 1]) longest together, and how much
    longer it is than the best other pair apart from it (a confidence in [0.5, 1])."""
    if len(chain) < 2:
        raise ValueError("a limb chain needs at least two bones")
    length = tree.chain_lengths(chain) if lengths is None else lengths
    sums = length[:-1] + length[1:]
    order = np.argsort(-sums, kind="stable")
    best = int(order[0])
    # A pair sharing a bone with the best one is no rival (it is the same limb).
    rivals = [sums[k] for k in order[1:] if abs(int(k) - best) > 1]
    second = max(rivals) if rivals else 0.0
    return best, float(np.clip(1.0 - second / max(sums[best], 1e-12), 0.0, 1.0) * 0.5 + 0.5)


def _real(tree: _Tree, chain: list[int], lengths: Array) -> tuple[list[int], Array]:
    """The bones of ``chain`` that span some length (joints at one place, a twist bone on its
    limb's joint, are dropped)."""
    keep = lengths > 1e-6 * max(float(lengths.max()), 1e-12)
    keep[-1] = True
    return [b for b, k in zip(chain, keep, strict=True) if k], lengths[keep]


@dataclass
class _Found:
    slots: dict[Slot, str] = field(default_factory=dict)
    matches: list[BoneMatch] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    tips: dict[str, str] = field(default_factory=dict)

    def put(self, slot: Slot, bone: str, confidence: float, reason: str) -> None:
        self.slots[slot] = bone
        self.matches.append(BoneMatch(canonical_of_slot(*slot), bone,
                                      round(float(np.clip(confidence, 0.0, 1.0)), 3), reason))


def _feet(tree: _Tree) -> tuple[int, int] | None:
    """The two lowest leaves on different legs (their common ancestor well above them)."""
    leaves = sorted(tree.leaves(), key=lambda b: tree.height[b])
    if len(leaves) < 3:
        return None
    span = float(tree.height.max() - tree.height.min())
    first = leaves[0]
    for other in leaves[1:]:
        lca = tree.lca([first, other])
        if lca is not None and tree.height[lca] - tree.height[first] > 0.3 * span:
            return first, other
    return None


def _leg(tree: _Tree, pelvis: int, foot_leaf: int, side: str, found: _Found) -> None:
    names = tree.rest.names
    chain = tree.between(pelvis, foot_leaf)
    if len(chain) < 3:
        found.notes.append(f"leg {side}: the chain below the pelvis has {len(chain)} bones; "
                           "expected a thigh, a shin and a foot")
        return
    chain, lengths = _real(tree, chain, tree.chain_lengths(chain))
    if len(chain) < 3:
        found.notes.append(f"leg {side}: expected a thigh, a shin and a foot below the pelvis")
        return
    # the thigh and shin come before the foot: the last two bones are not among them
    i, confidence = _longest_pair(tree, chain[:-1], lengths[:-1])
    thigh, shin = chain[i], chain[i + 1]
    found.put(("thigh", side, None), names[thigh], confidence, "the longer pair of the leg chain")
    found.put(("shin", side, None), names[shin], confidence, "below the thigh")
    if i + 2 < len(chain):
        found.put(("foot", side, None), names[chain[i + 2]], confidence, "below the shin")
        if i + 3 < len(chain):
            found.put(("toe", side, None), names[chain[i + 3]], confidence * 0.9,
                      "below the foot")


def _hand_of(tree: _Tree, chain: list[int]) -> int:
    """The hand on an arm chain: the last bone whose subtree splits into several chains (the
    fingers), or the chain's last bone of some length."""
    for k in range(len(chain) - 1, 1, -1):
        if len(_finger_chains(tree, chain[k])) >= 2:
            return k
    return len(chain) - 1


def _arm(tree: _Tree, spine_bone: int, start: int, side: str, found: _Found) -> int | None:
    """Map one arm from its first bone ``start`` (a child of ``spine_bone``); returns the hand."""
    names = tree.rest.names
    far = max(tree.leaves(start),
              key=lambda b: float(np.linalg.norm(tree.rest.tails[b] - tree.rest.heads[start])))
    chain = [start, *tree.between(start, far)]
    h = _hand_of(tree, chain)
    before, lengths = _real(tree, chain[:h + 1], tree.chain_lengths(chain[:h + 1]))
    before, lengths = before[:-1], lengths[:-1]
    if len(before) < 2:
        found.notes.append(f"arm {side}: expected an upper arm and a forearm above the hand "
                           f"'{names[chain[h]]}'")
        return None
    i, confidence = _longest_pair(tree, before, lengths)
    found.put(("upperarm", side, None), names[before[i]], confidence,
              "the longer pair of the arm chain")
    found.put(("forearm", side, None), names[before[i + 1]], confidence, "below the upper arm")
    found.put(("hand", side, None), names[chain[h]], 0.9 if tree.children[chain[h]] else 0.6,
              "where the arm splits into fingers" if tree.children[chain[h]]
              else "the end of the arm chain")
    if i >= 1:
        found.put(("clavicle", side, None), names[before[i - 1]], 0.8,
                  "between the spine and the upper arm")
    return chain[h]


def _finger_chains(tree: _Tree, hand: int) -> list[list[int]]:
    """Each leaf's chain below the hand, from where it stops sharing bones with the others."""
    leaves = [b for b in tree.leaves(hand) if b != hand]
    paths = [tree.between(hand, leaf) for leaf in leaves]
    out = []
    for k, path in enumerate(paths):
        shared = 0
        for other in paths[:k] + paths[k + 1:]:
            n = 0
            while n < min(len(path), len(other)) and path[n] == other[n]:
                n += 1
            shared = max(shared, n)
        chain = path[shared:]
        if chain:
            out.append(chain)
    return out


def _fingers(tree: _Tree, hand: int, side: str, found: _Found) -> None:
    names, heads = tree.rest.names, tree.rest.heads
    chains = _finger_chains(tree, hand)
    if len(chains) != 5:
        found.notes.append(f"hand {side} ('{names[hand]}'): {len(chains)} finger chains, "
                           "expected 5; fingers are not mapped")
        return
    wrist = heads[hand]
    # Each chain split into (metacarpal or None, three phalanges, tip bone or None).
    split = []
    for chain in chains:
        real = [b for b in chain if tree.lengths[b] > 1e-6]
        parts = _split_finger(tree, wrist, real if len(real) >= 3 else chain)
        if parts is None:
            found.notes.append(f"hand {side}: a finger chain of {len(chain)} bones from "
                               f"'{names[chain[0]]}'; expected 3 to 5; fingers are not mapped")
            return
        split.append(parts)
    bases = np.array([heads[p[1][0]] for p in split])
    metas = np.array([heads[p[0]] if p[0] is not None else heads[p[1][0]] for p in split])
    # The thumb leaves the hand nearest the wrist.
    leave = np.linalg.norm(metas - wrist, axis=-1) + np.linalg.norm(bases - wrist, axis=-1)
    order_leave = np.argsort(leave, kind="stable")
    thumb = int(order_leave[0])
    margin = float((leave[order_leave[1]] - leave[thumb]) / max(leave[order_leave[1]], 1e-12))
    others = [k for k in range(5) if k != thumb]
    across = bases[others] - bases[others].mean(axis=0)
    _, _, vt = np.linalg.svd(across)
    axis = vt[0]
    if np.dot(bases[thumb] - bases[others].mean(axis=0), axis) > 0:
        axis = -axis
    t = across @ axis
    ordered = [others[k] for k in np.argsort(t, kind="stable")]
    gaps = np.diff(np.sort(t))
    spread = float(gaps.min() / max(np.abs(t).max(), 1e-12)) if len(gaps) else 0.0
    confidence_thumb = float(np.clip(0.5 + 2.0 * margin, 0.0, 1.0))
    confidence_row = float(np.clip(0.5 + spread, 0.0, 1.0))
    for finger, k in zip(FINGERS, [thumb, *ordered], strict=True):
        meta, phalanges, tip = split[k]
        conf = confidence_thumb if finger == "thumb" else min(confidence_thumb, confidence_row)
        reason = ("the finger leaving the hand nearest the wrist" if finger == "thumb"
                  else f"finger {FINGERS.index(finger)} across the knuckles from the thumb")
        if meta is not None:
            found.put(("metacarpal", side, finger), names[meta], conf, reason)
        for segment, bone in zip(("01", "02", "03"), phalanges, strict=True):
            found.put((segment, side, finger), names[bone], conf, reason)
        if tip is not None:
            found.tips[finger_joint_name(finger, "tip", side)] = names[tip]


def _split_finger(tree: _Tree, wrist: Array, chain: list[int]
                  ) -> tuple[int | None, list[int], int | None] | None:
    heads = tree.rest.heads
    if len(chain) == 3:
        return None, chain, None
    if len(chain) == 4:
        # A metacarpal starts at the wrist; a first phalanx at the knuckle, well out from it.
        near = float(np.linalg.norm(heads[chain[0]] - wrist))
        next_out = float(np.linalg.norm(heads[chain[1]] - wrist))
        if near < 0.5 * next_out:
            return chain[0], chain[1:], None
        return None, chain[:3], chain[3]
    if len(chain) == 5:
        return chain[0], chain[1:4], chain[4]
    return None


def _head(tree: _Tree, central: list[int], first: int, torso: float) -> tuple[int, float]:
    """The head bone on the central chain (pelvis to the top, ``first`` the index of the first
    bone above the arms), and a confidence. ``torso`` is the height from the pelvis to the
    shoulders. From the top down, face bones (rising barely above the bone below: a facial root
    on the head joint, eyes) are passed over, then an end bone at the top of the head (a leaf
    whose parent, the head, rises well above the bone below it); what is left on top is the
    head."""
    heights = tree.height[central]
    k = len(central) - 1
    confidence = 0.9
    while k > first and heights[k] - heights[k - 1] < FACE_RISE * torso:
        k -= 1
        confidence = 0.75
    if k - 2 >= first - 1 and k >= 2 and not tree.children[central[k]]:
        parent_rise = heights[k] - heights[k - 1]
        below_rise = heights[k - 1] - heights[k - 2]
        if parent_rise >= END_BONE_RISE * max(below_rise, 1e-12):
            k -= 1
        elif parent_rise >= 0.75 * END_BONE_RISE * below_rise:
            confidence = 0.6
    return central[k], confidence


def map_by_structure(rest: SkeletonRest) -> StructureMapping:
    """Map ``rest`` onto the canonical humanoid from its hierarchy and rest geometry.

    The result's mapping is incomplete (``unmapped`` says what is missing) when the skeleton
    does not read as a humanoid: no two legs, no arms, no head."""
    tree = _Tree(rest)
    names = rest.names
    bones = rest.bones
    found = _Found()
    if not names:
        raise ValueError("the skeleton has no bones; expected a humanoid")
    feet = _feet(tree)
    top_leaf = max(tree.leaves(), key=lambda b: float(tree.rest.tails[b] @ tree.up))
    if feet is None:
        found.notes.append("no two legs found (two low leaves whose common ancestor stands "
                           "well above them)")
        return _finish(bones, found)
    pelvis = tree.lca([*feet, top_leaf])
    if pelvis is None:
        found.notes.append("the feet and the top of the skeleton share no ancestor")
        return _finish(bones, found)
    found.put(("pelvis", None, None), names[pelvis], 0.9, "the root of the legs and the spine")
    # Left from the rest positions: the character's front is where its feet point.
    up = tree.up
    # (the toes reach ahead of the hips; the legs' sideways spread cancels between the two)
    ahead = sum(rest.tails[f] - rest.heads[pelvis] for f in feet)
    forward = ahead - np.dot(ahead, up) * up
    if np.linalg.norm(forward) < 1e-6:
        forward = np.array([0.0, -1.0, 0.0])
    forward = _unit(forward)
    left = _unit(np.cross(up, forward))
    centre = rest.heads[pelvis]
    lateral = [float(np.dot(rest.heads[f] - centre, left)) for f in feet]
    leg_sides = ("l", "r") if lateral[0] > lateral[1] else ("r", "l")
    for foot, side in zip(feet, leg_sides, strict=True):
        _leg(tree, pelvis, foot, side, found)
    # The central chain: from the pelvis up to the top; arms leave it sideways.
    central = tree.between(pelvis, top_leaf)
    branches: list[tuple[float, int, int]] = []
    for spine_bone in central:
        for child in tree.children[spine_bone]:
            if child in central:
                continue
            sub = tree.subtree(child)
            reach = rest.tails[sub] - rest.heads[child]
            side_reach = float(np.max(np.abs(reach @ left)))
            branches.append((side_reach, spine_bone, child))
    branches.sort(reverse=True)
    arms: dict[str, tuple[int, int]] = {}
    for reach, spine_bone, child in branches:
        sub = tree.subtree(child)
        side = "l" if float(np.mean(rest.tails[sub] @ left - np.dot(centre, left))) > 0 else "r"
        if side not in arms and reach > 1e-6:
            arms[side] = (spine_bone, child)
        if len(arms) == 2:
            break
    hands = {}
    for side, (spine_bone, child) in arms.items():
        hand = _arm(tree, spine_bone, child, side, found)
        if hand is not None:
            hands[side] = hand
    if len(arms) == 2:
        highest_branch = max(central.index(arms[s][0]) for s in SIDES)
        shoulders = [rest.heads[bones.index[found.slots[("upperarm", s, None)]]]
                     for s in SIDES if ("upperarm", s, None) in found.slots]
        if highest_branch + 1 < len(central) and shoulders:
            torso = float(np.mean([p @ up for p in shoulders]) - tree.height[pelvis])
            head, confidence = _head(tree, central, highest_branch + 1, max(torso, 1e-9))
            found.put(("head", None, None), names[head], confidence,
                      "the top of the central chain below any face or end bones")
    else:
        found.notes.append(f"{len(arms)} arm chains leave the spine; expected 2")
    for side, hand in hands.items():
        _fingers(tree, hand, side, found)
    return _finish(bones, found)


def _finish(bones: RigBones, found: _Found) -> StructureMapping:
    mapping = build_mapping(bones, STRUCTURE_PRESET, 1.0, found.slots, list(found.notes),
                            lambda key: "a bone found from the skeleton's structure")
    if found.tips and mapping.topology is not None and mapping.topology.fingers:
        mapping = mapping.with_finger_tips({**mapping.finger_tips, **found.tips})
    kept = set(mapping.bone_map.values())
    matches = [m for m in found.matches if m.bone in kept]
    ends = [m.confidence for m in matches if m.canonical in ("pelvis", "head")]
    matches += [BoneMatch(c, r, min(ends, default=0.5), "between the pelvis and the head")
                for c, r in mapping.bone_map.items() if c.startswith("spine_")]
    matches = tuple(matches)
    return StructureMapping(mapping, matches)
