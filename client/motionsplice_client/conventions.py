"""Conversions at the edge: the service's frame to Unity's and Unreal's.

Service: right-handed, Y up, metres; the character faces +Z and its left is +X.
Unity:   left-handed, Y up, metres; forward +Z, right +X, up +Y.
Unreal:  left-handed, Z up, centimetres; forward +X, right +Y, up +Z.

Both target frames are reflections of ours. A point maps as p' = A p (times 100 for
Unreal); a rotation matrix R maps as R' = A R A^T. For a reflection (det A = -1) the
quaternion of R' has the same angle and axis det(A)·A·axis = -A·axis, so its vector part
is -A·(x, y, z) and w is kept:

  Unity  A = diag(-1, 1, 1)                  p' = (-x, y, z)         q' = (x, -y, -z, w)
  Unreal A = [[0,0,1], [-1,0,0], [0,1,0]]    p' = 100 (z, -x, y)     q' = (-z, x, -y, w)

Check (tests/test_client_conventions.py): a +90° yaw about +Y in the service turns the
forward (+Z) to the character's left (+X); the converted quaternion, applied with the
engine's own formula, turns the engine's forward to the engine's left (Unity -X, Unreal -Y).
The same matrix applies to joint offsets and local rotations, so forward kinematics commutes
with the conversion (local rotations convert one by one).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .frames import Frame
from .models import Joint, Skeleton

UNITY_AXES = np.diag([-1.0, 1.0, 1.0])
UNREAL_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
UNREAL_CM_PER_M = 100.0


def _convert_quats(q: np.ndarray, axes: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    det = float(np.linalg.det(axes))
    vec = det * (q[..., :3] @ axes.T)  # det(A) · A · v for each row
    return np.concatenate([vec, q[..., 3:4]], axis=-1)


def positions_to_unity(p: np.ndarray) -> np.ndarray:
    """Points or offsets (...,3), metres, service frame -> Unity (metres)."""
    return np.asarray(p, dtype=float) @ UNITY_AXES.T


def quats_to_unity(q: np.ndarray) -> np.ndarray:
    """Quaternions (...,4) x,y,z,w -> Unity's x,y,z,w (i.e. (x, -y, -z, w))."""
    return _convert_quats(q, UNITY_AXES)


def positions_to_unreal(p: np.ndarray) -> np.ndarray:
    """Points or offsets (...,3), metres, service frame -> Unreal (centimetres)."""
    return UNREAL_CM_PER_M * (np.asarray(p, dtype=float) @ UNREAL_AXES.T)


def quats_to_unreal(q: np.ndarray) -> np.ndarray:
    """Quaternions (...,4) x,y,z,w -> Unreal FQuat(X, Y, Z, W) (i.e. (-z, x, -y, w))."""
    return _convert_quats(q, UNREAL_AXES)


def frame_to_unity(frame: Frame) -> Frame:
    return replace(
        frame,
        root_pos=positions_to_unity(frame.root_pos),
        local_rot=quats_to_unity(frame.local_rot),
        positions=None if frame.positions is None else positions_to_unity(frame.positions),
    )


def frame_to_unreal(frame: Frame) -> Frame:
    return replace(
        frame,
        root_pos=positions_to_unreal(frame.root_pos),
        local_rot=quats_to_unreal(frame.local_rot),
        positions=None if frame.positions is None else positions_to_unreal(frame.positions),
    )


def _convert_skeleton(skeleton: Skeleton, to_pos) -> Skeleton:
    joints = [Joint(j.name, j.parent, tuple(float(v) for v in to_pos(j.offset)), j.layer) for j in skeleton.joints]
    rest = None if skeleton.rest_pose is None else to_pos(np.asarray(skeleton.rest_pose)).tolist()
    return replace(skeleton, joints=joints, rest_pose=rest)


def skeleton_to_unity(skeleton: Skeleton) -> Skeleton:
    """Joint offsets (and rest pose) in Unity's axes; pair with frame_to_unity."""
    return _convert_skeleton(skeleton, positions_to_unity)


def skeleton_to_unreal(skeleton: Skeleton) -> Skeleton:
    """Joint offsets (and rest pose) in Unreal's axes and centimetres; pair with frame_to_unreal."""
    return _convert_skeleton(skeleton, positions_to_unreal)
