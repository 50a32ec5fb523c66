"""Strips of the built-in motion next to real CMU capture, to judge by eye whether it reads as a person.

    .venv/bin/python bench/side_by_side.py      # writes bench/out/side_by_side_*.png

Each sheet has one row per clip: built-in above, CMU below, the same number of frames spread
over the same event (a gait cycle from a left foot strike to the next; the idle's and the
standing frames' whole span; a reach / punch / drink from its onset to its return), drawn as
sticks from the side (root-relative, facing right) and, on a second sheet half, from the front.
The CMU clips are drawn as captured (their rig is smaller: about 1.45 m in its rest pose).
The idle is compared with the quiet standing at the start of CMU 131_01 (its end is the stop,
still settling).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import motion_stats as ms
import numpy as np
from builtin_preview import draw_pose
from motionsplice import Clip, detect_foot_contacts, load_database, partition_skeleton
from realism import load_cmu

OUT = Path(__file__).resolve().parent / "out"
GROUND = "0.6"


def gait_window(clip: Clip) -> tuple[int, int]:
    """First left-strike-to-left-strike cycle of a (looped or captured) walk or run."""
    part = partition_skeleton(clip.skeleton)
    strikes = ms.foot_strike_frames(detect_foot_contacts(clip, part))["left"]
    cycles = ms.gait_cycles(strikes)
    return cycles[0] if cycles else (0, clip.num_frames - 1)


def strip(axes_side, axes_front, clip: Clip, first: int, last: int, label: str, facing_yaw: float = 0.0) -> None:
    """One row of frames first..last: side view root-relative (forward = +x on paper) and front view."""
    part = partition_skeleton(clip.skeleton)
    pos = clip.global_positions()
    ends = clip.end_site_positions()
    frames = np.linspace(first, last, len(axes_side)).round().astype(int)
    # the direction of travel (or facing) as the paper's +x, so every clip is seen from its left
    heading = ms.heading_rad(clip, part)
    for k, (ax_s, ax_f, f) in enumerate(zip(axes_side, axes_front, frames, strict=True)):
        yaw = heading[f] if facing_yaw is None else facing_yaw
        c, s = np.cos(yaw), np.sin(yaw)
        # rotate the world so the heading points along +Z, then shift the root to the origin
        rot = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
        origin = pos[f, 0] * np.array([1.0, 0.0, 1.0])
        local = (pos[f] - origin) @ rot
        local_ends = {j: (v[f] - origin) @ rot for j, v in ends.items()}
        floor = min(local[:, 1].min(), min(v[1] for v in local_ends.values()))
        if clip.skeleton.height() < 1.6:  # CMU: put its lowest point on the drawn floor
            local[:, 1] -= min(floor, 0.0) if floor < 0 else 0.0
        draw_pose(ax_s, clip.skeleton, local, local_ends, "side")
        draw_pose(ax_f, clip.skeleton, local, local_ends, "front")
        for ax in (ax_s, ax_f):
            ax.axhline(0.0, color=GROUND, lw=0.8)
            ax.set_ylim(-0.03, 1.85)
            ax.set_xlim(-0.65, 0.65)
            ax.set_xticks([])
            ax.set_yticks([])
        ax_s.set_title(f"{label} f{f}" if k == 0 else f"f{f}", fontsize=7)


def sheet(rows: list[tuple[str, Clip, int, int, float | None]], name: str, count: int = 8) -> Path:
    """rows: (label, clip, first, last, facing yaw or None = follow the pelvis heading)."""
    fig, axes = plt.subplots(2 * len(rows), count, figsize=(2.1 * count, 2.9 * 2 * len(rows)), squeeze=False)
    for r, (label, clip, first, last, yaw) in enumerate(rows):
        strip(axes[2 * r], axes[2 * r + 1], clip, first, last, label, yaw)
        axes[2 * r, 0].set_ylabel("side", fontsize=8)
        axes[2 * r + 1, 0].set_ylabel("front", fontsize=8)
    fig.suptitle(f"{name}: built-in (top pair) vs CMU capture (bottom pair); side views face right", fontsize=10)
    fig.tight_layout()
    out = OUT / f"side_by_side_{name}.png"
    fig.savefig(out, dpi=64)
    plt.close(fig)
    return out


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    db = load_database(None)
    written = []
    for gait, cmu_name in (("walk", "16_21"), ("run", "16_35")):
        loco = db.locomotion[gait]
        looped = loco.clip.loop_to(3 * loco.clip.duration_s, db.partition)
        a, b = gait_window(looped)
        cmu = load_cmu(cmu_name)
        c, d = gait_window(cmu)
        written.append(sheet([(f"built-in {gait}", looped, a, b, None), (f"CMU {cmu_name}", cmu, c, d, None)], gait))
    idle = db.locomotion["idle"].clip
    standing = load_cmu("131_01")
    runs = ms.mask_runs(ms.standing_frames(standing))
    first, last = (int(v) for v in runs[0])  # the quiet start (the end is the stop, still settling)
    rows = [("built-in idle", idle, 0, idle.num_frames - 1, 0.0), ("CMU 131_01 standing", standing, first, last, None)]
    written.append(sheet(rows, "idle"))
    reach = db.actions["right"]["reach"].examples
    punch = load_cmu("143_23")
    part = partition_skeleton(punch.skeleton)
    apex = ms.action_apex_frames(punch, part, "right", "punch")
    bounds = ms.example_bounds(ms.wrist_speed(punch, part.hand("right")), apex, punch.fps)
    drink = load_cmu("79_38")
    rows = [(f"built-in right reach #{i}", reach[i].clip, 0, reach[i].clip.num_frames - 1, 0.0) for i in (3, 40)]
    rows.append(("CMU 143_23 right punch", punch, bounds[1][0], bounds[1][1] - 1, None))
    written.append(sheet(rows, "reach"))
    rows = [
        ("built-in right punch", db.actions["right"]["punch"].examples[0].clip, 0, None, 0.0),
        ("CMU 143_23 right punch", punch, bounds[2][0], bounds[2][1] - 1, None),
        ("built-in right drink", db.actions["right"]["drink"].examples[0].clip, 0, None, 0.0),
        ("CMU 79_38 drink", drink, 16, 240, None),
    ]
    rows = [(lab, c, a, c.num_frames - 1 if b is None else b, y) for lab, c, a, b, y in rows]
    written.append(sheet(rows, "actions"))
    for path in written:
        print(path.relative_to(OUT.parent.parent))
    return 0


if __name__ == "__main__":
    sys.exit(main())
