"""Body partition (paper Fig. 2): lower body, trunk (shared by both upper layers), left and right arm.

Two jobs:
- `canonical_joint_names(skeleton)`: rename a rig's joints to the canonical CMU MotionBuilder
  names (Hips, LHipJoint, LeftUpLeg, ..., LeftShoulder = clavicle, LeftArm = upper arm, ...).
  The CMU 3ds Max style (131_01) maps joint for joint; other rigs (Mixamo, Unreal) get the
  names that have a clear counterpart.
- `partition_skeleton(skeleton, overrides)`: the layers and key joints, by structure first
  (the trunk is the chain from the root to the head; arms branch off it; the rest is lower
  body) and name patterns second (which side is left), overridable with explicit joints.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from motionsplice.core.skeleton import Skeleton
from motionsplice.errors import MotionspliceError


class PartitionError(MotionspliceError):
    """A skeleton whose body parts cannot be identified (or overrides that do not fit it)."""

    code = "partition_invalid"


@dataclass(frozen=True, eq=False)
class BodyPartition:
    """Joint index arrays per layer, plus the named joints the method needs."""

    lower: np.ndarray  # root, pelvis, legs
    trunk: np.ndarray  # spine, neck, head: belongs to both upper layers
    left_arm: np.ndarray  # shoulder (clavicle) down to the fingers
    right_arm: np.ndarray
    pelvis: int  # the root joint
    left_hand: int  # end effector joint of each arm
    right_hand: int
    left_foot: int
    right_foot: int
    left_toe: int
    right_toe: int
    # added fields (defaults keep the contract's constructor working)
    left_hip: int = -1  # thigh joint (hip joint centre): heading from left_hip - right_hip
    right_hip: int = -1
    left_shoulder: int = -1  # upper-arm joint (shoulder joint centre): arm extension for apexes
    right_shoulder: int = -1
    head: int = -1
    left_elbow: int = -1  # forearm joint (elbow joint centre); -1: the hand's parent
    right_elbow: int = -1

    def arm(self, hand: str) -> np.ndarray:
        return self.left_arm if hand == "left" else self.right_arm

    def hand(self, hand: str) -> int:
        return self.left_hand if hand == "left" else self.right_hand

    def foot(self, side: str) -> int:
        return self.left_foot if side == "left" else self.right_foot

    def toe(self, side: str) -> int:
        return self.left_toe if side == "left" else self.right_toe

    def shoulder(self, hand: str) -> int:
        return self.left_shoulder if hand == "left" else self.right_shoulder

    def elbow(self, hand: str) -> int:
        return self.left_elbow if hand == "left" else self.right_elbow

    def upper(self, hand: str) -> np.ndarray:
        """The joints one upper layer drives: the trunk plus that arm."""
        return np.concatenate([self.trunk, self.arm(hand)])

    def layer_of(self, joint: int) -> str:
        for name in ("lower", "trunk", "left_arm", "right_arm"):
            if joint in getattr(self, name):
                return name
        raise KeyError(joint)


# -- canonical names --------------------------------------------------------------------------

CANONICAL_NAMES = (
    "Hips",
    "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb",
)  # fmt: skip

# CMU 3ds Max-style names, in the same file order as CANONICAL_NAMES (131_01). Note the
# shifts: 3ds "LeftShoulder" is the upper arm (canonical LeftArm) and 3ds "Neck" is Neck1.
CMU_3DSMAX_NAMES = (
    "Hips",
    "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe",
    "RHipJoint", "RightHip", "RightKnee", "RightAnkle", "RightToe",
    "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head",
    "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb",
    "RightCollar", "RightShoulder", "RightElbow", "RightWrist", "rhand", "RFingers", "RThumb",
)  # fmt: skip

# Joint names that only occur in the 3ds Max style: any of them means the whole map applies.
_3DSMAX_MARKERS = frozenset({"LeftCollar", "RightCollar", "LeftHip", "LeftKnee", "lowerneck", "Chest2"})

# Other rigs: (pattern on the lower-cased, namespace-stripped name, canonical name). Side
# tokens are normalised first to "left"/"right" so one pattern serves both sides.
_GENERIC_PATTERNS = (
    (r"^(hips|pelvis|root)$", "Hips"),
    (r"^(left|right)(upleg|thigh|upperleg|hip)$", "{S}UpLeg"),
    (r"^(left|right)(leg|calf|shin|knee|lowerleg)$", "{S}Leg"),
    (r"^(left|right)(foot|ankle)$", "{S}Foot"),
    (r"^(left|right)(toebase|toe|ball|toes)$", "{S}ToeBase"),
    (r"^(left|right)(shoulder|clavicle|collar)$", "{S}Shoulder"),
    (r"^(left|right)(arm|upperarm)$", "{S}Arm"),
    (r"^(left|right)(forearm|lowerarm|elbow)$", "{S}ForeArm"),
    (r"^(left|right)(hand|wrist)$", "{S}Hand"),
    (r"^(neck|neck01|neck_01)$", "Neck"),
    (r"^head$", "Head"),
)


def _common_prefix(names: Sequence[str]) -> str:
    """A prefix every joint's name shares, ending at a separator ("Character1_", "DEF-", "Bip01 ")."""
    bases = [n.rsplit(":", 1)[-1] for n in names]
    if len(bases) < 2:
        return ""
    first, last = min(bases), max(bases)
    common = next((first[:i] for i, (a, b) in enumerate(zip(first, last, strict=False)) if a != b), first)
    cut = max(common.rfind(c) for c in "_- .")
    return common[: cut + 1] if cut >= 0 else ""


def _side_normalised(name: str, prefix: str = "") -> str:
    """Lower-case, namespace-free name with the side as a 'left'/'right' prefix and no separators.

    mixamorig:LeftArm -> leftarm, upperarm_l -> leftupperarm, clavicle_r -> rightclavicle,
    L_Foot -> leftfoot, upper_arm.L.001 -> leftupperarm001 (a Blender segment number is kept
    after the side); prefix (shared by every joint, e.g. "DEF-") is dropped.
    """
    base = name.rsplit(":", 1)[-1]
    if prefix and base.startswith(prefix):
        base = base[len(prefix) :]
    low = base.lower()
    segment = re.search(r"[._]\d{3}$", low)
    number = ""
    if segment:
        low, number = low[: segment.start()], low[segment.start() + 1 :]
    for side in ("left", "right"):
        s = side[0]
        for pat in (rf"^{side}[_\-\s.]?", rf"[_\-\s.]{side}$", rf"^{s}[_\-\s.]", rf"[_\-\s.]{s}$"):
            if re.search(pat, low):
                rest = re.sub(pat, "", low)
                return side + re.sub(r"[_\-\s.]", "", rest) + number
    return re.sub(r"[_\-\s.]", "", low) + number


def canonical_name_map(skeleton: Skeleton) -> dict[str, str]:
    """Old name -> canonical name for the joints that have a clear canonical counterpart."""
    names = skeleton.names
    if names == CANONICAL_NAMES:
        return {}
    if _3DSMAX_MARKERS & set(names):
        if len(names) != len(CMU_3DSMAX_NAMES) or set(names) != set(CMU_3DSMAX_NAMES):
            raise PartitionError(
                "skeleton looks like the CMU 3ds Max style but its joints differ: "
                f"unexpected {sorted(set(names) - set(CMU_3DSMAX_NAMES))}, "
                f"missing {sorted(set(CMU_3DSMAX_NAMES) - set(names))}"
            )
        mapping = dict(zip(CMU_3DSMAX_NAMES, CANONICAL_NAMES, strict=True))
        # Same topology is what makes a pure rename valid: check it, parent by parent.
        for j, name in enumerate(names):
            p = skeleton.parents[j]
            if (
                p >= 0
                and CANONICAL_NAMES.index(mapping[names[p]]) != _CANONICAL_PARENTS[CANONICAL_NAMES.index(mapping[name])]
            ):
                raise PartitionError(f"joint {name!r} has parent {names[p]!r}, not the CMU topology")
        return mapping
    mapping: dict[str, str] = {}
    prefix = _common_prefix(names)
    for name in names:
        base = name.rsplit(":", 1)[-1]  # "mixamorig:Spine" -> "Spine"
        if prefix and base.startswith(prefix):  # "Character1_Hips" -> "Hips"
            base = base[len(prefix) :]
        if base != name:
            mapping[name] = base
        key = _side_normalised(name, prefix)
        for pattern, target in _GENERIC_PATTERNS:
            m = re.match(pattern, key)
            if m:
                side = m.group(1) if m.groups() and m.group(1) in ("left", "right") else ""
                mapping[name] = target.replace("{S}", side.capitalize())
                break
    # A rename must keep names unique: drop targets claimed twice or already taken.
    taken = [mapping.get(n, n) for n in names]
    dupes = {t for t in taken if taken.count(t) > 1}
    return {k: v for k, v in mapping.items() if v not in dupes and k != v}


# Parent of each canonical joint, by index into CANONICAL_NAMES (the CMU hierarchy).
_CANONICAL_PARENTS = (
    -1,
    0, 1, 2, 3, 4,
    0, 6, 7, 8, 9,
    0, 11, 12, 13, 14, 15,
    13, 17, 18, 19, 20, 21, 20,
    13, 24, 25, 26, 27, 28, 27,
)  # fmt: skip


def canonical_joint_names(skeleton: Skeleton) -> Skeleton:
    """The skeleton with canonical CMU MotionBuilder joint names (topology and offsets unchanged)."""
    mapping = canonical_name_map(skeleton)
    return skeleton.renamed(mapping) if mapping else skeleton


# -- partition --------------------------------------------------------------------------------

_HEAD = re.compile(r"head(?!top|end|_end)", re.I)
_HAND = re.compile(r"(hand|wrist)(?!.*(index|finger|thumb|end))", re.I)
_FOOT = re.compile(r"(foot|ankle)(?!.*(toe|end))", re.I)
_TOE = re.compile(r"(toe|ball)(?!.*end)", re.I)
_KEY_FIELDS = (
    "pelvis", "left_hand", "right_hand", "left_foot", "right_foot", "left_toe", "right_toe",
    "left_hip", "right_hip", "left_shoulder", "right_shoulder", "head", "left_elbow", "right_elbow",
)  # fmt: skip
_LAYER_FIELDS = ("lower", "trunk", "left_arm", "right_arm")


_TWIST = re.compile(r"twist|roll|\d{3}$", re.I)  # twist/roll bones, Blender segments (upper_arm.L.001)


def _side_of(skeleton: Skeleton, joints: Sequence[int]) -> str | None:
    """'left' / 'right' by the names in a subtree, None if they do not say."""
    votes = {"left": 0, "right": 0}
    prefix = _common_prefix(skeleton.names)
    for j in joints:
        key = _side_normalised(skeleton.names[j], prefix)
        for side in votes:
            if key.startswith(side):
                votes[side] += 1
    if votes["left"] == votes["right"]:
        return None
    return "left" if votes["left"] > votes["right"] else "right"


def _two_sides(skeleton: Skeleton, subtrees: list[list[int]], what: str) -> tuple[list[int], list[int]]:
    """Split two limb subtrees into (left, right): by names, else by rest-pose x (left is +X)."""
    if len(subtrees) != 2:
        raise PartitionError(f"expected 2 {what} subtrees, found {len(subtrees)}; pass overrides")
    a, b = subtrees
    sa, sb = _side_of(skeleton, a), _side_of(skeleton, b)
    if sa and sb and sa != sb:
        return (a, b) if sa == "left" else (b, a)
    rest = skeleton.rest_positions()
    xa, xb = rest[a, 0].mean(), rest[b, 0].mean()
    if abs(xa - xb) < 1e-9:
        raise PartitionError(f"cannot tell the left {what} from the right; pass overrides")
    return (a, b) if xa > xb else (b, a)


class _Names:
    """A rig's joint names as the partition reads them: canonical where they have a counterpart."""

    def __init__(self, skeleton: Skeleton):
        self.skeleton = skeleton
        self.prefix = _common_prefix(skeleton.names)
        try:
            mapping = canonical_name_map(skeleton)
        except PartitionError:
            mapping = {}
        self.canonical = {mapping.get(n, n): i for i, n in enumerate(skeleton.names)}

    def key(self, joint: int) -> str:
        return _side_normalised(self.skeleton.names[joint], self.prefix)

    def twist(self, joint: int) -> bool:
        return bool(_TWIST.search(self.key(joint)))

    def named(self, canonical: str, within: Sequence[int]) -> int | None:
        j = self.canonical.get(canonical)
        return j if j is not None and j in within else None

    def first_match(self, joints: Sequence[int], pattern: re.Pattern) -> int | None:
        for j in joints:
            if not self.twist(j) and pattern.search(self.key(j)):
                return int(j)
        return None


def _limb_chain(skeleton: Skeleton, subtree: list[int]) -> list[int]:
    """The subtree's main chain: from its base, always into the child with the largest subtree."""
    chain = [subtree[0]]
    while True:
        kids = skeleton.children(chain[-1])
        if not kids:
            return chain
        chain.append(max(kids, key=lambda k: len(skeleton.descendants(k))))


def _bone_above(names: _Names, joint: int, within: Sequence[int], steps: int) -> int:
    """The joint `steps` bones up the chain from joint, not counting twist/roll bones."""
    sk = names.skeleton
    j = joint
    for _ in range(steps):
        j = int(sk.parents[j])
        while j in within and names.twist(j) and sk.parents[j] >= 0:
            j = int(sk.parents[j])
    return j


def _hand_of(names: _Names, arm: list[int], side: str) -> int:
    """The hand: by name (canonical LeftHand, or a hand/wrist name that is no twist bone), else
    the first joint after the elbow where fingers branch (twist leaves not counted)."""
    sk = names.skeleton
    named = names.named(f"{side.capitalize()}Hand", arm)
    chain = _limb_chain(sk, arm)
    if named is None:
        named = names.first_match(chain, _HAND)
    if named is not None:
        return named
    for j in chain[2:]:
        if len([c for c in sk.children(j) if not names.twist(c)]) > 1:
            return j
    if len(chain) < 3:
        raise PartitionError(f"arm chain {[sk.names[j] for j in chain]} too short for a hand")
    return chain[min(3, len(chain) - 1)]


def _foot_and_toe(names: _Names, leg: list[int], side: str) -> tuple[int, int]:
    sk = names.skeleton
    chain = _limb_chain(sk, leg)
    s = side.capitalize()
    foot = names.named(f"{s}Foot", leg)
    if foot is None:
        foot = names.first_match(chain, _FOOT)
    if foot is None:
        # ...-knee-foot-toe(-end): the toe is the last joint with an end site or the leaf
        if len(chain) < 3:
            raise PartitionError(f"leg chain {[sk.names[j] for j in chain]} too short for a foot")
        foot = chain[-2]
    below = [j for j in sk.descendants(foot) if j != foot]
    toe = names.named(f"{s}ToeBase", below)
    if toe is None:
        toe = names.first_match(chain[chain.index(foot) + 1 :] if foot in chain else below, _TOE)
    if toe is None:
        toe = below[0] if below else foot
    return foot, toe


def _head_of(names: _Names, upper_root: int) -> int:
    """The head: by name, else the end of the chain that goes on where the arms branch off.

    At a joint with several children the arms are the pair of equal subtrees and equal bone
    lengths; the neck is the child left over. No rest-pose direction is assumed (exporters'
    rest poses need not stand upright)."""
    sk = names.skeleton
    named = names.named("Head", range(sk.num_joints))
    if named is None:
        named = names.first_match(range(sk.num_joints), _HEAD)
    if named is not None:
        return named
    j = upper_root
    while True:
        kids = sk.children(j)
        if not kids:
            return j
        if len(kids) == 1:
            j = kids[0]
            continue
        size = {k: len(sk.descendants(k)) for k in kids}
        length = {k: float(np.linalg.norm(sk.offsets[k])) for k in kids}
        paired = {
            k
            for k in kids
            for m in kids
            if k != m and size[k] == size[m] and abs(length[k] - length[m]) <= 1e-6 * max(length[k], 1e-9)
        }
        rest = [k for k in kids if k not in paired]
        if not rest:
            return j
        j = max(rest, key=lambda k: size[k])


def _structural_partition(skeleton: Skeleton) -> dict:
    sk = skeleton
    if sk.num_joints < 7:
        raise PartitionError(f"skeleton with {sk.num_joints} joints is too small to partition")
    names = _Names(sk)
    rest = sk.rest_positions()
    # the spine starts at the root's child with the most joints below it (arms and head hang there)
    upper_root = max(sk.children(0), key=lambda k: len(sk.descendants(k)), default=0)
    head = _head_of(names, upper_root)
    spine_chain = sk.chain(head)[1:]  # root excluded: it belongs to the lower body
    on_spine = set(spine_chain)
    trunk = set(spine_chain) | set(sk.descendants(head))
    # Arms: subtrees hanging off the spine chain (above its first joint), not on it.
    arm_roots = [c for j in spine_chain for c in sk.children(j) if c not in on_spine]
    arm_subtrees = [sk.descendants(c) for c in arm_roots]
    arm_subtrees = [s for s in arm_subtrees if len(s) >= 3]  # a 1-2 joint twig is no arm
    left_arm, right_arm = _two_sides(sk, arm_subtrees, "arm")
    # Twigs on the spine that are not arms (e.g. breast or prop joints) ride with the trunk.
    for c in arm_roots:
        if c not in left_arm and c not in right_arm:
            trunk |= set(sk.descendants(c))
    upper = trunk | set(left_arm) | set(right_arm)
    lower = [j for j in range(sk.num_joints) if j not in upper]
    # Legs: the root's subtrees outside the upper body that reach lowest (twigs of 1-2 joints,
    # e.g. Rigify's pelvis.L, are no legs).
    leg_subtrees = [sk.descendants(c) for c in sk.children(0) if c not in upper]
    if len(leg_subtrees) == 1:  # a pelvis joint between root and legs
        leg_subtrees = [sk.descendants(c) for c in sk.children(leg_subtrees[0][0])]
    leg_subtrees = [s for s in leg_subtrees if len(s) >= 3] or leg_subtrees
    leg_subtrees = sorted(leg_subtrees, key=lambda s: rest[s, 1].min())[:2]
    left_leg, right_leg = _two_sides(sk, leg_subtrees, "leg")
    lf, lt = _foot_and_toe(names, left_leg, "left")
    rf, rt = _foot_and_toe(names, right_leg, "right")
    lh, rh = _hand_of(names, left_arm, "left"), _hand_of(names, right_arm, "right")

    def limb_joint(canonical: str, limb: list[int], end: int, steps: int = 2) -> int:
        """The upper arm / thigh (forearm): by name, else two bones (one) above the hand / foot,
        twist and roll bones not counted."""
        named = names.named(canonical, limb)
        return named if named is not None else _bone_above(names, end, limb, steps)

    return {
        "lower": lower,
        "trunk": sorted(trunk),
        "left_arm": sorted(left_arm),
        "right_arm": sorted(right_arm),
        "pelvis": 0,
        "left_hand": lh,
        "right_hand": rh,
        "left_foot": lf,
        "right_foot": rf,
        "left_toe": lt,
        "right_toe": rt,
        "left_hip": limb_joint("LeftUpLeg", left_leg, lf),  # foot <- knee <- hip
        "right_hip": limb_joint("RightUpLeg", right_leg, rf),
        "left_shoulder": limb_joint("LeftArm", left_arm, lh),  # hand <- elbow <- shoulder
        "right_shoulder": limb_joint("RightArm", right_arm, rh),
        "head": head,
        "left_elbow": limb_joint("LeftForeArm", left_arm, lh, 1),
        "right_elbow": limb_joint("RightForeArm", right_arm, rh, 1),
    }


def partition_skeleton(skeleton: Skeleton, overrides: Mapping[str, str | Sequence[str]] | None = None) -> BodyPartition:
    """Layers and key joints of a rig.

    overrides: field name -> joint name (key joints: "left_hand", "left_foot", ...) or joint
    names (layers: "lower", "trunk", "left_arm", "right_arm"), replacing what structure and
    name patterns found. Layers must stay disjoint and cover every joint.
    """
    sk = skeleton
    found = _structural_partition(sk) if not _complete(overrides) else {}
    for key, value in (overrides or {}).items():
        if key not in _KEY_FIELDS and key not in _LAYER_FIELDS:
            raise PartitionError(f"unknown partition override {key!r}")
        try:
            if key in _LAYER_FIELDS:
                if isinstance(value, str):
                    raise PartitionError(f"override {key!r} must be a list of joint names")
                found[key] = [sk.index(n) for n in value]
            else:
                found[key] = sk.index(value) if isinstance(value, str) else int(value)
        except KeyError as err:
            raise PartitionError(f"override {key!r}: {err.args[0]}") from None
    layers = {k: np.array(sorted(set(found[k])), dtype=np.int64) for k in _LAYER_FIELDS}
    counts = np.zeros(sk.num_joints, dtype=int)
    for arr in layers.values():
        counts[arr] += 1
    if np.any(counts != 1):
        bad = [sk.names[j] for j in np.nonzero(counts != 1)[0]]
        raise PartitionError(f"layers must cover every joint exactly once; check {bad}")
    return BodyPartition(**layers, **{k: int(found.get(k, -1)) for k in _KEY_FIELDS})


def _complete(overrides: Mapping | None) -> bool:
    return bool(overrides) and all(k in overrides for k in (*_LAYER_FIELDS, *_KEY_FIELDS[:7]))


def partition_summary(skeleton: Skeleton, partition: BodyPartition) -> dict[str, list[str] | str]:
    """Joint names per layer and key joint, for printing and JSON."""
    out: dict[str, list[str] | str] = {k: [skeleton.names[j] for j in getattr(partition, k)] for k in _LAYER_FIELDS}
    for k in _KEY_FIELDS:
        j = getattr(partition, k)
        out[k] = skeleton.names[j] if j >= 0 else ""
    return out


def hip_joints(partition: BodyPartition, parents: np.ndarray) -> tuple[int, int]:
    """(left, right) thigh joints, whose positions are the hip joint centres.

    Uses the partition's hips when it names them, else the foot's grandparent (foot -> knee -> hip).
    """
    left = getattr(partition, "left_hip", -1)
    right = getattr(partition, "right_hip", -1)
    if left is None or left < 0:
        left = int(parents[parents[partition.left_foot]])
    if right is None or right < 0:
        right = int(parents[parents[partition.right_foot]])
    return int(left), int(right)
