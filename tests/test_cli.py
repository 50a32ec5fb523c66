"""The command line: `motionsplice splice`, `info`, `serve`, `bake` (subprocesses and in-process)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.bvh import load_bvh

REPO = Path(__file__).resolve().parents[1]
CONTACT_TOL_M = 0.02


def test_cli_splice_writes_bvh_and_prints_the_report(tmp_path):
    out = tmp_path / "walk_reach.bvh"
    env = {**os.environ, "PYTHONPATH": str(REPO / "service")}
    cmd = [sys.executable, "-m", "motionsplice.cli", "splice", "--locomotion", "walk", "--duration", "3"]
    cmd += ["--left", "reach:0.6,1.36,2.0", "--right", "drink", "--units", "cm", "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["hands"]["left"]["contact_error_m"] < CONTACT_TOL_M
    assert report["bvh"]["units"] == "cm"
    clip = load_bvh(out, scale=0.01)  # centimetres back to metres
    assert clip.num_frames == report["frame_count"] and clip.fps == pytest.approx(60.0)
    info = report["hands"]["left"]
    frame = round(info["contact_time_s"] * 60)
    pos, rot = clip.global_transforms()
    joint = clip.skeleton.index(info["effector"]["joint"])  # the palm: the report says where it is
    palm = pos[frame, joint] + quat.rotate(rot[frame, joint], np.asarray(info["effector"]["offset_m"]))
    assert np.linalg.norm(palm - [0.6, 1.36, 2.0]) < CONTACT_TOL_M + 1e-3  # 6-decimal BVH rounding


def test_cli_splice_on_a_manifest_and_its_errors(cmu_dir, tmp_path, capsys):
    from motionsplice.cli import main, parse_hand_spec

    manifest = str(REPO / "tests" / "data" / "cmu_manifest.toml")
    args = ["splice", "--data", manifest, "--root", str(cmu_dir), "--locomotion", "run", "--duration", "2"]
    out = tmp_path / "run.bvh"
    assert main([*args, "--right", "drink", "--height", "1.6", "-o", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["hands"]["right"]["action"] == "drink" and report["height_m"] == 1.6
    assert load_bvh(out, scale=1.0).skeleton.height() == pytest.approx(1.6, abs=1e-5)
    assert main([*args[:-4], "--locomotion", "fly"]) == 1
    assert "unknown locomotion 'fly'" in capsys.readouterr().err
    assert main([*args, "--left", "punch:1,2"]) == 1
    assert "3 numbers" in capsys.readouterr().err
    task = parse_hand_spec("reach:0.5,1.2,2.0@1.25", "left")
    assert (task.action, list(task.target), task.contact_time_s) == ("reach", [0.5, 1.2, 2.0], 1.25)


def test_cli_unreachable_target_says_how_to_clamp(capsys):
    from motionsplice.cli import main

    assert main(["splice", "--locomotion", "walk", "--duration", "3", "--left", "reach:0.6,3.3,2.0"]) == 1
    err = capsys.readouterr().err
    assert "outside the left hand's action space" in err and "--clamp" in err and "on_unreachable" not in err
    assert main(["splice", "--locomotion", "walk", "--duration", "3", "--left", "reach:0.6,3.3,2.0", "--clamp"]) == 0
    info = json.loads(capsys.readouterr().out)["hands"]["left"]
    assert info["reachable"] is False and info["contact_error_m"] > 1.0  # honest: far from what was asked
