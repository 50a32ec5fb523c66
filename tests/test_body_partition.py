"""Body partition and canonical joint names on the CMU rigs and on synthetic Mixamo/Unreal-style rigs."""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core.body_partition import (
    CANONICAL_NAMES,
    PartitionError,
    canonical_joint_names,
    canonical_name_map,
    partition_skeleton,
    partition_summary,
)
from motionsplice.core.skeleton import Skeleton

DESIGN_LAYERS = {  # DESIGN.md Sec. 3
    "lower": {"Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
              "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"},
    "trunk": {"LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head"},
    "left_arm": {"LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"},
    "right_arm": {"RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase",
                  "RightHandIndex1", "RThumb"},
}  # fmt: skip


def _layers(skeleton: Skeleton, partition) -> dict[str, set[str]]:
    return {k: {skeleton.names[j] for j in getattr(partition, k)} for k in DESIGN_LAYERS}


def test_cmu_motionbuilder_rig_partitions_as_design(cmu_clips):
    sk = cmu_clips["16_21"].skeleton
    part = partition_skeleton(sk)
    assert _layers(sk, part) == DESIGN_LAYERS
    named = partition_summary(sk, part)
    assert (named["left_hand"], named["right_hand"]) == ("LeftHand", "RightHand")
    assert (named["left_foot"], named["left_toe"]) == ("LeftFoot", "LeftToeBase")
    assert (named["left_hip"], named["right_hip"]) == ("LeftUpLeg", "RightUpLeg")
    assert (named["left_shoulder"], named["right_shoulder"]) == ("LeftArm", "RightArm")
    assert named["pelvis"] == "Hips" and named["head"] == "Head"
    assert canonical_name_map(sk) == {}


def test_3dsmax_names_map_to_canonical_by_position_not_by_name(cmu_clips):
    clip = cmu_clips["131_01"]
    mapping = canonical_name_map(clip.skeleton)
    # the two names that exist in both styles with other meanings
    assert mapping["LeftShoulder"] == "LeftArm" and mapping["LeftCollar"] == "LeftShoulder"
    assert mapping["Neck"] == "Neck1" and mapping["lowerneck"] == "Neck"
    assert mapping["LeftWrist"] == "LeftHand" and mapping["lhand"] == "LeftFingerBase"
    assert mapping["LeftHip"] == "LeftUpLeg" and mapping["LeftToe"] == "LeftToeBase"
    renamed = canonical_joint_names(clip.skeleton)
    assert renamed.names == CANONICAL_NAMES
    assert renamed.names == cmu_clips["16_21"].skeleton.names
    np.testing.assert_array_equal(renamed.parents, clip.skeleton.parents)
    np.testing.assert_array_equal(renamed.offsets, clip.skeleton.offsets)
    # same motion: FK positions are untouched by the rename
    before = clip.slice(0, 5).global_positions()
    after = clip.slice(0, 5).with_(skeleton=renamed).global_positions()
    np.testing.assert_array_equal(before, after)
    assert _layers(renamed, partition_skeleton(renamed)) == DESIGN_LAYERS


def test_3dsmax_rig_partitions_by_structure_without_renaming(cmu_clips):
    raw = cmu_clips["131_01"].skeleton
    part = partition_skeleton(raw)
    canon = partition_skeleton(canonical_joint_names(raw))
    for field in ("lower", "trunk", "left_arm", "right_arm"):
        np.testing.assert_array_equal(getattr(part, field), getattr(canon, field))
    # structure, not the name "lhand": the hand is the joint where fingers and thumb branch
    assert raw.names[part.left_hand] == "LeftWrist" and raw.names[part.right_hand] == "RightWrist"


def test_3dsmax_style_with_unknown_joints_is_rejected(cmu_clips):
    sk = cmu_clips["131_01"].skeleton
    odd = sk.renamed({"LThumb": "LeftPinky"})
    with pytest.raises(PartitionError, match="LeftPinky"):
        canonical_name_map(odd)


def _rig(joints: list[tuple[str, str | None, tuple[float, float, float]]]) -> Skeleton:
    """Skeleton from (name, parent name, offset) rows in topological order."""
    names = [n for n, _, _ in joints]
    parents = [-1 if p is None else names.index(p) for _, p, _ in joints]
    return Skeleton(names, parents, np.array([o for _, _, o in joints], dtype=float))


def _humanoid(name) -> Skeleton:
    """A Mixamo/Unreal-shaped rig: no LHipJoint/LowerBack/Neck1, three spine joints, 2 fingers."""
    n = name
    rows = [(n("hips"), None, (0, 1.0, 0))]
    for side, x in (("l", 1), ("r", -1)):
        rows += [
            (n("upleg", side), n("hips"), (0.1 * x, -0.05, 0)),
            (n("leg", side), n("upleg", side), (0, -0.45, 0)),
            (n("foot", side), n("leg", side), (0, -0.42, 0)),
            (n("toe", side), n("foot", side), (0, -0.05, 0.12)),
        ]
    rows += [
        (n("spine0"), n("hips"), (0, 0.1, 0)),
        (n("spine1"), n("spine0"), (0, 0.12, 0)),
        (n("spine2"), n("spine1"), (0, 0.12, 0)),
        (n("neck"), n("spine2"), (0, 0.15, 0)),
        (n("head"), n("neck"), (0, 0.1, 0)),
        (n("headtop"), n("head"), (0, 0.18, 0)),
    ]
    for side, x in (("l", 1), ("r", -1)):
        rows += [
            (n("clavicle", side), n("spine2"), (0.05 * x, 0.12, 0)),
            (n("upperarm", side), n("clavicle", side), (0.12 * x, 0, 0)),
            (n("forearm", side), n("upperarm", side), (0.28 * x, 0, 0)),
            (n("hand", side), n("forearm", side), (0.25 * x, 0, 0)),
            (n("index", side), n("hand", side), (0.08 * x, 0, 0)),
            (n("thumb", side), n("hand", side), (0.03 * x, 0, 0.03)),
        ]
    return _rig(rows)


MIXAMO = {
    "hips": "Hips", "upleg": "{S}UpLeg", "leg": "{S}Leg", "foot": "{S}Foot", "toe": "{S}ToeBase",
    "spine0": "Spine", "spine1": "Spine1", "spine2": "Spine2", "neck": "Neck", "head": "Head",
    "headtop": "HeadTop_End", "clavicle": "{S}Shoulder", "upperarm": "{S}Arm", "forearm": "{S}ForeArm",
    "hand": "{S}Hand", "index": "{S}HandIndex1", "thumb": "{S}HandThumb1",
}  # fmt: skip
UNREAL = {
    "hips": "pelvis", "upleg": "thigh_{s}", "leg": "calf_{s}", "foot": "foot_{s}", "toe": "ball_{s}",
    "spine0": "spine_01", "spine1": "spine_02", "spine2": "spine_03", "neck": "neck_01", "head": "head",
    "headtop": "head_end", "clavicle": "clavicle_{s}", "upperarm": "upperarm_{s}", "forearm": "lowerarm_{s}",
    "hand": "hand_{s}", "index": "index_01_{s}", "thumb": "thumb_01_{s}",
}  # fmt: skip


def _namer(table: dict[str, str], prefix: str = ""):
    def name(part: str, side: str | None = None) -> str:
        text = table[part]
        if side is not None:
            text = text.replace("{S}", "Left" if side == "l" else "Right").replace("{s}", side)
        return prefix + text

    return name


@pytest.mark.parametrize(("table", "prefix"), [(MIXAMO, "mixamorig:"), (UNREAL, "")], ids=["mixamo", "unreal"])
def test_other_rigs_partition_and_rename_by_patterns(table, prefix):
    name = _namer(table, prefix)
    sk = _humanoid(name)
    part = partition_skeleton(sk)
    got = partition_summary(sk, part)
    assert got["left_hand"] == name("hand", "l") and got["right_hand"] == name("hand", "r")
    assert got["left_foot"] == name("foot", "l") and got["right_toe"] == name("toe", "r")
    assert got["left_hip"] == name("upleg", "l") and got["left_shoulder"] == name("upperarm", "l")
    assert got["head"] == name("head")
    assert set(got["left_arm"]) == {name(p, "l") for p in ("clavicle", "upperarm", "forearm", "hand", "index", "thumb")}
    assert set(got["trunk"]) == {name(p) for p in ("spine0", "spine1", "spine2", "neck", "head", "headtop")}
    assert set(got["lower"]) == {name("hips")} | {name(p, s) for p in ("upleg", "leg", "foot", "toe") for s in "lr"}
    renamed = canonical_joint_names(sk)
    for part_name, canonical in (("clavicle", "LeftShoulder"), ("upperarm", "LeftArm"), ("forearm", "LeftForeArm"),
                                 ("hand", "LeftHand"), ("upleg", "LeftUpLeg"), ("leg", "LeftLeg"),
                                 ("foot", "LeftFoot"), ("toe", "LeftToeBase")):  # fmt: skip
        assert renamed.names[sk.index(name(part_name, "l"))] == canonical
        assert renamed.names[sk.index(name(part_name, "r"))] == canonical.replace("Left", "Right")
    assert renamed.names[0] == "Hips"
    assert renamed.names[sk.index(name("head"))] == "Head"
    assert not any(":" in n for n in renamed.names)


def test_sides_from_rest_pose_when_names_do_not_say():
    generic = {k: k + ("_{s}" if "{" in v else "") for k, v in MIXAMO.items()}
    sk = _humanoid(_namer(generic))
    unnamed = sk.renamed({n: n.replace("_l", "_a").replace("_r", "_b") for n in sk.names})
    part = partition_skeleton(unnamed)
    rest = unnamed.rest_positions()
    assert rest[part.left_hand, 0] > 0 > rest[part.right_hand, 0]  # left is +X
    assert rest[part.left_foot, 0] > 0 > rest[part.right_foot, 0]


def test_overrides_replace_found_joints_and_are_validated(cmu_clips):
    sk = cmu_clips["16_21"].skeleton
    part = partition_skeleton(sk, {"left_hand": "LeftFingerBase"})
    assert sk.names[part.left_hand] == "LeftFingerBase"
    with pytest.raises(PartitionError, match="unknown partition override"):
        partition_skeleton(sk, {"left_wrist": "LeftHand"})
    with pytest.raises(PartitionError, match="no joint named"):
        partition_skeleton(sk, {"left_hand": "NoSuchJoint"})
    with pytest.raises(PartitionError, match="exactly once"):  # LowerBack in two layers
        partition_skeleton(sk, {"lower": sorted(DESIGN_LAYERS["lower"] | {"LowerBack"})})
    moved = partition_skeleton(
        sk,
        {
            "lower": sorted(DESIGN_LAYERS["lower"] | {"LowerBack"}),
            "trunk": sorted(DESIGN_LAYERS["trunk"] - {"LowerBack"}),
        },
    )
    assert "LowerBack" in {sk.names[j] for j in moved.lower}
    assert moved.layer_of(sk.index("LowerBack")) == "lower"


def test_tiny_rig_is_rejected():
    with pytest.raises(PartitionError):
        partition_skeleton(_rig([("root", None, (0, 0, 0)), ("a", "root", (0, 1, 0))]))
