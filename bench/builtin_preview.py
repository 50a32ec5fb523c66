"""Contact sheets of the built-in database's generated poses, to check by eye that motion looks human.

    .venv/bin/python bench/builtin_preview.py        # writes bench/out/builtin_*.png

Each panel draws the skeleton as sticks from the side (Z-Y), from the front (X-Y) or from
above (X-Z); the ground is the line y = 0. Locomotion sheets show frames across one cycle
with stance feet marked; action sheets show examples at their apex frames (the palm target as
a red cross) and the palm's path (halfway from the wrist to the knuckles) over the example.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from motionsplice.data.builtin.database import action_targets, build_builtin_database

OUT = Path(__file__).resolve().parent / "out"
VIEWS = {"side": (2, 1), "front": (0, 1), "top": (0, 2)}
LEFT_COLOUR, RIGHT_COLOUR, MID_COLOUR = "tab:blue", "tab:red", "0.2"


def _colour(name: str) -> str:
    if name.startswith(("Left", "LHip", "LThumb")):
        return LEFT_COLOUR
    if name.startswith(("Right", "RHip", "RThumb")):
        return RIGHT_COLOUR
    return MID_COLOUR


def draw_pose(ax, skeleton, positions, ends, view: str, origin=None) -> None:
    """Sticks of one pose (J, 3) plus end sites, projected on the view's two axes."""
    a, b = VIEWS[view]
    p = positions if origin is None else positions - origin
    for j in range(1, skeleton.num_joints):
        q = skeleton.parents[j]
        ax.plot([p[q, a], p[j, a]], [p[q, b], p[j, b]], color=_colour(skeleton.names[j]), lw=1.5)
    for j, e in ends.items():
        e = e if origin is None else e - origin
        ax.plot([p[j, a], e[a]], [p[j, b], e[b]], color=_colour(skeleton.names[j]), lw=1.0)
    ax.set_aspect("equal")


def _frame_ends(clip, frame: int) -> dict:
    return {j: v[frame] for j, v in clip.end_site_positions().items()}


def locomotion_sheet(db, name: str, count: int = 8) -> Path:
    loc = db.locomotion[name]
    clip = loc.clip
    pos = clip.global_positions()
    frames = np.linspace(0, clip.num_frames - 1, count).round().astype(int)
    fig, axes = plt.subplots(2, count, figsize=(2.2 * count, 6.5))
    in_contact = {}
    for foot, ivs in (("left", loc.contacts.left), ("right", loc.contacts.right)):
        mask = np.zeros(clip.num_frames, dtype=bool)
        for a, b in ivs:
            mask[a : b + 1] = True
        in_contact[foot] = mask
    for col, f in enumerate(frames):
        origin = np.array([0.0, 0.0, clip.root_pos[f, 2]])
        origin_front = np.array([0.0, 0.0, 0.0])
        for row, view in enumerate(("side", "front")):
            ax = axes[row, col]
            draw_pose(ax, db.skeleton, pos[f], _frame_ends(clip, f), view, origin if view == "side" else origin_front)
            ax.axhline(0.0, color="0.6", lw=0.8)
            ax.set_xlim(-0.9, 0.9) if view == "side" else ax.set_xlim(-0.6, 0.6)
            ax.set_ylim(-0.05, 1.9)
            ax.set_xticks([])
            ax.set_yticks([])
            stance = "".join(k[0].upper() for k in ("left", "right") if in_contact[k][f])
            if row == 0:
                ax.set_title(f"{name} f{f} [{stance or '-'}]", fontsize=8)
    fig.suptitle(
        f"{name}: one cycle, side (Z-Y, root-relative, facing right) and X-Y (seen from behind); L/R = foot in contact"
    )
    fig.tight_layout()
    out = OUT / f"builtin_{name}.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def action_sheet(db, hand: str, action: str, count: int = 6, views=("side", "front", "top")) -> Path:
    examples = db.actions[hand][action].examples
    targets = action_targets(hand, action)
    picks = np.linspace(0, len(examples) - 1, min(count, len(examples))).round().astype(int)
    hand_j = db.partition.hand(hand)
    knuckles = db.skeleton.children(hand_j)[0]  # the finger base: the palm lies halfway to it
    fig, axes = plt.subplots(len(views), len(picks), figsize=(2.6 * len(picks), 2.6 * len(views)), squeeze=False)
    for col, i in enumerate(picks):
        ex = examples[i]
        pos = ex.clip.global_positions()
        for row, view in enumerate(views):
            ax = axes[row, col]
            a, b = VIEWS[view]
            draw_pose(ax, db.skeleton, pos[ex.apex_frame], _frame_ends(ex.clip, ex.apex_frame), view)
            palm = 0.5 * (pos[:, hand_j] + pos[:, knuckles])
            ax.plot(palm[:, a], palm[:, b], color="tab:green", lw=0.8)
            ax.plot(targets[i, a], targets[i, b], "x", color="red", ms=8)
            if view != "top":
                ax.axhline(0.0, color="0.6", lw=0.8)
                ax.set_ylim(-0.05, 2.1)
            else:
                ax.set_ylim(-0.5, 1.0)
            ax.set_xlim(-1.0, 1.0)
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"{hand} {action} #{i} apex f{ex.apex_frame}", fontsize=8)
    fig.suptitle(f"{hand} {action}: apex poses (side, front, top); green = palm path, x = palm target")
    fig.tight_layout()
    out = OUT / f"builtin_{action}_{hand}.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def timeline_sheet(db, hand: str, action: str, index: int, count: int = 8) -> Path:
    ex = db.actions[hand][action].examples[index]
    clip = ex.clip
    pos = clip.global_positions()
    frames = np.unique(np.concatenate([np.linspace(0, clip.num_frames - 1, count).round(), [ex.apex_frame]]))
    frames = frames.astype(int)
    fig, axes = plt.subplots(2, frames.size, figsize=(2.0 * frames.size, 5.0), squeeze=False)
    for col, f in enumerate(frames):
        for row, view in enumerate(("front", "side")):
            ax = axes[row, col]
            draw_pose(ax, db.skeleton, pos[f], _frame_ends(clip, f), view)
            ax.set_xlim(-1.0, 1.0)
            ax.set_ylim(-0.05, 2.1)
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(f"f{f}{' apex' if f == ex.apex_frame else ''}", fontsize=8)
    fig.suptitle(f"{hand} {action} #{index} over time (front, side)")
    fig.tight_layout()
    out = OUT / f"builtin_{action}_{hand}_{index}_timeline.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def two_handed_sheet(db, count: int = 5) -> Path:
    samples = db.two_handed[:count]
    fig, axes = plt.subplots(3, count, figsize=(2.6 * count, 7.5), squeeze=False)
    for col, s in enumerate(samples):
        for row, (label, clip) in enumerate((("left", s.left), ("right", s.right), ("both", s.both))):
            ax = axes[row, col]
            f = clip.num_frames - 1
            draw_pose(ax, db.skeleton, clip.global_positions()[f], _frame_ends(clip, f), "front")
            ax.set_xlim(-1.0, 1.0)
            ax.set_ylim(-0.05, 2.1)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"sample {col} {label}", fontsize=8)
    fig.suptitle("two-handed samples, last frame, front view: left only / right only / both")
    fig.tight_layout()
    out = OUT / "builtin_two_handed.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def reach_cloud_sheet(db) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for hand, colour in (("left", LEFT_COLOUR), ("right", RIGHT_COLOUR)):
        t = action_targets(hand, "reach")
        for ax, view in zip(axes, ("front", "side", "top"), strict=True):
            a, b = VIEWS[view]
            ax.scatter(t[:, a], t[:, b], s=10, color=colour)
            ax.set_title(view)
            ax.set_aspect("equal")
    rest = db.skeleton.rest_positions()
    for ax, view in zip(axes, ("front", "side", "top"), strict=True):
        a, b = VIEWS[view]
        ax.plot(rest[:, a] * 0, rest[:, b] * 0, ".")
    fig.suptitle("reach apex targets (blue left, red right)")
    out = OUT / "builtin_reach_cloud.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    db = build_builtin_database()
    written = [locomotion_sheet(db, name) for name in ("walk", "run", "idle")]
    for hand in ("left", "right"):
        for action in ("reach", "punch", "knock", "drink"):
            written.append(action_sheet(db, hand, action))
    written.append(timeline_sheet(db, "left", "reach", 9))
    written.append(timeline_sheet(db, "right", "punch", 0))
    written.append(timeline_sheet(db, "left", "drink", 0))
    written.append(two_handed_sheet(db))
    written.append(reach_cloud_sheet(db))
    for path in written:
        print(path)


if __name__ == "__main__":
    main()
