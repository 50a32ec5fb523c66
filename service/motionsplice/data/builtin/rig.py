"""The built-in character: a CMU-topology 31-joint rig with our own proportions, and its fixed facts.

The rest pose is a T-pose (arms along +-X, facing +Z, left = +X). Limb bones are pure axis
vectors, so the local hinge axes are exact: the knee flexes about +X, the elbow about -Y on
the left (+Y on the right), the wrist toward the palm about -Z on the left (+Z on the right),
the forearm's pronation is a twist about the forearm's X axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from motionsplice.core.skeleton import Skeleton

FPS = 60.0
HANDS = ("left", "right")
SIDE = {"left": 1.0, "right": -1.0}  # +X is the character's left

# Canonical CMU MotionBuilder joint names in the order of the CMU files.
JOINT_NAMES = (
    "Hips",
    "LHipJoint",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToeBase",
    "RHipJoint",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToeBase",
    "LowerBack",
    "Spine",
    "Spine1",
    "Neck",
    "Neck1",
    "Head",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "LeftFingerBase",
    "LeftHandIndex1",
    "LThumb",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "RightFingerBase",
    "RightHandIndex1",
    "RThumb",
)
PARENT_NAMES = {
    "LHipJoint": "Hips",
    "LeftUpLeg": "LHipJoint",
    "LeftLeg": "LeftUpLeg",
    "LeftFoot": "LeftLeg",
    "LeftToeBase": "LeftFoot",
    "RHipJoint": "Hips",
    "RightUpLeg": "RHipJoint",
    "RightLeg": "RightUpLeg",
    "RightFoot": "RightLeg",
    "RightToeBase": "RightFoot",
    "LowerBack": "Hips",
    "Spine": "LowerBack",
    "Spine1": "Spine",
    "Neck": "Spine1",
    "Neck1": "Neck",
    "Head": "Neck1",
    "LeftShoulder": "Spine1",
    "LeftArm": "LeftShoulder",
    "LeftForeArm": "LeftArm",
    "LeftHand": "LeftForeArm",
    "LeftFingerBase": "LeftHand",
    "LeftHandIndex1": "LeftFingerBase",
    "LThumb": "LeftHand",
    "RightShoulder": "Spine1",
    "RightArm": "RightShoulder",
    "RightForeArm": "RightArm",
    "RightHand": "RightForeArm",
    "RightFingerBase": "RightHand",
    "RightHandIndex1": "RightFingerBase",
    "RThumb": "RightHand",
}

# Our own proportions for a 1.75 m adult (segment ratios after Drillis & Contini), metres.
# Left-side offsets; the right side mirrors X.
_LEFT_OFFSETS = {
    "LHipJoint": (0.0, 0.0, 0.0),
    "LeftUpLeg": (0.09, -0.06, 0.01),  # hip joint centre
    "LeftLeg": (0.0, -0.43, 0.0),  # thigh
    "LeftFoot": (0.0, -0.42, 0.0),  # shank; ankle 8 cm above the ground
    "LeftToeBase": (0.0, -0.06, 0.13),  # ankle -> ball of the foot
    "LowerBack": (0.0, 0.0, 0.0),
    "Spine": (0.0, 0.13, -0.01),
    "Spine1": (0.0, 0.15, 0.0),
    "Neck": (0.0, 0.16, -0.01),
    "Neck1": (0.0, 0.06, 0.01),
    "Head": (0.0, 0.07, 0.01),
    "LeftShoulder": (0.02, 0.13, 0.0),  # sterno-clavicular joint
    "LeftArm": (0.165, 0.035, -0.01),  # gleno-humeral joint
    "LeftForeArm": (0.30, 0.0, 0.0),  # upper arm
    "LeftHand": (0.26, 0.0, 0.0),  # forearm
    "LeftFingerBase": (0.085, 0.0, 0.0),  # wrist -> knuckles
    "LeftHandIndex1": (0.035, 0.0, 0.0),
    "LThumb": (0.025, 0.0, 0.025),
}
_LEFT_END_SITES = {
    "LeftToeBase": (0.0, -0.02, 0.06),  # toe tip on the ground (y = 0)
    "Head": (0.0, 0.19, 0.01),  # top of the head at 1.75 m
    "LeftHandIndex1": (0.04, 0.0, 0.0),
    "LThumb": (0.025, 0.0, 0.025),
}
HEEL_BACK_M = 0.045  # the heel's ground contact lies this far behind the ankle (unscaled)


def _mirror_name(name: str) -> str:
    for a, b in (("Left", "Right"), ("LHip", "RHip"), ("LThumb", "RThumb")):
        if name.startswith(a):
            return b + name[len(a) :]
    return name


def side_name(hand: str, left_name: str) -> str:
    """The joint name of `hand`'s side for a left-side name ("LeftArm" -> "RightArm")."""
    return left_name if hand == "left" else _mirror_name(left_name)


def mirror_x(hand: str, v) -> np.ndarray:
    """A left-side vector (or array of them) mirrored to `hand`'s side."""
    return np.asarray(v, dtype=float) * np.array([SIDE[hand], 1.0, 1.0])


def build_skeleton(height_m: float = 1.75) -> Skeleton:
    """The CMU-topology 31-joint rig with our proportions, scaled to `height_m` standing height."""
    offsets, ends = {}, {}
    for name, off in _LEFT_OFFSETS.items():
        offsets[name] = off
        mirrored = _mirror_name(name)
        if mirrored != name:
            offsets[mirrored] = (-off[0], off[1], off[2])
    for name, off in _LEFT_END_SITES.items():
        ends[name] = off
        mirrored = _mirror_name(name)
        if mirrored != name:
            ends[mirrored] = (-off[0], off[1], off[2])
    index = {n: i for i, n in enumerate(JOINT_NAMES)}
    parents = [-1] + [index[PARENT_NAMES[n]] for n in JOINT_NAMES[1:]]
    off = np.array([(0.0, 0.0, 0.0)] + [offsets[n] for n in JOINT_NAMES[1:]])
    end_sites = {index[n]: np.array(v) for n, v in ends.items()}
    sk = Skeleton(JOINT_NAMES, np.array(parents), off, end_sites)
    return sk.scaled(height_m / sk.height())


@dataclass(frozen=True, eq=False)
class Rig:
    """The skeleton and the lengths and rest facts every generator module needs."""

    skeleton: Skeleton
    idx: dict
    thigh: float
    shank: float
    upper_arm: float
    forearm: float
    stand_root: np.ndarray  # (3,) root position of the standing pose (knees a little soft)
    ankle_height: float  # ankle above the ground with the foot flat
    toe_from_ankle: np.ndarray  # (3,) ball of the foot (ToeBase joint) from the ankle, foot frame
    heel_from_ankle: np.ndarray  # (3,) heel contact point from the ankle, foot frame
    toe_tip: np.ndarray  # (3,) toe tip (the ToeBase end site) from the ball, toe frame
    chest_rest: np.ndarray  # (3,) Spine1 in the standing pose (trunk at rest)
    palm: np.ndarray  # (3,) left palm in the wrist frame: halfway from the wrist to the knuckles

    def j(self, name: str) -> int:
        return self.idx[name]

    def side_j(self, hand: str, left_name: str) -> int:
        return self.idx[side_name(hand, left_name)]

    @property
    def arm_length(self) -> float:
        return self.upper_arm + self.forearm

    @property
    def leg_length(self) -> float:
        return self.thigh + self.shank

    def palm_offset(self, hand: str) -> np.ndarray:
        """The palm point in `hand`'s wrist frame (the splicer's default effector)."""
        return mirror_x(hand, self.palm)

    def rest_shoulder_chest(self, hand: str) -> np.ndarray:
        """The shoulder (upper-arm) joint in the chest (Spine1) frame, clavicle at rest."""
        sk = self.skeleton
        return sk.offsets[self.side_j(hand, "LeftShoulder")] + sk.offsets[self.side_j(hand, "LeftArm")]

    def rest_shoulder_world(self, hand: str) -> np.ndarray:
        return self.chest_rest + self.rest_shoulder_chest(hand)

    def shoulder_joints(self) -> list[int]:
        return [self.side_j(h, "LeftArm") for h in HANDS]

    def arm_joints(self, hand: str) -> list[int]:
        """The clavicle and every joint below it (upper arm, forearm, hand, fingers)."""
        clavicle = self.side_j(hand, "LeftShoulder")
        return [clavicle, *self.skeleton.descendants(clavicle)]

    def lower_body(self) -> list[int]:
        """The hip, knee, ankle and toe joints of both legs (below the root)."""
        return [
            j
            for h in HANDS
            for j in (self.side_j(h, "LHipJoint"), *self.skeleton.descendants(self.side_j(h, "LHipJoint")))
        ]


def make_rig() -> Rig:
    sk = build_skeleton(1.75)
    idx = {n: i for i, n in enumerate(sk.names)}
    rest = sk.rest_positions()
    lowest = min(rest[:, 1].min(), min(p[1] for p in sk.rest_end_positions().values()))
    root_h = -lowest  # rest root height with the toes on the ground
    scale = float(np.linalg.norm(sk.offsets[idx["LeftLeg"]]) / 0.43)
    ankle_height = float(root_h + rest[idx["LeftFoot"], 1])
    stand_root = np.array([0.0, root_h - 0.008, 0.0])
    return Rig(
        skeleton=sk,
        idx=idx,
        thigh=float(np.linalg.norm(sk.offsets[idx["LeftLeg"]])),
        shank=float(np.linalg.norm(sk.offsets[idx["LeftFoot"]])),
        upper_arm=float(np.linalg.norm(sk.offsets[idx["LeftForeArm"]])),
        forearm=float(np.linalg.norm(sk.offsets[idx["LeftHand"]])),
        stand_root=stand_root,
        ankle_height=ankle_height,
        toe_from_ankle=sk.offsets[idx["LeftToeBase"]].copy(),
        heel_from_ankle=np.array([0.0, -ankle_height, -HEEL_BACK_M * scale]),
        toe_tip=sk.end_sites[idx["LeftToeBase"]].copy(),
        chest_rest=stand_root + rest[idx["Spine1"]],
        palm=0.5 * sk.offsets[idx["LeftFingerBase"]],
    )


@lru_cache(maxsize=1)
def rig() -> Rig:
    """The one rig (immutable; shared by the build and `action_targets`)."""
    return make_rig()
