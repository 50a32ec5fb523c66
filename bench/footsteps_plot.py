"""Plot foot heights and speeds of the CMU locomotion clips with the detected contacts.

Run:  .venv/bin/python bench/footsteps_plot.py   -> bench/out/footsteps.png, bench/out/footsteps.json

Used to count steps by eye for tests/test_footsteps.py. Clips are at the database rate (60 fps),
T-pose reference frames dropped, joints renamed to canonical names. Also times (medians of
repeated runs) the detector per clip and loading tests/data/cmu_manifest.toml.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from motionsplice.core.body_partition import canonical_joint_names, partition_skeleton
from motionsplice.core.bvh import CMU_UNIT_M, load_bvh
from motionsplice.core.footsteps import detect_foot_contacts, foot_signals
from motionsplice.data.manifest import load_manifest

HERE = Path(__file__).resolve().parent
CMU_DIR = Path(os.environ.get("MOTIONSPLICE_CMU_DIR", HERE.parents[1] / "shared" / "mocap" / "cmu"))
# file -> first motion frame (frame 0 of these files is a T-pose reference)
CLIPS = {"16_21": 1, "16_11": 0, "16_35": 1, "131_01": 0}
MANIFEST = HERE.parent / "tests" / "data" / "cmu_manifest.toml"


def median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> int:
    fig, axes = plt.subplots(2 * len(CLIPS), 1, figsize=(14, 4.2 * len(CLIPS)), sharex=False)
    summary = {}
    for row, (name, first) in enumerate(CLIPS.items()):
        clip = load_bvh(CMU_DIR / f"{name}.bvh", scale=CMU_UNIT_M).slice(first)
        clip = clip.with_(skeleton=canonical_joint_names(clip.skeleton)).resample(60.0)
        part = partition_skeleton(clip.skeleton)
        contacts = detect_foot_contacts(clip, part)
        detect_ms = 1e3 * median_s(lambda c=clip, p=part: detect_foot_contacts(c, p), 7)
        summary[name] = {"frames": clip.num_frames, "detect_ms_median": round(detect_ms, 3), **contacts.to_dict()}
        t = clip.times_s
        ax_h, ax_v = axes[2 * row], axes[2 * row + 1]
        for side, color in (("left", "tab:blue"), ("right", "tab:red")):
            sig = foot_signals(clip, part, side)
            ax_h.plot(t, sig["foot_height_m"], color=color, label=f"{side} ankle")
            ax_h.plot(t, sig["toe_height_m"], color=color, ls=":", label=f"{side} toe")
            ax_v.plot(t, sig["foot_speed_mps"], color=color, label=f"{side} ankle")
            ax_v.plot(t, sig["toe_speed_mps"], color=color, ls=":", label=f"{side} toe")
            base = 0.0 if side == "left" else -0.03
            for i, (a, b) in enumerate(contacts.side(side)):
                ax_h.plot([t[a], t[b]], [base, base], color=color, lw=6, solid_capstyle="butt")
                ax_h.text(t[a], base - 0.025, f"{side[0].upper()}{i + 1}", color=color, fontsize=8)
        ax_h.set_title(f"{name}: {contacts.count('left')} left + {contacts.count('right')} right contacts (60 fps)")
        ax_h.set_ylabel("height (m)")
        ax_h.set_ylim(-0.07, 0.45)
        ax_v.set_ylabel("speed (m/s)")
        ax_v.set_ylim(0, 6)
        ax_h.set_xticks(np.arange(0, t[-1] + 0.01, 0.25), minor=True)
        ax_h.grid(True, which="both", alpha=0.3)
        ax_v.grid(True, alpha=0.3)
        ax_h.legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    out = HERE / "out"
    out.mkdir(exist_ok=True)
    fig.savefig(out / "footsteps.png", dpi=70)
    manifest_s = median_s(lambda: load_manifest(MANIFEST, root=CMU_DIR), 3)
    report = {"clips": summary, "load_manifest_s_median": round(manifest_s, 3)}
    (out / "footsteps.json").write_text(json.dumps(report, indent=1))
    for name, s in summary.items():
        print(
            f"{name}: {len(s['left'])} left, {len(s['right'])} right contacts "
            f"(detector {s['detect_ms_median']:.2f} ms for {s['frames']} frames): L {s['left']} R {s['right']}"
        )
    print(f"load_manifest(cmu_manifest.toml): {manifest_s:.2f} s (median of 3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
