"""Write the clips examples/studio/studio.toml names, as a studio's capture would come.

python examples/studio/make_clips.py [OUT_DIR]   (default: examples/studio/clips)

No capture ships with the project, so the motion is the built-in generator's: a walk and eight
right-hand reaches, one reach per take (reach/reach_00.bvh ...). The files are written the way
game rigs export: Unity-style joint names (UpperArm_L, LowerArm_L, Hand_L, UpperLeg_L), a
static joint_Root above the hips, 6 channels on every joint, centimetres, and the reach takes
at 30 fps (the walk at 60). The manifest then loads them like any studio's own files.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from motionsplice.core.bvh import save_bvh
from motionsplice.core.clip import Clip
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.builtin import build_builtin_database

UNITY_NAMES = {
    "LeftUpLeg": "UpperLeg_L", "LeftLeg": "LowerLeg_L", "LeftFoot": "Foot_L", "LeftToeBase": "Toes_L",
    "RightUpLeg": "UpperLeg_R", "RightLeg": "LowerLeg_R", "RightFoot": "Foot_R", "RightToeBase": "Toes_R",
    "Spine": "Chest", "Spine1": "UpperChest", "LeftShoulder": "Shoulder_L", "LeftArm": "UpperArm_L",
    "LeftForeArm": "LowerArm_L", "LeftHand": "Hand_L", "RightShoulder": "Shoulder_R", "RightArm": "UpperArm_R",
    "RightForeArm": "LowerArm_R", "RightHand": "Hand_R",
}  # fmt: skip
SIX = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def as_exported(clip: Clip) -> Clip:
    """The clip with a static joint_Root above the hips and position channels on every joint."""
    sk = clip.skeleton
    names = ("joint_Root", *(UNITY_NAMES.get(n, n) for n in sk.names))
    parents = np.concatenate([[-1], sk.parents + 1])  # the hips' parent -1 becomes joint_Root (0)
    offsets = np.concatenate([np.zeros((1, 3)), sk.offsets])
    ends = {j + 1: v for j, v in sk.end_sites.items()}
    skeleton = Skeleton(names, parents, offsets, ends, (SIX,) * len(names))
    frames = clip.num_frames
    rot = np.concatenate([np.tile([0.0, 0.0, 0.0, 1.0], (frames, 1, 1)), clip.local_rot], axis=1)
    translation = np.broadcast_to(offsets, (frames, *offsets.shape)).copy()
    translation[:, 1] = clip.root_pos  # the hips move under the static root
    return Clip(skeleton, np.zeros((frames, 3)), rot, clip.fps, translation)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else Path(__file__).resolve().parent / "clips"
    db = build_builtin_database()
    (out / "reach").mkdir(parents=True, exist_ok=True)
    walk = db.locomotion["walk"].clip.loop_to(6.0, db.partition)
    save_bvh(as_exported(walk), out / "walk.bvh", scale=0.01, precision=5)
    reaches = db.actions["right"]["reach"].examples
    for k, i in enumerate(np.linspace(0, len(reaches) - 1, 8).round().astype(int)):
        take = as_exported(reaches[i].clip.resample(30.0))
        save_bvh(take, out / "reach" / f"reach_{k:02d}.bvh", scale=0.01, precision=5)
    print(f"wrote {out / 'walk.bvh'} and 8 reach takes in {out / 'reach'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
