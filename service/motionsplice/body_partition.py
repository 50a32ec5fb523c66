"""Body partition (paper Fig. 2): lower body, trunk (shared by both upper layers), left and right arm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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

    def arm(self, hand: str) -> np.ndarray:
        return self.left_arm if hand == "left" else self.right_arm

    def hand(self, hand: str) -> int:
        return self.left_hand if hand == "left" else self.right_hand

    def layer_of(self, joint: int) -> str:
        for name in ("lower", "trunk", "left_arm", "right_arm"):
            if joint in getattr(self, name):
                return name
        raise KeyError(joint)
