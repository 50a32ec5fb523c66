"""Manifest databases on the real CMU clips, manifest validation, and `motionsplice info`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from motionsplice import cli
from motionsplice.core.body_partition import CANONICAL_NAMES
from motionsplice.core.clip import heading_angles, loop_to
from motionsplice.data.database import MotionDatabase
from motionsplice.data.manifest import detect_apex_frames, load_manifest
from motionsplice.data.sources import load_database
from motionsplice.errors import ManifestError, RequestError

MANIFEST = Path(__file__).resolve().parent / "data" / "cmu_manifest.toml"

# Punch apexes of 143_23 by eye (greatest hand-shoulder extension, 60 fps, T-pose frame
# dropped): the punches alternate left, right, left, ...
LEFT_PUNCH_APEX = [31, 113, 207, 300]
RIGHT_PUNCH_APEX = [69, 157, 255, 348]


@pytest.fixture(scope="module")
def db(cmu_dir) -> MotionDatabase:
    return load_manifest(MANIFEST, root=cmu_dir)


def test_locomotion_clips_are_canonical_60fps_on_one_rig(db):
    assert db.name == "cmu-subset" and db.fps == 60.0
    assert set(db.locomotion) == {"walk", "walk_veer", "run", "start_walk_stop"}
    assert db.skeleton.names == CANONICAL_NAMES
    for loco in db.locomotion.values():
        assert loco.clip.fps == 60.0
        assert loco.clip.skeleton is db.skeleton  # 131_01 (3ds Max names, subject 131) retargeted too
        assert loco.contacts.fps == 60.0
    assert [db.locomotion[k].loopable for k in ("walk", "walk_veer", "run", "start_walk_stop")] == [
        True, True, True, False,
    ]  # fmt: skip
    assert db.locomotion["start_walk_stop"].clip.num_frames == 497  # 994 frames at 120 fps


def test_loopable_locomotion_is_one_stride_and_loops(db):
    for lid, (lo, hi) in {"walk": (0.85, 1.3), "run": (0.6, 1.0), "walk_veer": (0.85, 1.4)}.items():
        loco = db.locomotion[lid]
        stride_s = loco.clip.duration_s
        assert lo < stride_s < hi, (lid, stride_s)
        for side in ("left", "right"):  # each foot strikes once per stride
            strikes = loco.contacts.strikes(side)
            assert len(strikes[strikes < loco.clip.num_frames - 1]) == 1, (lid, side, strikes)
        looped = loop_to(loco.clip, 3.0, db.partition)
        assert looped.num_frames == 181
    speeds = {k: v.speed_mps for k, v in db.locomotion.items()}
    assert speeds["run"] > 1.4 * speeds["walk"] > 1.4 * 0.8
    assert 1.2 < speeds["walk"] < 2.0
    veer = np.degrees(heading_angles(db.locomotion["walk_veer"].clip, db.partition))
    assert veer[-1] - veer[0] > 15  # the cycle of the veering walk turns left
    straight = np.degrees(heading_angles(db.locomotion["walk"].clip, db.partition))
    assert abs(straight[-1] - straight[0]) < 5


def _source_frame_60(example) -> int:
    """The example's first frame in the 60 fps clip, from its source label "file@<file frame>"."""
    file_frame = int(example.source.split("@")[1].split()[0])
    return (file_frame - 1) // 2  # 120 fps file, T-pose frame 0 dropped


def test_punches_are_split_one_example_per_apex(db):
    for hand, expected in (("left", LEFT_PUNCH_APEX), ("right", RIGHT_PUNCH_APEX)):
        action = db.action(hand, "punch")
        assert action.kind == "punch" and action.hand == hand
        assert len(action.examples) == 4
        apexes = [_source_frame_60(e) + e.apex_frame for e in action.examples]
        np.testing.assert_allclose(apexes, expected, atol=4)
        for e in action.examples:
            assert e.clip.skeleton is db.skeleton and e.clip.fps == 60.0
            assert 0 < e.apex_frame < e.clip.num_frames - 1
            pos = e.clip.global_positions()
            reach = np.linalg.norm(pos[:, db.partition.hand(hand)] - pos[:, db.partition.shoulder(hand)], axis=-1)
            assert reach[e.apex_frame] >= 0.95 * reach.max()  # the apex is the arm's full extension
            assert reach[e.apex_frame] - reach.min() > 0.1  # and the example contains the punch


def test_drink_apex_at_the_mouth_and_mirrored_to_the_left(db):
    right = db.action("right", "drink").examples
    left = db.action("left", "drink").examples
    assert len(right) == len(left) == 1
    assert "mirrored" in left[0].source
    assert left[0].clip.skeleton is db.skeleton  # the mirror image is put back on the database rig
    for hand, example in (("right", right[0]), ("left", left[0])):
        pos = example.clip.global_positions()
        to_head = np.linalg.norm(pos[:, db.partition.hand(hand)] - pos[:, db.partition.head], axis=-1)
        # the bottle at the mouth: the wrist at its closest to the head joint (~0.3 m: the head
        # joint sits at the top of the neck), half the distance of the arm hanging at the start
        assert to_head[example.apex_frame] <= to_head.min() + 0.01
        assert to_head[example.apex_frame] < 0.55 * to_head[0]
        other = "left" if hand == "right" else "right"
        other_to_head = np.linalg.norm(pos[:, db.partition.hand(other)] - pos[:, db.partition.head], axis=-1)
        assert other_to_head[example.apex_frame] > 0.5  # the other arm stays down
    # the apex is found where the hand is slowest near the mouth, not where it is most extended
    clip = right[0].clip
    assert detect_apex_frames(clip, db.partition, "right", "drink").tolist() == [right[0].apex_frame]


def test_database_lookups_raise_request_errors(db):
    with pytest.raises(RequestError, match="known"):
        db.action("right", "knock")
    with pytest.raises(RequestError):
        db.action("middle", "punch")
    with pytest.raises(RequestError, match="walk"):
        db.locomotion_clip("swim")
    summary = db.summary()
    assert (
        summary["actions"]["right"]["punch"]["examples"][0]["apex_frame"]
        == db.action("right", "punch").examples[0].apex_frame
    )
    json.dumps(summary)


# -- validation ---------------------------------------------------------------------------------


def _manifest(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "m.toml"
    path.write_text(body)
    return path


WALK = '[[locomotion]]\nid = "walk"\nfile = "16_21.bvh"\nframes = [1, 313]\n'
HEAD = 'name = "t"\nscale = 0.056444\n'


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (HEAD + "colour = 1\n" + WALK, r"unknown key.*colour"),
        (HEAD + WALK + "speed = 2\n", r"locomotion\[0\] \(id 'walk'\).*unknown key.*speed"),
        (HEAD + WALK.replace("16_21", "nope"), r"locomotion\[0\] \(id 'walk'\).*not found"),
        (HEAD + WALK.replace("[1, 313]", "[1, 400]"), r"'walk'.*frames \[1, 400\] out of range.*0\.\.312"),
        (HEAD + WALK.replace("[1, 313]", "[5, 5]"), r"out of range"),
        (HEAD + WALK.replace("[1, 313]", '"all"'), r"list of integer"),
        (HEAD, r"at least one \[\[locomotion\]\]"),
        ("scale = 1\n" + WALK, r"missing required key 'name'"),
        (HEAD + WALK + WALK, r"duplicate locomotion id 'walk'"),
        (
            HEAD + WALK + '[[actions]]\nid = "wave"\nhand = "middle"\nfile = "79_38.bvh"\n',
            r"actions\[0\] \(id 'wave'\).*unknown hand 'middle'",
        ),
        (
            HEAD + WALK + '[[actions]]\nid = "wave"\nhand = "left"\nkind = "dance"\nfile = "79_38.bvh"\n',
            r"'wave'.*unknown kind 'dance'",
        ),
        (
            HEAD
            + WALK
            + '[[actions]]\nid = "p"\nhand = "left"\nkind = "punch"\nfile = "143_23.bvh"\n'
            + "frames = [1, 100]\napex = [50, 900]\n",
            r"'p'.*apex frames \[900\] outside",
        ),
        (
            HEAD + WALK + '[[actions]]\nid = "p"\nhand = "left"\nfile = "143_23.bvh"\nmirror = "yes"\n',
            r"'mirror' has the wrong type",
        ),
        (HEAD + WALK.replace("frames = [1, 313]", "cycle = [10, 80]"), r"'cycle' needs loop = true"),
        (HEAD + 'reference = "run"\n' + WALK, r"reference 'run' is not a locomotion id"),
        (HEAD + WALK + "loop = true\n", None),  # valid: loads
        ("name = \n", r"not valid TOML"),
    ],
)
def test_manifest_errors_name_the_entry(tmp_path, cmu_dir, body, message):
    path = _manifest(tmp_path, body)
    if message is None:
        db = load_manifest(path, root=cmu_dir)
        assert db.locomotion["walk"].loopable
        return
    with pytest.raises(ManifestError, match=message):
        load_manifest(path, root=cmu_dir)


def test_manifest_partition_overrides(tmp_path, cmu_dir):
    path = _manifest(tmp_path, HEAD + '[partition]\nleft_hand = "LeftFingerBase"\n' + WALK)
    db = load_manifest(path, root=cmu_dir)
    assert db.skeleton.names[db.partition.left_hand] == "LeftFingerBase"
    bad = _manifest(tmp_path, HEAD + '[partition]\nleft_hand = "Paw"\n' + WALK)
    with pytest.raises(ManifestError, match=r"partition.*Paw"):
        load_manifest(bad, root=cmu_dir)


def test_manifest_paths_are_relative_to_manifest_or_root(tmp_path, cmu_dir, monkeypatch):
    missing = tmp_path / "nothing.toml"
    with pytest.raises(ManifestError, match="not found"):
        load_manifest(missing)
    # `root` in the manifest, with an environment variable
    monkeypatch.setenv("H2_TEST_CMU", str(cmu_dir))
    path = _manifest(tmp_path, HEAD + 'root = "${H2_TEST_CMU}"\n' + WALK)
    assert load_manifest(path).locomotion["walk"].clip.num_frames == 156
    monkeypatch.delenv("H2_TEST_CMU")
    with pytest.raises(ManifestError, match="unset environment variable"):
        load_manifest(path)
    # explicit apexes give one example each; mirror fills the other hand
    path = _manifest(
        tmp_path,
        HEAD + f'root = "{cmu_dir}"\n' + WALK
        + '[[actions]]\nid = "jab"\nhand = "right"\nkind = "punch"\nfile = "143_23.bvh"\nframes = [1, 815]\n'
        + "apex = [139, 315]\nmirror = true\n",
    )  # fmt: skip
    db = load_manifest(path)
    assert [e.apex_frame > 0 for e in db.action("right", "jab").examples] == [True, True]
    assert len(db.action("left", "jab").examples) == 2


def test_load_database_builtin_when_no_path(monkeypatch):
    from motionsplice.data.builtin import database as builtin_database

    db = load_database(None)
    assert isinstance(db, MotionDatabase) and db.locomotion
    # "builtin" dispatches to the same generator (counted, not rebuilt: it is the slow part)
    calls = []
    monkeypatch.setattr(builtin_database, "build_builtin_database", lambda: calls.append(1) or db)
    assert load_database("builtin") is db and calls == [1]


# -- motionsplice info ---------------------------------------------------------------------------


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "motionsplice.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_info_on_a_bvh_clip(cmu_dir):
    run = _cli("info", str(cmu_dir / "16_21.bvh"), "--frames", "1", "313", "--json")
    assert run.returncode == 0, run.stderr
    info = json.loads(run.stdout)
    assert info["joints"] == 31 and info["frames"] == 312 and info["file_frames"] == 313
    assert info["fps"] == 120.0 and info["duration_s"] == pytest.approx(311 / 120, abs=1e-3)
    assert info["unit"].startswith("CMU cgspeed units, guessed from a standing height of 25.6")
    assert 1.3 < info["height_m"] < 1.6 and info["height_from"] == "rest pose (upright)"
    assert 1.3 < info["standing_height_m"] < 1.6 and info["speed_mps"] == pytest.approx(1.71, abs=0.02)
    assert len(info["contacts"]["left"]) == 3 and len(info["contacts"]["right"]) == 3
    text = _cli("info", str(cmu_dir / "131_01.bvh"))
    assert text.returncode == 0 and "renamed to canonical" in text.stdout
    assert "right foot contacts (6)" in text.stdout


def test_info_on_the_manifest(cmu_dir, capsys):
    run = _cli("info", str(MANIFEST), "--root", str(cmu_dir))
    assert run.returncode == 0, run.stderr
    out = run.stdout
    for word in ("cmu-subset", "walk_veer", "start_walk_stop", "punch", "drink", "143_23.bvh@", "(mirrored)"):
        assert word in out

    # the same in-process, as JSON (a second subprocess would only repeat the start-up)
    assert cli.main(["info", str(MANIFEST), "--root", str(cmu_dir), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["actions"]["right"]["punch"]["examples"]) == 4
    assert summary["locomotion"]["run"]["loopable"] is True
    # real capture: four punches whose apexes nearly lie in a plane; one drink has no hull
    assert any(w.startswith("right punch: goal hull is a sliver") for w in summary["warnings"])
    assert any(w.startswith("right drink: no goal hull") for w in summary["warnings"])
    assert summary["locomotion"]["walk"]["splice_speed_mps"] == pytest.approx(2.05, abs=0.02)


def test_info_reports_errors_with_exit_code(tmp_path, capsys):
    run = _cli("info", str(tmp_path / "missing.bvh"))
    assert run.returncode == 1 and "error" in run.stderr and "Traceback" not in run.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n')
    assert cli.main(["info", str(bad)]) == 1
    assert "locomotion" in capsys.readouterr().err


def test_clips_list_the_speed_splices_travel(db):
    """GET /v1/clips' speed is the splice's (at the default 1.75 m character), measured from the
    frames of a plain splice: on CMU the rig stands 1.45 m, so the walk's 1.70 m/s in the
    database is 2.05 m/s in a splice."""
    from motionsplice.data.database import ground_speed_mps
    from motionsplice.method.request import SpliceRequest
    from motionsplice.method.splicer import Splicer
    from motionsplice.server.backend import Backend

    splicer = Splicer(db)
    listed = {c["id"]: c["speed_mps"] for c in Backend(db, splicer).clips_json()["locomotion"]}
    for lid in ("walk", "run"):
        clip = splicer.splice(SpliceRequest(lid, 8.0)).clip
        travelled = ground_speed_mps(clip, loopable=False)  # along the path (the run's loop curves)
        assert listed[lid] == pytest.approx(travelled, rel=0.01), lid
    assert listed["walk"] == pytest.approx(2.05, abs=0.02)


def test_ground_speed_of_a_clip_is_unbiased_by_its_smoothing():
    """A root moving at exactly 1.2 m/s for 3 s is 1.2 m/s (the 0.5 s smoothing shortens the path)."""
    from motionsplice.core.clip import Clip
    from motionsplice.core.skeleton import Skeleton
    from motionsplice.data.database import ground_speed_mps

    t = np.arange(181) / 60.0
    root = np.stack([0.03 * np.sin(2 * np.pi * t), np.full_like(t, 1.0), 1.2 * t], axis=-1)  # with sway
    sk = Skeleton(("root", "a"), np.array([-1, 0]), np.array([[0, 0, 0], [0, 1, 0]], dtype=float))
    clip = Clip(sk, root, np.tile([0.0, 0.0, 0.0, 1.0], (181, 2, 1)), 60.0)
    assert ground_speed_mps(clip, loopable=False) == pytest.approx(1.2, rel=0.005)
