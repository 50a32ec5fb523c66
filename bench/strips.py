"""Film strips of spliced motion, to judge it as an animator does: frame by frame, beside the plain gait.

    .venv/bin/python bench/strips.py [--cases walk_reach_high,...] [--modes default,paper]

For each case (bench/cases below; `naturalness.CASES`) and each splicer mode it writes
`bench/out/strips/<case>_<mode>.png`: two rows of stick figures (side view, then seen from
behind), one column every `--step` frames across the actions, each drawn in the character frame
of its frame with the plain locomotion's pose in light grey underneath, the target as a red
cross and the effector's path in green; and a row of curves over time (the acting arm's elbow
angle, the effector's speed, the trunk's twist against the pelvis and its forward lean, spliced
vs plain) with the action's start, arrival, release and end marked.

`<case>_before.png` (10 cases) are the same strips of the splicer and built-in database as they
were before the natural-splice and realism work (commit 02978f4, run in a worktree of it and
drawn by this module; the wrist was its effector), kept for comparison; nothing refreshes them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

OUT = Path(__file__).resolve().parent / "out" / "strips"
VIEWS = {"side": (2, 1), "front": (0, 1)}


def _colour(name: str) -> str:
    if name.startswith(("Left", "LHip", "LThumb")):
        return "tab:blue"
    if name.startswith(("Right", "RHip", "RThumb")):
        return "tab:red"
    return "0.15"


def draw(ax, skeleton, positions: np.ndarray, view: str, ghost: bool = False) -> None:
    a, b = VIEWS[view]
    for j in range(1, skeleton.num_joints):
        p = skeleton.parents[j]
        colour = "0.82" if ghost else _colour(skeleton.names[j])
        ax.plot(
            [positions[p, a], positions[j, a]],
            [positions[p, b], positions[j, b]],
            color=colour,
            lw=2.2 if ghost else 1.4,
            zorder=1 if ghost else 2,
        )


def to_local(points: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    from motionsplice.core.clip import to_character_frame

    return to_character_frame(points, origin, heading)


def render(name: str, result, plain, splicer, step: int = 6, out: Path = OUT) -> Path:
    """One case's strip (PNG) from a SpliceResult and the plain locomotion of the same request."""
    from motionsplice.core.clip import character_frame

    clip, report = result.clip, result.report
    hands = report["hands"]
    sk = clip.skeleton
    pos = clip.global_positions()
    ghost = plain.global_positions()
    origins, headings = character_frame(plain, splicer.partition)
    starts = [h["start_time_s"] for h in hands.values()] or [0.0]
    ends = [h["end_time_s"] for h in hands.values()] or [clip.duration_s]
    lo = max(0, round((min(starts) - 0.3) * clip.fps))
    hi = min(clip.num_frames - 1, round((max(ends) + 0.3) * clip.fps))
    step = max(step, int(np.ceil((hi - lo + 1) / 16)))  # at most 16 columns over the actions
    frames = np.arange(lo, hi + 1, step)
    fig = plt.figure(figsize=(1.45 * len(frames), 7.6))
    grid = fig.add_gridspec(3, len(frames), height_ratios=[1.25, 1.25, 1.1])
    effectors = {}
    for hand, info in hands.items():
        from motionsplice.method.contact import effector_for

        kind = info["effector"]["kind"]
        effectors[hand] = effector_for(sk, splicer.partition, hand, kind).of_clip(clip)
    for col, f in enumerate(frames):
        o, q = origins[f], headings[f]
        for row, view in enumerate(VIEWS):
            ax = fig.add_subplot(grid[row, col])
            draw(ax, sk, to_local(ghost[f], o, q), view, ghost=True)
            draw(ax, sk, to_local(pos[f], o, q), view)
            a, b = VIEWS[view]
            for hand, info in hands.items():
                path = to_local(effectors[hand][max(lo, f - 20) : f + 1], o, q)
                ax.plot(path[:, a], path[:, b], color="tab:green", lw=0.8, zorder=3)
                if info["target"] is not None:
                    t = to_local(np.asarray(info["target"]), o, q)
                    ax.plot(t[a], t[b], "x", color="red", ms=7, mew=2, zorder=4)
            ax.axhline(0.0, color="0.6", lw=0.6)
            ax.set_xlim(-0.9, 0.9)
            ax.set_ylim(-0.05, 2.0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"{f / clip.fps:.2f} s", fontsize=8)
    ax = fig.add_subplot(grid[2, :])
    _curves(ax, clip, plain, splicer, report, effectors)
    modes = report.get("modes", {})
    shown = ", ".join(f"{k}={v}" for k, v in modes.items() if k in ("trunk", "alignment", "tempo", "transitions"))
    fig.suptitle(
        f"{name} [{shown}]  top: side view (facing right), middle: from behind; grey = plain locomotion, x = target",
        fontsize=9,
    )
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.png"
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path


def _curves(ax, clip, plain, splicer, report, effectors) -> None:
    from motion_stats import chest_pelvis_twist_deg
    from naturalness import elbow_deg, trunk_lean_deg

    t = clip.times_s
    part = splicer.partition
    for hand, info in report["hands"].items():
        colour = "tab:blue" if hand == "left" else "tab:red"
        ax.plot(t, elbow_deg(clip, splicer, hand), color=colour, lw=1.2, label=f"{hand} elbow (deg)")
        ax.plot(t, elbow_deg(plain, splicer, hand), color=colour, lw=0.8, ls=":")
        speed = np.r_[0, np.linalg.norm(np.diff(effectors[hand], axis=0), axis=1) * clip.fps]
        ax.plot(t, 40 * speed, color=colour, lw=0.8, ls="--", label=f"{hand} effector speed (x40 m/s)")
        for key, style in (("start_time_s", "-"), ("end_time_s", "-")):
            ax.axvline(info[key], color=colour, lw=0.6, ls=style, alpha=0.6)
        ax.axvspan(info["hold"]["start_s"], info["hold"]["end_s"], color=colour, alpha=0.12)
    ax.plot(t, 5 * chest_pelvis_twist_deg(clip, part), color="0.3", lw=1.0, label="trunk twist (x5 deg)")
    ax.plot(t, 5 * chest_pelvis_twist_deg(plain, part), color="0.3", lw=0.8, ls=":")
    ax.plot(t, 3 * trunk_lean_deg(clip, splicer), color="tab:olive", lw=1.0, label="trunk lean (x3 deg)")
    ax.plot(t, 3 * trunk_lean_deg(plain, splicer), color="tab:olive", lw=0.8, ls=":")
    ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("s (dotted: plain locomotion; bands: holds)")
    ax.legend(fontsize=7, ncol=4, loc="upper left")


def main() -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from naturalness import CASES, load_splicers, plain_request, run_case

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--modes", default="default,paper")
    parser.add_argument("--step", type=int, default=6)
    args = parser.parse_args()
    splicers = load_splicers(args.modes.split(","))
    for name in args.cases.split(","):
        case = CASES[name]
        for mode in args.modes.split(","):
            splicer = splicers[(case["db"], mode)]
            result = run_case(splicer, case)
            plain = splicer.splice(plain_request(case)).clip
            print(render(f"{name}_{mode}", result, plain, splicer, args.step))


if __name__ == "__main__":
    main()
