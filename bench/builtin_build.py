"""Build time and content figures of the built-in database.

    .venv/bin/python bench/builtin_build.py [--repeats 5]

Prints the median wall and CPU time of `build_builtin_database()` over the repeats (the
machine is shared: CPU time is the steadier figure; the target is a wall median < 2 s on an
otherwise idle machine), the median time to load the same database from a baked .npz archive
(`motionsplice bake`; it must stay faster than building), and quality figures of one build, and
writes bench/out/builtin_build.json. Apex errors are the palm's (the examples' effector: halfway
from the wrist to the knuckles).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from motionsplice.core import quat
from motionsplice.data.archive import load_database_archive, save_database
from motionsplice.data.builtin.database import action_targets, build_builtin_database
from scipy.spatial import ConvexHull

OUT = Path(__file__).resolve().parent / "out" / "builtin_build.json"
HANDS = ("left", "right")


def timings(repeats: int) -> dict:
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        build_builtin_database()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {
        "repeats": repeats,
        "wall_s": [round(x, 4) for x in wall],
        "cpu_s": [round(x, 4) for x in cpu],
        "median_wall_s": round(statistics.median(wall), 4),
        "median_cpu_s": round(statistics.median(cpu), 4),
        "load_average_1min": os.getloadavg()[0],
    }


def archive_timings(repeats: int) -> dict:
    """Median wall times from a .npz archive baked as `motionsplice bake` does (the database and the
    splicer's precomputation): the database alone; ready to splice (database + Splicer from the
    baked precomputation); and ready to splice computing the Splicer's precomputation at load (what
    a server did before it was baked), alternating in one run; and the file's size."""
    from motionsplice.data.archive import load_archive
    from motionsplice.method.splicer import PRECOMPUTATION_TYPES, Splicer

    def database() -> None:
        load_database_archive(path)

    def ready_baked() -> None:
        db, extras = load_archive(path, PRECOMPUTATION_TYPES)
        assert Splicer(db, precomputed=extras["splicer"]).reused_precomputation

    def ready_computed() -> None:
        Splicer(load_database_archive(path))

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "builtin.npz"
        db = build_builtin_database()
        save_database(db, path, {"splicer": Splicer(db).precomputation()}, PRECOMPUTATION_TYPES)
        runs = {"database": database, "ready_baked": ready_baked, "ready_computed": ready_computed}
        wall: dict[str, list[float]] = {k: [] for k in runs}
        for _ in range(repeats):
            for name, fn in runs.items():
                t0 = time.perf_counter()
                fn()
                wall[name].append(time.perf_counter() - t0)
        size = path.stat().st_size
    median = {k: round(statistics.median(v), 4) for k, v in wall.items()}
    return {
        "wall_s": [round(x, 4) for x in wall["database"]],
        "median_wall_s": median["database"],
        "ready_to_splice_median_s": {
            "baked precomputation": median["ready_baked"],
            "computed": median["ready_computed"],
        },
        "bytes": size,
    }


def palm(db, clip, hand: str) -> np.ndarray:
    """(F, 3) the palm: halfway from the wrist joint to the knuckles, in the wrist's frame."""
    wrist = db.partition.hand(hand)
    knuckles = db.skeleton.children(wrist)[0]
    pos, rot = clip.global_transforms()
    return pos[:, wrist] + quat.rotate(rot[:, wrist], 0.5 * db.skeleton.offsets[knuckles])


def content(db) -> dict:
    sk = db.skeleton
    out: dict = {"clips": {}, "reach_hull_m3": {}, "apex_error_mm_max": 0.0}
    for name, loco in db.locomotion.items():
        clip = loco.clip
        pos = clip.global_positions()
        toe_speed = []
        for side in HANDS:
            mask = loco.contacts.mask(side, clip.num_frames)
            both = mask[1:] & mask[:-1]
            speed = np.linalg.norm(np.diff(pos[:, db.partition.toe(side)], axis=0), axis=-1) * clip.fps
            toe_speed.append(float(speed[both].max()) if both.any() else 0.0)
        shift = clip.root_pos[-1] - clip.root_pos[0]
        looped = np.concatenate([pos[:-1], pos[:3] + shift])
        accel = np.linalg.norm(np.diff(looped, 2, axis=0), axis=-1).max(axis=1)
        period = clip.num_frames - 1
        out["clips"][name] = {
            "frames": clip.num_frames,
            "speed_mps": loco.speed_mps,
            "stance_toe_speed_max_mps": round(max(toe_speed), 6),
            "seam_accel_over_inside_max": round(float(accel[period - 2 : period].max() / accel[: period - 2].max()), 3),
            "pelvis_height_m": [round(float(clip.root_pos[:, 1].min()), 3), round(float(clip.root_pos[:, 1].max()), 3)],
        }
    for hand in HANDS:
        apex = []
        for action, examples in ((k, a.examples) for k, a in db.actions[hand].items()):
            targets = action_targets(hand, action)
            for ex, t in zip(examples, targets, strict=True):
                p = palm(db, ex.clip, hand)[ex.apex_frame]
                out["apex_error_mm_max"] = max(out["apex_error_mm_max"], float(np.linalg.norm(p - t)) * 1000)
                if action == "reach":
                    apex.append(p)
        out["reach_hull_m3"][hand] = round(float(ConvexHull(np.array(apex)).volume), 4)
        out[f"{hand}_examples"] = {k: len(a.examples) for k, a in db.actions[hand].items()}
    trunk = [sk.index(n) for n in ("LowerBack", "Spine", "Spine1")]
    rows = []
    for s in db.two_handed:
        last = s.both.num_frames - 1
        rows.append([quat.to_rotvec(c.local_rot[last, trunk]).ravel() for c in (s.left, s.right, s.both)])
    left, right, both = np.moveaxis(np.array(rows), 1, 0)
    lo, hi = np.minimum(left, right), np.maximum(left, right)
    tol = np.deg2rad(0.5)
    diff = left - right
    w = np.sum(diff * (both - right), axis=0) / np.sum(diff * diff, axis=0)
    residual = both - (w * left + (1 - w) * right)
    out["two_handed"] = {
        "samples": len(db.two_handed),
        "trunk_deg_max": round(float(np.degrees(np.abs(both).max())), 2),
        "between_fraction": round(float(np.mean((both >= lo - tol) & (both <= hi + tol))), 3),
        "per_dof_weight_w1": [round(float(x), 3) for x in w],
        "linear_fit_rms_deg": round(float(np.degrees(np.sqrt(np.mean(residual**2)))), 3),
        "both_rms_deg": round(float(np.degrees(np.sqrt(np.mean(both**2)))), 3),
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    result = {"machine": platform.machine(), "python": platform.python_version()}
    result["build"] = timings(args.repeats)
    result["archive_load"] = archive_timings(args.repeats)
    result["content"] = content(build_builtin_database())
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2))
    b = result["build"]
    print(f"build_builtin_database: median wall {b['median_wall_s']:.3f} s, median CPU {b['median_cpu_s']:.3f} s "
          f"over {b['repeats']} builds (load average {b['load_average_1min']:.1f})")  # fmt: skip
    a = result["archive_load"]
    r = a["ready_to_splice_median_s"]
    print(f"load from a baked .npz ({a['bytes'] / 1e6:.1f} MB): median wall {a['median_wall_s']:.3f} s; "
          f"ready to splice {r['baked precomputation']:.3f} s from its precomputation, "
          f"{r['computed']:.3f} s computing it")  # fmt: skip
    print(json.dumps(result["content"], indent=2))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
