"""examples/studio works on a fresh clone: its clips are written by its script, then it loads.

As a new user would: `python examples/studio/make_clips.py DIR`, then `motionsplice info` and
`motionsplice splice` on examples/studio/studio.toml, pointed at DIR by MOTIONSPLICE_DATA_ROOT
and by --root (the clips land in tmp_path, never in the checkout).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "studio"
MOTIONSPLICE = Path(sys.executable).with_name("motionsplice")


def _run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*args], capture_output=True, text=True, timeout=240, cwd=REPO, env={**os.environ, **(env or {})}
    )


def test_the_studio_example_loads_and_splices_from_a_fresh_clone(tmp_path):
    clips = tmp_path / "clips"
    made = _run(sys.executable, str(EXAMPLE / "make_clips.py"), str(clips))
    assert made.returncode == 0, made.stderr
    assert sorted(p.name for p in (clips / "reach").iterdir()) == [f"reach_{k:02d}.bvh" for k in range(8)]
    info = _run(str(MOTIONSPLICE), "info", str(EXAMPLE / "studio.toml"), "--json",
                env={"MOTIONSPLICE_DATA_ROOT": str(clips)})  # fmt: skip
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert len(report["actions"]["right"]["raise"]["examples"]) == 8
    assert len(report["actions"]["left"]["raise"]["examples"]) == 8  # mirrored
    assert report["locomotion"]["walk"]["units"] == "units = 'cm' (centimetres)"
    assert 1.6 < report["locomotion"]["walk"]["standing_height_m"] < 1.9 and not report["warnings"]
    out = tmp_path / "out.bvh"
    spliced = _run(str(MOTIONSPLICE), "splice", "--data", str(EXAMPLE / "studio.toml"), "--root", str(clips),
                   "--locomotion", "walk", "--right", "raise", "-o", str(out))  # fmt: skip
    assert spliced.returncode == 0, spliced.stderr
    assert json.loads(spliced.stdout)["hands"]["right"]["action"] == "raise" and out.is_file()


def test_without_the_clips_the_error_says_where_it_looked_and_how_to_point_elsewhere(tmp_path):
    run = _run(str(MOTIONSPLICE), "info", str(EXAMPLE / "studio.toml"), "--root", str(tmp_path))
    assert run.returncode == 1
    assert f"clip paths are relative to '{tmp_path}'" in run.stderr and "MOTIONSPLICE_DATA_ROOT" in run.stderr
