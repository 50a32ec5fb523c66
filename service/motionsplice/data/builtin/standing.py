"""Standing poses from a per-pose program: pelvis, trunk, head and where each palm goes.

Every standing clip of the database (idle, actions, two-handed samples) is a `Program`: P rows,
one per frame of every clip, posed in one vectorised call (`pose`). The feet stay planted on
the standing footprints; the legs follow the pelvis by IK.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from motionsplice.core import quat
from motionsplice.data.builtin.body import (
    NEUTRAL_HAND_FLEX_RAD,
    RELAXED_CURL_RAD,
    chain_world,
    clavicle_local,
    elbow_hint,
    hand_local,
    identity_pose,
    neutral_palm_chest,
    set_arm,
    set_legs,
    set_trunk,
    standing_feet,
)
from motionsplice.data.builtin.rig import HANDS, Rig


@dataclass
class Program:
    """What a batch of standing poses does, row by row (P rows; hands on axis 1)."""

    root_pos: np.ndarray  # (P, 3) pelvis position
    root_yaw: np.ndarray  # (P,) pelvis yaw, radians (punches turn the pelvis)
    root_tilt: np.ndarray  # (P, 3) extra pelvis rotation vector (weight shifts list the pelvis)
    trunk: np.ndarray  # (P, 3) trunk rotation vector, pelvis frame
    neck: np.ndarray  # (P, 3) Neck rotation vector
    head: np.ndarray  # (P, 3) Neck1 and Head rotation vector, each
    palm_chest: np.ndarray  # (P, 2, 3) palm target in the chest (Spine1) frame
    palm_world: np.ndarray  # (P, 2, 3) palm target in world coordinates
    palm_head: np.ndarray  # (P, 2, 3) palm target in the head frame (a bottle at the mouth)
    anchor: np.ndarray  # (P, 2, 3) weights of the three targets (chest, world, head), summing to 1
    clav_dir: np.ndarray  # (P, 2, 3) the direction the clavicle follows, chest frame
    clav_extra: np.ndarray  # (P, 2, 2) extra clavicle elevation and protraction, radians
    wrist: np.ndarray  # (P, 2, 3) supination, flexion, radial deviation, radians
    curl: np.ndarray  # (P, 2) finger curl, radians

    @property
    def poses(self) -> int:
        return self.root_pos.shape[0]

    @staticmethod
    def concat(parts: list[Program]) -> Program:
        return Program(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(Program)))


def neutral_program(rig: Rig, poses: int) -> Program:
    """The quiet standing pose, repeated: both hands hang, palms toward the thighs."""
    palm = np.stack([neutral_palm_chest(rig, h) for h in HANDS])
    clav_dir = palm - np.stack([rig.rest_shoulder_chest(h) for h in HANDS])
    wrist = np.array([0.0, NEUTRAL_HAND_FLEX_RAD, 0.0])
    zeros3 = np.zeros((poses, 3))
    return Program(
        root_pos=np.broadcast_to(rig.stand_root, (poses, 3)).copy(),
        root_yaw=np.zeros(poses),
        root_tilt=zeros3.copy(),
        trunk=zeros3.copy(),
        neck=zeros3.copy(),
        head=zeros3.copy(),
        palm_chest=np.broadcast_to(palm, (poses, 2, 3)).copy(),
        palm_world=np.zeros((poses, 2, 3)),
        palm_head=np.zeros((poses, 2, 3)),
        anchor=np.broadcast_to([1.0, 0.0, 0.0], (poses, 2, 3)).copy(),
        clav_dir=np.broadcast_to(clav_dir, (poses, 2, 3)).copy(),
        clav_extra=np.zeros((poses, 2, 2)),
        wrist=np.broadcast_to(wrist, (poses, 2, 3)).copy(),
        curl=np.full((poses, 2), RELAXED_CURL_RAD),
    )


def _unique_rows(*arrays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first index of each distinct row, inverse) over the poses of the given (P, ...) arrays.

    Standing clips repeat poses (the rest before and after an action, the idle arm of a
    two-handed sample), and the IK of a repeated pose need not be solved twice.
    """
    key = np.concatenate([a.reshape(a.shape[0], -1) for a in arrays], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def pose(rig: Rig, prog: Program) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whole-body poses of a program: (root_pos (P, 3), local_rot (P, J, 4), palms (P, 2, 3) reached).

    Legs and arms are solved once per distinct pose (the arms in the chest frame, where their
    local rotations live) and scattered back.
    """
    sk = rig.skeleton
    poses = prog.poses
    local_rot = identity_pose(rig, poses)
    root_rot = quat.mul(quat.from_yaw(prog.root_yaw), quat.from_rotvec(prog.root_tilt))
    local_rot[:, 0] = root_rot
    first, inverse = _unique_rows(prog.root_pos, root_rot)
    legs = identity_pose(rig, first.size)
    ankles, feet = standing_feet(rig, first.size)
    set_legs(rig, legs, prog.root_pos[first], root_rot[first], ankles, feet, np.zeros((first.size, 2)))
    leg_joints = [j for j in range(1, sk.num_joints) if j in set(rig.lower_body())]
    local_rot[:, leg_joints] = legs[inverse][:, leg_joints]
    set_trunk(rig, local_rot, prog.trunk, prog.neck, prog.head, prog.head)
    chest_pos, chest_rot = chain_world(rig, prog.root_pos, root_rot, local_rot, sk.index("Spine1"))
    uses_head = np.any(prog.anchor[..., 2] > 0)
    if uses_head:
        head_pos, head_rot = chain_world(rig, prog.root_pos, root_rot, local_rot, sk.index("Head"))
    palms = np.empty((poses, 2, 3))
    for k, hand in enumerate(HANDS):
        w = prog.anchor[:, k, :, None]
        target = w[:, 1] * quat.rotate(quat.conj(chest_rot), prog.palm_world[:, k] - chest_pos)
        target = target + w[:, 0] * prog.palm_chest[:, k]
        if uses_head:
            head_point = head_pos + quat.rotate(head_rot, prog.palm_head[:, k])
            target = target + w[:, 2] * quat.rotate(quat.conj(chest_rot), head_point - chest_pos)
        # the arm in the chest frame, once per distinct pose
        first, inverse = _unique_rows(
            target, prog.clav_dir[:, k], prog.clav_extra[:, k], prog.wrist[:, k], prog.curl[:, k]
        )
        arm = identity_pose(rig, first.size)
        tc = target[first]
        clav = clavicle_local(hand, prog.clav_dir[first, k], prog.clav_extra[first, k, 0], prog.clav_extra[first, k, 1])
        wrist = hand_local(hand, *prog.wrist[first, k].T)
        pole = elbow_hint(hand, tc - rig.rest_shoulder_chest(hand))
        origin = np.zeros((first.size, 3))
        frame = np.broadcast_to(quat.IDENTITY, (first.size, 4))
        palm = set_arm(rig, hand, arm, origin, frame, tc, clav, wrist, prog.curl[first, k], pole)
        joints = rig.arm_joints(hand)
        local_rot[:, joints] = arm[inverse][:, joints]
        palms[:, k] = chest_pos + quat.rotate(chest_rot, palm[inverse])
    return prog.root_pos, local_rot, palms


def neutral_pose(rig: Rig) -> np.ndarray:
    """(J, 4) local rotations of the quiet standing pose."""
    return pose(rig, neutral_program(rig, 1))[1][0]
