"""Rigs of the common naming styles, written by tests as BVH with generated motion.

Each style is a hierarchy written out here, joint by joint, as a studio's exporter would
write it: its own names, its own spine and finger counts, twist/roll bones, a static node
above the hips, position channels on every joint, centimetres, a rest pose that need not
stand upright. The motion is the built-in generator's (a walk, standing reaches), carried
onto each hierarchy by world rotations: a joint that follows a built-in joint turns as that
joint turns in the world; a joint of the style's own (twist, finger, static root) stays at
rest. Joints the built-in rig has and a style does not (CMU's LHipJoint, LowerBack, Neck1)
fold into their neighbours, so the style moves as a person with that skeleton would.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from motionsplice.core import quat
from motionsplice.core.body_partition import CANONICAL_NAMES
from motionsplice.core.bvh import CMU_UNIT_M, save_bvh
from motionsplice.core.clip import Clip
from motionsplice.core.skeleton import Skeleton


@dataclass(frozen=True)
class Joint:
    """One row of a hierarchy.

    follows: the built-in (CMU-named) joint whose world rotation and rest position this joint
             takes; None for a joint of the style's own, which stays at rest.
    along:   own joints only: placed this fraction of the way from the parent to the joint
             `toward` (a twist bone inside a limb); else at `offset` from the parent.
    """

    name: str
    parent: str | None
    follows: str | None = None
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    toward: str | None = None
    along: float = 0.0


def J(name: str, parent: str | None, follows: str) -> Joint:
    return Joint(name, parent, follows)


def own(name: str, parent: str, offset=(0.0, 0.0, 0.0), toward: str | None = None, along: float = 0.0) -> Joint:
    return Joint(name, parent, None, tuple(offset), toward, along)


@dataclass(frozen=True)
class Style:
    name: str
    joints: tuple[Joint, ...]
    positions_everywhere: bool = False  # 6 channels on every joint
    unit_m: float = 0.01  # metres per file unit the file is written in
    rest_turn: tuple[float, float, float, float] | None = None  # (axis xyz, deg): a rest pose not upright
    rotation_order: tuple[str, str, str] = ("Zrotation", "Xrotation", "Yrotation")


def _side(template: str, side: str) -> str:
    return (
        template.replace("{Side}", "Left" if side == "l" else "Right").replace("{s}", side).replace("{S}", side.upper())
    )


def _arm_rows(side: str, parent: str, names: dict[str, str], fingers: int, twist: str | None) -> list[Joint]:
    """Clavicle to fingertips of one side. twist: None, "leaf" (a twist leaf beside each bone,
    Unreal), "chain" (a roll bone inside each bone, HumanIK/Rigify DEF)."""
    s = "Left" if side == "l" else "Right"
    n = {k: _side(v, side) for k, v in names.items()}
    rows = [J(n["clavicle"], parent, f"{s}Shoulder"), J(n["upperarm"], n["clavicle"], f"{s}Arm")]
    if twist == "chain":
        rows += [
            own(n["upperarm_twist"], n["upperarm"], toward=f"{s}ForeArm", along=0.5),
            J(n["forearm"], n["upperarm_twist"], f"{s}ForeArm"),
            own(n["forearm_twist"], n["forearm"], toward=f"{s}Hand", along=0.5),
            J(n["hand"], n["forearm_twist"], f"{s}Hand"),
        ]
    else:
        rows += [J(n["forearm"], n["upperarm"], f"{s}ForeArm"), J(n["hand"], n["forearm"], f"{s}Hand")]
        if twist == "leaf":
            rows += [
                own(n["upperarm_twist"], n["upperarm"], toward=f"{s}ForeArm", along=0.3),
                own(n["forearm_twist"], n["forearm"], toward=f"{s}Hand", along=0.7),
            ]
    x = 1.0 if side == "l" else -1.0
    for k, finger in enumerate(("thumb", "index", "middle", "ring", "pinky")[:fingers]):
        spread = 0.02 * (k - 1.5)
        prev = n["hand"]
        base = (0.03 * x, -0.005, 0.03) if finger == "thumb" else (0.08 * x, 0.0, spread)
        for seg in range(1, 4):
            name = _side(names["finger"], side).replace("{f}", finger).replace("{F}", finger.capitalize())
            name = name.replace("{n}", str(seg))
            rows.append(own(name, prev, base if seg == 1 else (0.025 * x, 0.0, 0.0)))
            prev = name
    return rows


def _leg_rows(side: str, parent: str, names: dict[str, str], twist: bool) -> list[Joint]:
    s = "Left" if side == "l" else "Right"
    n = {k: _side(v, side) for k, v in names.items()}
    rows = [
        J(n["thigh"], parent, f"{s}UpLeg"),
        J(n["calf"], n["thigh"], f"{s}Leg"),
        J(n["foot"], n["calf"], f"{s}Foot"),
        J(n["toe"], n["foot"], f"{s}ToeBase"),
    ]
    if twist:
        rows.append(own(n["thigh_twist"], n["thigh"], toward=f"{s}Leg", along=0.4))
    return rows


def _spine_rows(names: list[str], parent: str, head: str, head_follows: str = "Head") -> list[Joint]:
    """Spine joints spread between LowerBack and Neck, then neck and head."""
    follows = {1: ["Spine1"], 2: ["Spine", "Spine1"], 3: ["LowerBack", "Spine", "Spine1"]}[len(names) - 1]
    rows, prev = [], parent
    for name, src in zip(names, [*follows, "Neck"], strict=True):
        rows.append(J(name, prev, src))
        prev = name
    rows.append(J(head, prev, head_follows))
    return rows


def _humanoid(
    root: str | None,
    hips: str,
    spine: list[str],
    head: str,
    arm: dict[str, str],
    leg: dict[str, str],
    fingers: int,
    arm_twist: str | None,
    leg_twist: bool = False,
) -> tuple[Joint, ...]:
    rows: list[Joint] = []
    if root is not None:
        rows.append(own(root, None))
    rows.append(J(hips, root, "Hips"))
    for side in "lr":
        rows += _leg_rows(side, hips, leg, leg_twist)
    rows += _spine_rows(spine, hips, head)
    chest = spine[-2]
    for side in "lr":
        rows += _arm_rows(side, chest, arm, fingers, arm_twist)
    return tuple(rows)


CMU_3DSMAX_STYLE = (
    "Hips",
    "LHipJoint",
    "LeftHip",
    "LeftKnee",
    "LeftAnkle",
    "LeftToe",
    "RHipJoint",
    "RightHip",
    "RightKnee",
    "RightAnkle",
    "RightToe",
    "lowerback",
    "Chest",
    "Chest2",
    "lowerneck",
    "Neck",
    "Head",
    "LeftCollar",
    "LeftShoulder",
    "LeftElbow",
    "LeftWrist",
    "lhand",
    "LFingers",
    "LThumb",
    "RightCollar",
    "RightShoulder",
    "RightElbow",
    "RightWrist",
    "rhand",
    "RFingers",
    "RThumb",
)  # fmt: skip (as in CMU 131_01.bvh)
UNITY_ARM = {"clavicle": "Shoulder_{S}", "upperarm": "UpperArm_{S}", "forearm": "LowerArm_{S}", "hand": "Hand_{S}",
             "upperarm_twist": "UpperArmTwist_{S}", "forearm_twist": "LowerArmTwist_{S}",
             "finger": "{f}_{n}_{S}"}  # fmt: skip
UNITY_LEG = {"thigh": "UpperLeg_{S}", "calf": "LowerLeg_{S}", "foot": "Foot_{S}", "toe": "Toes_{S}"}
MIXAMO_ARM = {"clavicle": "mixamorig:{Side}Shoulder", "upperarm": "mixamorig:{Side}Arm",
              "forearm": "mixamorig:{Side}ForeArm", "hand": "mixamorig:{Side}Hand",
              "finger": "mixamorig:{Side}Hand{F}{n}"}  # fmt: skip
MIXAMO_LEG = {"thigh": "mixamorig:{Side}UpLeg", "calf": "mixamorig:{Side}Leg", "foot": "mixamorig:{Side}Foot",
              "toe": "mixamorig:{Side}ToeBase"}  # fmt: skip
UNREAL_ARM = {"clavicle": "clavicle_{s}", "upperarm": "upperarm_{s}", "forearm": "lowerarm_{s}", "hand": "hand_{s}",
              "upperarm_twist": "upperarm_twist_01_{s}", "forearm_twist": "lowerarm_twist_01_{s}",
              "finger": "{f}_0{n}_{s}"}  # fmt: skip
UNREAL_LEG = {"thigh": "thigh_{s}", "calf": "calf_{s}", "foot": "foot_{s}", "toe": "ball_{s}",
              "thigh_twist": "thigh_twist_01_{s}"}  # fmt: skip
RIGIFY_ARM = {"clavicle": "shoulder.{S}", "upperarm": "upper_arm.{S}", "forearm": "forearm.{S}", "hand": "hand.{S}",
              "upperarm_twist": "upper_arm.{S}.001", "forearm_twist": "forearm.{S}.001",
              "finger": "f_{f}.0{n}.{S}"}  # fmt: skip
RIGIFY_LEG = {"thigh": "thigh.{S}", "calf": "shin.{S}", "foot": "foot.{S}", "toe": "toe.{S}"}
HUMANIK_ARM = {"clavicle": "{Side}Shoulder", "upperarm": "{Side}Arm", "forearm": "{Side}ForeArm",
               "hand": "{Side}Hand", "upperarm_twist": "{Side}ArmRoll", "forearm_twist": "{Side}ForeArmRoll",
               "finger": "{Side}Hand{F}{n}"}  # fmt: skip
HUMANIK_LEG = {"thigh": "{Side}UpLeg", "calf": "{Side}Leg", "foot": "{Side}Foot", "toe": "{Side}ToeBase"}


# The rig: a static joint_Root above Hips, 6 channels everywhere, cm, bones of the rest
# pose along local Z (the rest pose lies on its back), no fingers; X is the turn, so not the
# middle Euler angle.
UNITY = Style("unity", _humanoid("joint_Root", "Hips", ["Spine", "Chest", "UpperChest", "Neck"], "Head",
                                 UNITY_ARM, UNITY_LEG, fingers=0, arm_twist=None),
              positions_everywhere=True, rest_turn=(1.0, 0.0, 0.0, 90.0),
              rotation_order=("Zrotation", "Yrotation", "Xrotation"))  # fmt: skip
MIXAMO = Style("mixamo", _humanoid(None, "mixamorig:Hips", ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2",
                                                            "mixamorig:Neck"], "mixamorig:Head",
                                   MIXAMO_ARM, MIXAMO_LEG, fingers=5, arm_twist=None))  # fmt: skip
# Unreal mannequin: a static root, twist leaves beside the upper arm, forearm and thigh; 5 fingers.
UNREAL = Style("unreal", _humanoid("root", "pelvis", ["spine_01", "spine_02", "spine_03", "neck_01"], "head",
                                   UNREAL_ARM, UNREAL_LEG, fingers=5, arm_twist="leaf", leg_twist=True))  # fmt: skip
# Rigify deform bones: every arm bone in two segments (upper_arm.L, upper_arm.L.001), the head is
# spine.006 (no joint says "head"), metres.
RIGIFY = Style("rigify", _humanoid(None, "spine", ["spine.001", "spine.002", "spine.003", "spine.004"], "spine.006",
                                   RIGIFY_ARM, RIGIFY_LEG, fingers=5, arm_twist="chain"), unit_m=1.0)  # fmt: skip
# Maya HumanIK: a static Reference above Hips, roll bones inside the arms, 6 channels everywhere.
HUMANIK = Style("humanik", _humanoid("Reference", "Hips", ["Spine", "Spine1", "Spine2", "Neck"], "Head",
                                     HUMANIK_ARM, HUMANIK_LEG, fingers=2, arm_twist="chain"),
                positions_everywhere=True)  # fmt: skip


def _cmu(names: tuple[str, ...]) -> tuple[Joint, ...]:
    """The CMU hierarchy (the built-in rig's), named joint for joint by `names` (CMU file order)."""
    from motionsplice.data.builtin.rig import JOINT_NAMES, PARENT_NAMES

    rename = dict(zip(JOINT_NAMES, names, strict=True))
    return tuple(J(rename[n], rename.get(PARENT_NAMES.get(n, "")), n) for n in JOINT_NAMES)


# CMU as cgspeed converted it, in both of its styles: MotionBuilder names and 3ds Max names
# (LeftCollar is the clavicle, LeftShoulder the upper arm, lhand below the wrist); CMU units.
CMU_MOTIONBUILDER = Style("cmu_motionbuilder", _cmu(tuple(CANONICAL_NAMES)), unit_m=CMU_UNIT_M)
CMU_3DSMAX = Style("cmu_3dsmax", _cmu(CMU_3DSMAX_STYLE), unit_m=CMU_UNIT_M)
STYLES: dict[str, Style] = {s.name: s for s in (UNITY, MIXAMO, UNREAL, RIGIFY, HUMANIK, CMU_MOTIONBUILDER, CMU_3DSMAX)}


@lru_cache(maxsize=1)
def builtin_motion() -> tuple[Clip, list[Clip]]:
    """(a 6 s walk, eight right-hand reaches spread over the reach space) of the built-in rig."""
    from motionsplice.data.builtin import build_builtin_database

    db = build_builtin_database()
    walk = db.locomotion["walk"].clip.loop_to(6.0, db.partition)
    reaches = db.actions["right"]["reach"].examples
    picks = np.linspace(0, len(reaches) - 1, 8).round().astype(int)
    return walk, [reaches[i].clip for i in picks]


def carry(source: Clip, style: Style) -> Clip:
    """The source motion on the style's hierarchy (metres, Y up, rest pose as the style has it)."""
    rows = {j.name: j for j in style.joints}
    names = [j.name for j in style.joints]
    index = {j.name: i for i, j in enumerate(style.joints)}
    parents = np.array([-1 if j.parent is None else index[j.parent] for j in style.joints])
    src = source.skeleton
    src_rest = src.rest_positions()
    src_rot = source.global_rotations()

    def anchor(name: str | None) -> str | None:  # nearest joint at or above that follows a built-in joint
        while name is not None and rows[name].follows is None:
            name = rows[name].parent
        return name

    rest = np.zeros((len(names), 3))
    for i, j in enumerate(style.joints):
        if j.follows is not None:
            rest[i] = src_rest[src.index(j.follows)]
        elif j.toward is not None:
            base = rest[parents[i]]
            rest[i] = base + j.along * (src_rest[src.index(j.toward)] - base)
        elif j.parent is not None:
            rest[i] = rest[parents[i]] + np.asarray(j.offset)
    # the style's root sits on the ground below the hips
    if style.joints[0].follows is None:
        rest[0] = src_rest[0] * [1.0, 0.0, 1.0]
    offsets = rest - np.where(parents[:, None] >= 0, rest[np.maximum(parents, 0)], 0.0)
    offsets[0] = 0.0
    frames = source.num_frames
    world = np.empty((frames, len(names), 4))
    world[:] = quat.IDENTITY
    for i, j in enumerate(style.joints):
        a = anchor(j.name)
        if a is not None:
            world[:, i] = src_rot[:, src.index(rows[a].follows)]
    local = world.copy()
    local[:, 1:] = quat.mul(quat.conj(world[:, parents[1:]]), world[:, 1:])
    root_pos = source.root_pos.copy()
    translation = None
    if style.joints[0].follows is None:  # a static root: the hips carry the translation
        root_pos = np.zeros((frames, 3))
        translation = np.broadcast_to(offsets, (frames, *offsets.shape)).copy()
        translation[:, 1] = source.root_pos - rest[0]
        local[:, 0] = quat.IDENTITY
    ends = {i: np.array([0.0, 0.1, 0.0]) if "head" in n.lower() or n.endswith("006") else np.zeros(3)
            for i, n in enumerate(names) if i not in set(parents)}  # fmt: skip
    ends = {i: (e if e.any() else 0.3 * offsets[i]) for i, e in ends.items()}
    if style.rest_turn is not None:
        # G' = G C for every joint: local' = C^-1 L C (root: L C), offsets' = C^-1 o
        c = quat.from_rotvec(np.radians(style.rest_turn[3]) * np.asarray(style.rest_turn[:3]))
        c_inv = quat.conj(c)
        local = quat.mul(quat.mul(c_inv, local), c)
        local[:, 0] = quat.mul(c, local[:, 0])  # the root: L C
        offsets = quat.rotate(c_inv, offsets)
        ends = {i: quat.rotate(c_inv, e) for i, e in ends.items()}
        if translation is not None:
            translation = quat.rotate(c_inv, translation)
            translation[:, 1] = quat.rotate(c_inv, source.root_pos - rest[0])
    channels = tuple(
        ("Xposition", "Yposition", "Zposition", *style.rotation_order)
        if i == 0 or style.positions_everywhere or (i == 1 and translation is not None)
        else style.rotation_order
        for i in range(len(names))
    )
    if translation is None and style.positions_everywhere:
        translation = np.broadcast_to(offsets, (frames, *offsets.shape)).copy()
    skeleton = Skeleton(tuple(names), parents, offsets, ends, channels)
    return Clip(skeleton, root_pos, quat.canonical(local), source.fps, translation)


def write_takes(style: Style, folder: Path, fps: float | None = None) -> tuple[Path, list[Path]]:
    """A walk file and one file per reach take, in the style's units (and fps if given)."""
    walk, reaches = builtin_motion()
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, clip in [("walk", walk)] + [(f"reach_{k:02d}", c) for k, c in enumerate(reaches)]:
        carried = carry(clip if fps is None else clip.resample(fps), style)
        path = folder / f"{name}.bvh"
        save_bvh(carried, path, scale=style.unit_m, precision=6)
        out.append(path)
    return out[0], out[1:]


def one_take(clips: list[Clip]) -> Clip:
    """Standing examples one after another in one take (each starts and ends in the neutral pose)."""
    return Clip(
        clips[0].skeleton,
        np.concatenate([c.root_pos for c in clips]),
        np.concatenate([c.local_rot for c in clips]),
        clips[0].fps,
    )


def write_session(style: Style, folder: Path) -> tuple[Path, Path]:
    """A walk file and one file holding all eight reaches, in the style's units."""
    walk, reaches = builtin_motion()
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "walk.bvh", folder / "reaches.bvh"
    for path, clip in zip(paths, (walk, one_take(reaches)), strict=True):
        save_bvh(carry(clip, style), path, scale=style.unit_m, precision=6)
    return paths
