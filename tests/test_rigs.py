"""Rigs of every common naming, written as BVH by the test, load through a manifest and splice.

Each style's hierarchy is written out in rig_styles.py (Unity Humanoid with a static joint_Root,
6 channels everywhere, cm and a rest pose lying on its back; Mixamo; Unreal with twist leaves;
Rigify deform bones in two segments per limb; Maya HumanIK with a Reference node and roll
bones), its motion the built-in walk and reaches carried onto it. Through the real loader: the
partition must find that rig's own hands, shoulders, hips, feet and head, and a reach spliced
onto the walk must put the palm on its target, measured from the frames.
"""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import partition_summary
from motionsplice.core.clip import character_frame, from_character_frame
from motionsplice.data.manifest import load_manifest
from motionsplice.method.request import HandTask, SpliceRequest
from motionsplice.method.splicer import Splicer
from rig_styles import STYLES, write_session

CONTACT_TOL_M = 0.02


def _manifest(folder, style, extra: str = "") -> str:
    text = f"""name = "{style.name}"
scale = {style.unit_m}
{extra}
[[locomotion]]
id = "walk"
file = "walk.bvh"
loop = true

[[actions]]
id = "reach"
hand = "right"
kind = "reach"
file = "reaches.bvh"
mirror = true
"""
    (folder / "rig.toml").write_text(text)
    return folder / "rig.toml"


def _own_joints(style, side: str, limb: str) -> set[str]:
    """The style's joints of one limb, as written (before canonical renaming)."""
    rows = {j.name: j for j in style.joints}
    follows = f"{'Left' if side == 'left' else 'Right'}{'Shoulder' if limb == 'arm' else 'UpLeg'}"
    base = next(j.name for j in style.joints if j.follows == follows)
    while limb == "leg" and rows[rows[base].parent].follows != "Hips":  # CMU's LHipJoint above the thigh
        base = rows[base].parent
    out = {base}
    for j in style.joints:  # rows are in topological order
        if j.parent in out:
            out.add(j.name)
    return out


@pytest.fixture(scope="module", params=sorted(STYLES))
def loaded(request, tmp_path_factory):
    style = STYLES[request.param]
    folder = tmp_path_factory.mktemp(style.name)
    write_session(style, folder)
    return style, load_manifest(_manifest(folder, style))


def test_each_rig_partitions_on_its_own(loaded):
    style, db = loaded
    sk = db.skeleton
    got = partition_summary(sk, db.partition)
    hips = next(j.name for j in style.joints if j.follows == "Hips")
    assert sk.names[0] in (hips, "Hips"), "a static node above the hips is folded away"
    for side in ("left", "right"):
        s = side.capitalize()
        assert got[f"{side}_hand"] == f"{s}Hand"
        assert got[f"{side}_shoulder"] == f"{s}Arm"
        assert got[f"{side}_hip"] == f"{s}UpLeg"
        assert got[f"{side}_foot"] == f"{s}Foot" and got[f"{side}_toe"] == f"{s}ToeBase"
        assert got[f"{side}_elbow"] == f"{s}ForeArm"  # not a roll bone between elbow and wrist
        # every joint of the limb as the style wrote it (twist and roll bones, fingers) is in the layer
        assert len(got[f"{side}_arm"]) == len(_own_joints(style, side, "arm"))
        assert set(got[f"{side}_arm"]) >= {f"{s}Shoulder", f"{s}Arm", f"{s}ForeArm", f"{s}Hand"}
    head = next(j.name for j in style.joints if j.follows == "Head")
    assert got["head"] in (head, "Head")
    legs = len(_own_joints(style, "left", "leg")) + len(_own_joints(style, "right", "leg"))
    assert len(got["lower"]) == legs + 1
    assert db.locomotion["walk"].speed_mps == pytest.approx(1.3, rel=0.02)
    assert len(db.actions["right"]["reach"].examples) == 8
    assert len(db.actions["left"]["reach"].examples) == 8  # mirrored: left/right names paired


def test_a_reach_spliced_onto_the_walk_meets_its_target(loaded):
    style, db = loaded
    splicer = Splicer(db)
    plain = splicer.splice(SpliceRequest("walk", 4.0)).clip
    space = splicer.action_space("right", "reach", 1.75, locomotion="walk")
    origin, heading = character_frame(plain, splicer.partition)
    contact = 2.0
    f = round(contact * plain.fps)
    target = from_character_frame(space.sample_interior(1, 3, margin_m=0.02)[0], origin[f], heading[f])
    result = splicer.splice(SpliceRequest("walk", 4.0, right=HandTask("reach", tuple(target), contact_time_s=contact)))
    info = result.report["hands"]["right"]
    pos, rot = result.clip.global_transforms()
    joint = result.clip.skeleton.index(info["effector"]["joint"])
    effector = pos[:, joint] + quat.rotate(rot[:, joint], np.asarray(info["effector"]["offset_m"]))
    at = round(info["contact_time_s"] * result.clip.fps)
    assert np.linalg.norm(effector[at] - target) < CONTACT_TOL_M, style.name
    # the hand got there by moving: at the start it is far from the target
    assert np.linalg.norm(effector[0] - target) > 0.2
