"""Blender's own BVH importer reads an exported splice back as the splice's frames (issue 9 item 5).

Where `blender` is on PATH (Debian: `apt-get install blender`, 3.4; `make test` does not install
it, and the test skips without it): a splice is exported with `motionsplice splice --units m|cm
-o`, imported in background Blender by examples/blender_import_bvh.py (Blender's importer, with
the scale docs/bvh.md gives and `update_scene_fps`; the script works around Debian 3.4's 'rU' bug
without touching Blender's files), and the imported armature's bone heads, which are the joints,
are read back at every frame and compared with the splice's own `clip.global_positions()`.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
IMPORT_SCRIPT = REPO / "examples" / "blender_import_bvh.py"
BLENDER = shutil.which("blender")
SPLICE_ARGS = ["--locomotion", "walk", "--duration", "3", "--left", "reach:0.55,1.3,2.0", "--right", "drink"]
# Measured with Debian's Blender 3.4.1: at most 1.0e-6 m over 31 joints x 181 frames, in both units.
# Blender keeps poses in float32, whose step at 4 m (the walk's farthest point) is 4.8e-7 m, and a
# joint is the product of ten or so float32 transforms. 1e-5 m leaves ten times the measured
# spread; what a wrong import does is far larger: a frame late is 2 cm at walking speed, a unit
# off is a factor of 100, a swapped axis or rotation order is metres or centimetres.
TOL_M = 1e-5

pytestmark = pytest.mark.skipif(BLENDER is None, reason="blender not installed (optional: apt-get install blender)")

# Run after the import script: the imported armature's bone heads in world space, every frame.
DUMP = """
import json, bpy
scene = bpy.context.scene
armature = next(ob for ob in scene.objects if ob.type == "ARMATURE")
frames = []
for frame in range(scene.frame_start, scene.frame_end + 1):
    scene.frame_set(frame)
    frames.append({{bone.name: list(armature.matrix_world @ bone.head) for bone in armature.pose.bones}})
with open({out!r}, "w") as f:
    json.dump({{"version": bpy.app.version_string, "fps": scene.render.fps, "fps_base": scene.render.fps_base,
               "frame_start": scene.frame_start, "frames": frames}}, f)
"""


@pytest.fixture(scope="module")
def splice():
    """The splice the CLI exports (a splice is a deterministic function of its request)."""
    from motionsplice.cli import build_parser, splice_request_from_args
    from motionsplice.data.sources import load_database
    from motionsplice.method.splicer import Splicer

    request = splice_request_from_args(build_parser().parse_args(["splice", *SPLICE_ARGS]))
    return Splicer(load_database()).splice(request).clip


def blender_import(bvh: Path, units: str, folder: Path) -> dict:
    dump, out = folder / "dump.py", folder / "imported.json"
    dump.write_text(DUMP.format(out=str(out)))
    cmd = [BLENDER, "-b", "--factory-startup", "--python-exit-code", "1"]
    cmd += ["--python", str(IMPORT_SCRIPT), "--python", str(dump), "--", str(bvh), "--units", units]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and out.is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(out.read_text())


@pytest.mark.parametrize("units", ["m", "cm"])
def test_blender_imports_the_exported_splice_as_its_frames(splice, units, tmp_path, capsys):
    from motionsplice.cli import main

    bvh = tmp_path / f"splice_{units}.bvh"
    assert main(["splice", *SPLICE_ARGS, "--units", units, "-o", str(bvh)]) == 0
    capsys.readouterr()  # the report the command printed
    imported = blender_import(bvh, units, tmp_path)

    assert (imported["fps"], imported["fps_base"]) == (60, 1.0)  # update_scene_fps: not Blender's 24
    names = splice.skeleton.names
    assert len(imported["frames"]) == splice.num_frames and imported["frame_start"] == 1
    blender = np.array([[frame[name] for name in names] for frame in imported["frames"]])  # (F, J, 3)
    # The importer's default axes (forward -Z, up Y) turn the file's Y-up, +Z-forward space into
    # Blender's Z up: Blender (x, y, z) = file (x, -z, y).
    ours = np.stack([blender[..., 0], blender[..., 2], -blender[..., 1]], axis=-1)
    error = np.linalg.norm(ours - splice.global_positions(), axis=-1)
    assert error.max() < TOL_M, f"Blender {imported['version']}: joints off by up to {error.max():.2e} m"
