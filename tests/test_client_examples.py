"""The examples in examples/, run as scripts (subprocess) against the real live server."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core.bvh import load_bvh
from motionsplice_client import HandTask, SpliceClient, SpliceRequest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DEFAULT_TARGET = (0.45, 1.3, 2.6)  # the examples' default left-hand target


def run_example(name: str, *args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


@pytest.fixture(scope="module")
def rest_report(live_server):
    request = SpliceRequest("walk", 4.0, left=HandTask("reach", DEFAULT_TARGET), on_unreachable="clamp")
    with SpliceClient(live_server.base_url) as c:
        return c.splice(request, include_frames=True)


def test_walk_and_reach_prints_the_report(live_server, rest_report):
    out = run_example("walk_and_reach.py", "--url", live_server.base_url)
    assert out.returncode == 0, out.stderr
    assert f"id: {rest_report.id}" in out.stdout  # same request, same deterministic id
    printed = json.loads(out.stdout[out.stdout.index("{") :])
    assert printed["frame_count"] == rest_report.frame_count
    assert printed["hands"]["left"]["contact_time_s"] == pytest.approx(rest_report.hands["left"].contact_time_s)


def test_walk_and_reach_reports_an_unreachable_server(tmp_path):
    out = run_example("walk_and_reach.py", "--url", "http://127.0.0.1:9")
    assert out.returncode == 1 and "splice failed" in out.stderr


def test_record_stream_bvh_writes_the_stream(live_server, rest_report, tmp_path):
    path = tmp_path / "rec.bvh"
    out = run_example("record_stream_bvh.py", "--url", live_server.base_url, "--out", str(path))
    assert out.returncode == 0, out.stderr
    assert f"wrote {rest_report.frame_count} frames" in out.stdout
    clip = load_bvh(path, scale=0.01)  # written in centimetres
    world = np.stack([f.positions for f in rest_report.frames])
    assert clip.num_frames == len(world)
    err = np.abs(clip.global_positions() - world).max()
    assert err < 1e-3, f"recorded BVH differs from the splice by {err:.2e} m"


def test_play_with_pose_player_hits_the_target_at_contact(live_server):
    out = run_example("play_with_pose_player.py", "--url", live_server.base_url, "--hz", "144")
    assert out.returncode == 0, out.stderr
    distance = float(re.search(r"distance_at_contact_m=([0-9.]+)", out.stdout).group(1))
    server = float(re.search(r"server measured ([0-9.]+) cm", out.stdout).group(1)) / 100
    # Sampled at 144 Hz between received frames: within 2 cm of the server's own measurement.
    assert abs(distance - server) < 0.02, out.stdout
    assert distance < 0.1, out.stdout


def test_examples_pass_the_api_key(secured_server, tmp_path):
    denied = run_example("walk_and_reach.py", "--url", secured_server.base_url)
    assert denied.returncode == 1 and "unauthorized" in denied.stderr
    path = tmp_path / "secured.bvh"
    key = secured_server.api_key
    out = run_example("record_stream_bvh.py", "--url", secured_server.base_url, "--api-key", key, "--out", str(path))
    assert out.returncode == 0, out.stderr
    assert load_bvh(path, scale=0.01).num_frames > 0
