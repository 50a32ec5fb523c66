"""Rigs of every common naming, written as BVH by the test, load through a manifest and splice.

Each style's hierarchy is written out in rig_styles.py (Unity Humanoid with a static joint_Root,
6 channels everywhere, cm and a rest pose lying on its back; Mixamo; Unreal with twist leaves;
Rigify deform bones in two segments per limb; Maya HumanIK with a Reference node and roll
bones), its motion the built-in walk and reaches carried onto it. Through the real loader: the
partition must find that rig's own hands, shoulders, hips, feet and head, and a reach spliced
onto the walk must put the palm on its target, measured from the frames.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import partition_summary
from motionsplice.core.bvh import save_bvh
from motionsplice.core.clip import character_frame, from_character_frame
from motionsplice.core.stature import measured_standing_height
from motionsplice.data.manifest import load_manifest
from motionsplice.errors import ManifestError
from motionsplice.method.request import HandTask, SpliceRequest
from motionsplice.method.splicer import Splicer
from rig_styles import STYLES, builtin_motion, carry, write_session, write_takes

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


# -- many takes per action --------------------------------------------------------------------------


def _takes_manifest(folder, style, files: str, extra: str = "") -> str:
    text = f"""name = "takes"
scale = {style.unit_m}

[[locomotion]]
id = "walk"
file = "walk.bvh"
loop = true

[[actions]]
id = "raise"
hand = "right"
kind = "reach"
files = {files}
{extra}"""
    (folder / "takes.toml").write_text(text)
    return folder / "takes.toml"


@pytest.fixture(scope="module")
def unity_takes(tmp_path_factory):
    """The issue's rig: the walk and one reach per take (eight files)."""
    folder = tmp_path_factory.mktemp("takes")
    walk, takes = write_takes(STYLES["unity"], folder / "session")
    (folder / "session" / walk.name).rename(folder / "walk.bvh")
    return folder, takes


def test_many_takes_per_action_from_globs_and_tables(unity_takes):
    folder, takes = unity_takes
    style = STYLES["unity"]
    # a glob for the lot; one take given its own frames and apex (a table replaces the glob's entry)
    last = takes[-1].name
    table = f'{{file = "session/{last}", frames = [5, 120], apex = [60], mirror = false}}'
    db = load_manifest(_takes_manifest(folder, style, f'["session/reach_*.bvh", {table}]', "mirror = true"))
    right = db.actions["right"]["raise"].examples
    assert len(right) == len(takes)  # one raise per take, apex detected in each file
    sources = [e.source for e in right]
    assert [s.rsplit("@", 1)[0] for s in sources] == [f"session/{t.name}" for t in takes]
    # the given apex (file frame 60, the cut starts at 5) is the example's apex frame
    first = int(sources[-1].rsplit("@", 1)[1])
    assert right[-1].apex_frame + first == 60
    # mirror is the entry's default, and the table's own mirror = false holds for its file
    assert len(db.actions["left"]["raise"].examples) == len(takes) - 1
    # and the raises span a reach space a splice can aim into
    splicer = Splicer(db)
    space = splicer.action_space("right", "raise", 1.75)
    assert space.num_vertices == len(takes)


@pytest.mark.parametrize(
    ("files", "extra", "message"),
    [
        (
            '["session/punch_*.bvh"]',
            "",
            r"actions\[0\] \(id 'raise'\): files\[0\]: pattern 'session/punch_\*\.bvh' matches no",
        ),
        ('["session/reach_00.bvh", "session/none.bvh"]', "", r"'raise'.*session/none\.bvh.*not found"),
        ('["session/reach_*.bvh"]', "apex = [40]", r"'apex' is per file with 'files'"),
        (
            '[{file = "session/reach_03.bvh", apex = [900]}]',
            "",
            r"'session/reach_03\.bvh': apex frames \[900\] outside",
        ),
        (
            '[{file = "session/reach_03.bvh", frames = [0, 20]}]',
            "",
            r"'session/reach_03\.bvh': no right-hand apex found",
        ),
        ('[{file = "session/reach_03.bvh", fps = 30}]', "", r"files\[0\]: unknown key.*fps"),
        ('"session/reach_*.bvh"', "", r"'files' must be a non-empty list"),
        ('["session/reach_00.bvh"]\nfile = "walk.bvh"', "", r"give 'file' \(one take\) or 'files'"),
    ],
)
def test_take_errors_name_the_file(unity_takes, files, extra, message):
    folder, _ = unity_takes
    with pytest.raises(ManifestError, match=message):
        load_manifest(_takes_manifest(folder, STYLES["unity"], files, extra))


# -- units, height and speed from the motion ---------------------------------------------------------


UNIT_SETTINGS = {  # manifest line -> how `info` says the units were decided
    "scale = 0.01": "scale = 0.01 m per unit",
    'units = "cm"': "units = 'cm' (centimetres)",
    "": "centimetres, guessed from a standing height of",
    "height_m = 1.75": "height_m = 1.75 (standing height",
}


@pytest.mark.parametrize("setting", list(UNIT_SETTINGS), ids=["scale", "units", "guessed", "height"])
def test_units_and_height_come_from_the_motion_not_a_lying_rest_pose(unity_takes, setting):
    """The issue's rig lies on its back in its rest pose (0.3 m tall): its standing height, its
    walk's speed and the size of a splice come from the motion it stands in."""
    folder, _ = unity_takes
    style = STYLES["unity"]
    text = _takes_manifest(folder, style, '["session/reach_*.bvh"]').read_text()
    path = folder / "units.toml"
    path.write_text(text.replace(f"scale = {style.unit_m}", setting))
    db = load_manifest(path)
    assert db.skeleton.height() < 0.5  # the rest pose gives no standing height
    # the same rig standing upright in its rest pose is this tall (in metres)
    walk_m, _ = builtin_motion()
    upright = carry(walk_m, replace(style, rest_turn=None)).skeleton.height()
    standing = 1.75 if setting.startswith("height") else upright
    assert db.standing_height_m() == pytest.approx(standing, rel=0.015)
    walk = db.locomotion["walk"]
    assert walk.speed_mps == pytest.approx(1.3 * db.standing_height_m() / upright, rel=0.02)
    assert walk.units.startswith(UNIT_SETTINGS[setting]), walk.units
    # a splice at 1.75 m stands 1.75 m tall in its frames
    splicer = Splicer(db)
    clip = splicer.splice(SpliceRequest("walk", 3.0)).clip
    assert measured_standing_height(clip, splicer.partition) == pytest.approx(1.75, rel=0.02)


# -- motionsplice info on a manifest and on its baked archive ----------------------------------------


def test_info_prints_partition_examples_hulls_units_and_warnings(unity_takes, tmp_path, capsys):
    from motionsplice import cli

    folder, _ = unity_takes
    style = STYLES["unity"]
    # the raises for the right hand; a left-hand action of three takes only: too few for a hull
    three = ", ".join(f'{{file = "session/reach_0{k}.bvh", apex = [50]}}' for k in range(3))
    manifest = _takes_manifest(
        folder, style, '["session/reach_*.bvh"]', f'\n[[actions]]\nid = "wave"\nhand = "left"\nfiles = [{three}]\n'
    )
    manifest.write_text(manifest.read_text().replace(f"scale = {style.unit_m}", 'units = "cm"'))
    assert cli.main(["info", str(manifest), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    part = report["partition"]
    assert part["right_hand"] == "RightHand" and "RightForeArm" in part["right_arm"]
    assert len(part["lower"]) == 9 and "Head" in part["trunk"]  # joint_Root folded away
    hull = report["actions"]["right"]["raise"]["hull"]
    assert len(report["actions"]["right"]["raise"]["examples"]) == 8 and hull["vertices"] == 8
    assert hull["volume_m3"] > 1e-3 and hull["thickness_m"] > 0.05
    (lo, hi) = np.array(hull["bounds_m"])
    assert np.all(hi > lo) and 0.8 < lo[1] < hi[1] < 2.2  # apex heights of a 1.65 m rig, in metres
    assert report["actions"]["left"]["wave"]["hull"] is None
    assert report["warnings"] == [
        "left wave: no goal hull (left action 'wave' has too few distinct examples for a goal hull); "
        "targets cannot be aimed at"
    ]
    walk = report["locomotion"]["walk"]
    assert walk["units"] == "units = 'cm' (centimetres)" and walk["standing_height_m"] == pytest.approx(1.65, abs=0.02)
    # the text says the same
    assert cli.main(["info", str(manifest)]) == 0
    out = capsys.readouterr().out
    for line in ("right_arm", "8 apexes", "warning: left wave: no goal hull", "units: units = 'cm'"):
        assert line in out, line
    # a baked archive, by its suffix and by any other name, reports the same
    for name in ("takes.npz", "takes.db"):
        assert cli.main(["bake", str(tmp_path / name), "--data", str(manifest)]) == 0
        capsys.readouterr()
        assert cli.main(["info", str(tmp_path / name), "--json"]) == 0
        assert json.loads(capsys.readouterr().out) == report, name


# -- mixed frame rates --------------------------------------------------------------------------------


def test_sources_at_24_30_50_60_120_fps_mix_in_one_database(tmp_path):
    """The walk at 30 fps, the takes at 24, 50, 60 and 120 fps (as a studio's sessions come): one
    database at 60 fps whose walk, apexes and given apex frames land where the all-60 fps one has them."""
    style = STYLES["mixamo"]
    rates = [24, 50, 60, 120, 24, 50, 60, 120]
    walk_m, reaches = builtin_motion()
    for folder, walk_fps, take_fps in (("same", 60, [60] * 8), ("mixed", 30, rates)):
        (tmp_path / folder).mkdir()
        save_bvh(carry(walk_m.resample(walk_fps), style), tmp_path / folder / "walk.bvh", precision=6)
        for k, (clip, fps) in enumerate(zip(reaches, take_fps, strict=True)):
            save_bvh(carry(clip.resample(fps), style), tmp_path / folder / f"reach_{k:02d}.bvh", precision=6)
    # one take's apex given in its own file's frames: 1.0 s is frame 24 at 24 fps, 120 at 120 fps
    dbs = {}
    for folder, take_fps in (("same", [60] * 8), ("mixed", rates)):
        table = f'{{file = "reach_03.bvh", apex = [{take_fps[3]}]}}'
        path = tmp_path / folder / "m.toml"
        path.write_text(
            f'name = "{folder}"\nscale = 1.0\n[[locomotion]]\nid = "walk"\nfile = "walk.bvh"\nloop = true\n'
            f'[[actions]]\nid = "reach"\nhand = "right"\nkind = "reach"\nfiles = ["reach_0[0-2].bvh", {table}, '
            '"reach_0[4-7].bvh"]\n'
        )
        dbs[folder] = load_manifest(path)
    same, mixed = dbs["same"], dbs["mixed"]
    assert mixed.fps == 60 and all(e.clip.fps == 60 for e in mixed.actions["right"]["reach"].examples)
    walk_same, walk_mixed = same.locomotion["walk"], mixed.locomotion["walk"]
    assert walk_mixed.clip.fps == 60
    assert walk_mixed.speed_mps == pytest.approx(walk_same.speed_mps, rel=0.01)
    assert walk_mixed.clip.duration_s == pytest.approx(walk_same.clip.duration_s, abs=2 / 30)

    def apex_times(db):
        out = []
        for e in db.actions["right"]["reach"].examples:
            file, frame = e.source.rsplit("@", 1)
            k = int(file[6:8])
            out.append((k, e.apex_frame / 60 + int(frame) / (rates[k] if db is mixed else 60)))
        return dict(out)

    times_same, times_mixed = apex_times(same), apex_times(mixed)
    assert sorted(times_mixed) == list(range(8))
    for k in range(8):  # within a frame of the slowest file
        assert times_mixed[k] == pytest.approx(times_same[k], abs=1.5 / 24), k
    assert times_mixed[3] == pytest.approx(1.0, abs=1 / 120)  # the given apex: one second into its file


@pytest.mark.parametrize(("style", "prefix"), [("humanik", "Character1_"), ("rigify", "DEF-")])
def test_a_prefix_every_joint_shares_is_no_part_of_the_names(tmp_path, style, prefix):
    """Maya's Character1_LeftArm and Rigify's DEF-upper_arm.L partition as LeftArm and upper_arm.L do."""
    base = STYLES[style]
    joints = tuple(
        replace(j, name=prefix + j.name, parent=None if j.parent is None else prefix + j.parent) for j in base.joints
    )
    write_session(replace(base, joints=joints), tmp_path)
    db = load_manifest(_manifest(tmp_path, base))
    got = partition_summary(db.skeleton, db.partition)
    for side in ("left", "right"):
        s = side.capitalize()
        assert (got[f"{side}_hand"], got[f"{side}_elbow"], got[f"{side}_shoulder"]) == (
            f"{s}Hand",
            f"{s}ForeArm",
            f"{s}Arm",
        )
        assert (got[f"{side}_hip"], got[f"{side}_foot"]) == (f"{s}UpLeg", f"{s}Foot")
    assert len(db.actions["left"]["reach"].examples) == 8  # mirrored: the sides pair up under the prefix


def test_position_channels_that_move_are_an_error_naming_the_joint(tmp_path):
    """6 channels whose bone lengths change frame to frame (a stretchy export) cannot be moved rigidly."""
    from motionsplice.core.bvh import load_bvh

    style = STYLES["humanik"]
    walk, _ = write_session(style, tmp_path)
    clip = load_bvh(walk, scale=style.unit_m)
    moving = clip.local_translation.copy()
    j = clip.skeleton.index("LeftForeArm")
    moving[:, j] *= 1.0 + 0.05 * np.sin(np.arange(clip.num_frames) / 10.0)[:, None]  # the upper arm stretches
    save_bvh(clip.with_(local_translation=moving), walk, scale=style.unit_m, precision=6)
    with pytest.raises(
        ManifestError, match=r"locomotion\[0\] \(id 'walk'\): 'walk\.bvh': position channels of LeftForeArm"
    ):
        load_manifest(_manifest(tmp_path, style))
