"""How human does the built-in generated motion database look next to real capture?

Run:  .venv/bin/python bench/realism.py   -> table on stdout, bench/out/realism.json, bench/out/realism.png

Measures the built-in database (`load_database(None)`) and CMU clips side by side in one run,
with the statistics of `motion_stats.py` (each defined in its docstring):

- locomotion: built-in walk vs CMU walks 16_21 and 16_11; built-in run vs CMU run 16_35.
  Built-in cycles are measured as the database gives them: the closed cycle repeated three
  times by concatenating frames (`motion_stats.repeat_cycle`, nothing blended), so that every
  event window, contact and footprint lies inside the clip, the seams included (the three
  repetitions are identical: a percentile over them is that of the cycle played on and on);
  ranges and spreads of per-frame signals are taken over the middle repetition, where the
  one-stride window of the direction of travel is centred. CMU clips are measured over their
  own frames.
  Rows marked "(loop_to)" measure the built-in cycles as the service plays them, looped by
  `Clip.loop_to` (which blends the seam).
- idle: built-in idle vs the standing frames at the start and end of CMU 131_01.
- actions: built-in reaches vs the CMU punches (143_23) and the drink (79_38), segmented around
  their apexes (the CMU subset has no reach); built-in punches vs the CMU punches; built-in
  drinks vs the CMU drink.

Verdict, as the issue states it: each built-in statistic within the range spanned by the CMU
clips, or within 25% of the nearest CMU value (for toe slide, less than capture passes too).
A statistic with a left and a right built-in value passes only if both do. Built-in action
values are medians over the examples of both hands; the CMU values are the single examples.
One exception to the rule, where it cannot apply: the hold at the apex is exactly 0 s in every
CMU example (punches and the drink never stay slow), so 25% of the nearest value is no
tolerance at all; the hold passes within an absolute 0.1 s of capture's range instead (a
short natural dwell, not a frozen apex; the old built-in reaches held 0.38 s, drinks 1.28 s).

Beyond the issue's table, rows that guard what it asks for: the loading response's knee
flexion (the peak in the first 40% of each stance); for punches, how far the pelvis and the
chest turn and how much the trunk bends from the onset to the apex (a punch turns, it does
not bow); for the drink, how far the trunk comes forward to meet the bottle.

CMU clips: scale 0.056444 m per unit, canonical joint names, the T-pose reference frame 0
dropped where the CMU README says so, resampled to 60 fps (the database rate), measured whole.

Against the issue's table: its built-in values are those of the cycles looped by Clip.loop_to
(the "(loop_to)" rows reproduce its 0.6 deg knee difference, 9.8 cm run step width and 9,278
deg/s² walk strike), and its CMU values are those of the CMU manifest's single trimmed loop
cycles (tests/data/cmu_manifest.toml: 16_11 only frames 180-342, the turn). The same
definitions on those cycles give its 16_21 / 16_11 / 16_35 numbers (pelvis yaw 12.8 / 3.8 / 7.1,
knee difference 2.5 / 8.8 / 0.6, twist 21-22 / 8.5-18 / 5-8); whole clips span more, so the CMU
ranges here are wider than the issue's.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import motion_stats as ms
import numpy as np
from motionsplice import (
    BodyPartition,
    Clip,
    FootContacts,
    canonical_joint_names,
    detect_foot_contacts,
    load_bvh,
    load_database,
    partition_skeleton,
)

HERE = Path(__file__).resolve().parent
OUT_JSON = HERE / "out" / "realism.json"
OUT_PNG = HERE / "out" / "realism.png"
CMU_DIR = Path(os.environ.get("MOTIONSPLICE_CMU_DIR", HERE.parents[1] / "shared" / "mocap" / "cmu"))
CMU_UNIT_M = 0.056444
FPS = 60.0
# file -> first motion frame (frame 0 of these files is the converter's T-pose reference)
CMU_FIRST_FRAME = {"16_21": 1, "16_11": 0, "16_35": 1, "131_01": 0, "143_23": 1, "79_38": 1}
CMU_GAITS = {"walk": ("16_21", "16_11"), "run": ("16_35",)}
TOLERANCE = 0.25  # "within 25% of the nearest CMU value"
HOLD_TOLERANCE_S = 0.1  # the hold's absolute tolerance: capture's hold is exactly 0 (module docstring)
EVENT_WINDOW_S = 0.1  # "at toe-off" / "at foot strike": frames within +-0.1 s of the event
BUILTIN_ACTIONS = ("reach", "punch", "drink", "knock")
CMU_ACTIONS = {"punch": ("143_23", "punch"), "drink": ("79_38", "drink")}  # kind -> (file, apex kind)
# built-in action kind -> the CMU example kinds it is compared with
ACTION_REFERENCE = {"reach": ("punch", "drink"), "punch": ("punch",), "drink": ("drink",)}


# == inputs ===================================================================================


class Database(Protocol):
    """What this benchmark reads of the `MotionDatabase` that `load_database(None)` builds."""

    partition: BodyPartition
    locomotion: dict  # id -> .clip (one closed cycle), .contacts
    actions: dict  # hand -> action id -> .examples (each .clip, .apex_frame)


@dataclass
class Locomotion:
    """A locomotion clip ready to measure: the clip, its contacts, its stride and loop seam."""

    label: str
    clip: Clip
    contacts: FootContacts
    partition: BodyPartition
    stride: int  # frames per gait cycle
    seam: int | None  # frame of a loop seam inside the clip (built-in cycles)
    frames: slice  # frames whose per-frame values are summarised (ranges, spreads)


def load_cmu(name: str) -> Clip:
    clip = load_bvh(CMU_DIR / f"{name}.bvh", scale=CMU_UNIT_M).slice(CMU_FIRST_FRAME[name])
    return clip.with_(skeleton=canonical_joint_names(clip.skeleton)).resample(FPS)


def builtin_locomotion(db: Database, loco_id: str, service_loop: bool = False) -> Locomotion:
    """The database's closed cycle played three times (seams at frames period and 2 period)."""
    loco = db.locomotion[loco_id]
    period = loco.clip.num_frames - 1
    if service_loop:
        clip = loco.clip.loop_to(3 * period / loco.clip.fps, db.partition)
    else:
        clip = ms.repeat_cycle(loco.clip, db.partition, 3)
    contacts = ms.repeat_contacts(loco.contacts, period, 3)
    label = f"{loco_id} (loop_to)" if service_loop else loco_id
    return Locomotion(label, clip, contacts, db.partition, period, period, slice(period, 2 * period))


def cmu_locomotion(name: str, clip: Clip) -> Locomotion:
    part = partition_skeleton(clip.skeleton)
    contacts = detect_foot_contacts(clip, part)
    stride = ms.stride_frames(contacts, clip.num_frames)
    return Locomotion(name, clip, contacts, part, stride, None, slice(None))


# == measurements =============================================================================


def side_ranges(signal: np.ndarray) -> dict[str, dict[str, float]]:
    return {side: ms.value_range(signal[:, k]) for k, side in enumerate(ms.SIDES)}


def median_or_nan(values: np.ndarray) -> float:
    return float(np.median(values)) if len(values) else math.nan


def measure_locomotion(loco: Locomotion) -> dict:
    """Every locomotion statistic of one clip (per side where it has sides)."""
    clip, part, contacts, frames = loco.clip, loco.partition, loco.contacts, loco.frames
    toe_offs = ms.toe_off_frames(contacts, clip.num_frames)
    early = ms.early_stance_knee_deg(clip, part, contacts)
    strikes = ms.foot_strike_frames(contacts)
    slides = ms.toe_slide_cm(clip, part, contacts)
    widths = ms.step_widths_cm(clip, part, contacts)
    knee = ms.knee_flexion_deg(clip, part)
    out = {
        "frames": clip.num_frames,
        "stride_frames": loco.stride,
        "shoulder_swing_deg": side_ranges(ms.shoulder_sagittal_angle_deg(clip, part)[frames]),
        "shoulder_swing_chest_frame_deg": side_ranges(ms.shoulder_sagittal_angle_deg(clip, part, "chest")[frames]),
        "elbow_flexion_deg": side_ranges(ms.elbow_flexion_deg(clip, part)[frames]),
        "knee_peak_deg": {side: float(knee[:, k].max()) for k, side in enumerate(ms.SIDES)},
        "knee_peak_difference_deg": ms.peak_knee_flexion_difference_deg(clip, part),
        "knee_early_stance_deg": {side: median_or_nan(v) for side, v in early.items()},
        "ankle_acc_toe_off_p99_deg_s2": ms.ankle_acceleration_p99_deg_s2(clip, part, toe_offs, EVENT_WINDOW_S),
        "ankle_acc_strike_p99_deg_s2": ms.ankle_acceleration_p99_deg_s2(clip, part, strikes, EVENT_WINDOW_S),
        "forearm_wrist_twist_deg": side_ranges(ms.forearm_wrist_twist_deg(clip, part)[frames]),
        "pelvis_yaw_deg": ms.value_range(ms.pelvis_yaw_deg(clip, part, loco.stride)[frames]),
        "chest_twist_std_deg": float(np.std(ms.chest_pelvis_twist_deg(clip, part)[frames])),
        "step_width_cm": {side: median_or_nan(v) for side, v in widths.items()},
        "toe_slide_cm": {side: median_or_nan(v) for side, v in slides.items()},
        "foot_sink_cm": ms.foot_sink_cm(clip, part, contacts),
        "per_event": {
            "toe_off_frames": {side: v.tolist() for side, v in toe_offs.items()},
            "strike_frames": {side: v.tolist() for side, v in strikes.items()},
            "step_widths_cm": {side: v.tolist() for side, v in widths.items()},
            "toe_slides_cm": {side: v.tolist() for side, v in slides.items()},
        },
        "contacts": {"left": contacts.left.tolist(), "right": contacts.right.tolist()},
    }
    if loco.seam is not None:
        out["seam_ratio"] = ms.seam_ratio(clip, part, loco.seam)
    else:
        ratios = ms.acceleration_over_median(clip, part)
        out["seam_ratio"] = {"p1": float(np.percentile(ratios, 1)), "p99": float(np.percentile(ratios, 99))}
    return out


def measure_idle(db: Database, standing_clip: Clip) -> dict:
    """Upper-body median joint speed and seam of the built-in idle vs CMU 131_01's standing frames."""
    idle = db.locomotion["idle"].clip
    looped = ms.repeat_cycle(idle, db.partition, 3)
    part = partition_skeleton(standing_clip.skeleton)
    standing = ms.standing_frames(standing_clip)
    acc = ms.upper_body_acceleration_deg_s2(standing_clip, part)
    interior = standing & np.isfinite(acc)
    ratios = acc[interior] / np.median(acc[interior])
    upper_builtin = ms.upper_body_joints(idle.skeleton, db.partition)
    upper_cmu = ms.upper_body_joints(standing_clip.skeleton, part)
    return {
        "builtin": {
            "upper_body_median_speed_deg_s": ms.median_joint_speed_deg_s(idle, upper_builtin),
            "seam_ratio": ms.seam_ratio(looped, db.partition, idle.num_frames - 1),
        },
        "cmu_131_01_standing": {
            "frames": ms.mask_runs(standing).tolist(),
            "upper_body_median_speed_deg_s": ms.median_joint_speed_deg_s(standing_clip, upper_cmu, standing),
            "seam_ratio": {"p1": float(np.percentile(ratios, 1)), "p99": float(np.percentile(ratios, 99))},
        },
    }


def profile_dict(profile: ms.WristProfile, **extra) -> dict:
    return {**extra, **asdict(profile)}


def measure_builtin_actions(db: Database) -> dict[str, list[dict]]:
    """Wrist speed profile of every built-in example, per kind (both hands)."""
    out: dict[str, list[dict]] = {}
    for kind in BUILTIN_ACTIONS:
        rows = []
        for hand in ms.SIDES:
            for i, ex in enumerate(db.actions[hand][kind].examples):
                profile = ms.wrist_speed_profile(ex.clip, db.partition.hand(hand), ex.apex_frame)
                turns = ms.apex_turns_deg(ex.clip, db.partition, profile.onset, int(ex.apex_frame))
                rows.append(profile_dict(profile, hand=hand, example=i, apex_frame=int(ex.apex_frame), **turns))
        out[kind] = rows
    return out


def measure_cmu_actions(clips: dict[str, Clip]) -> dict[str, list[dict]]:
    """Wrist speed profile of every CMU apex (both hands), each example segmented around its apex."""
    out: dict[str, list[dict]] = {}
    for kind, (name, apex_kind) in CMU_ACTIONS.items():
        clip = clips[name]
        part = partition_skeleton(clip.skeleton)
        rows = []
        for hand in ms.SIDES:
            wrist = part.hand(hand)
            apexes = ms.action_apex_frames(clip, part, hand, apex_kind)
            bounds = ms.example_bounds(ms.wrist_speed(clip, wrist), apexes, FPS)
            for apex, (first, stop) in zip(apexes, bounds, strict=True):
                profile = ms.wrist_speed_profile(clip, wrist, int(apex), first, stop)
                turns = ms.apex_turns_deg(clip, part, profile.onset, int(apex))
                rows.append(
                    profile_dict(profile, clip=name, hand=hand, apex_frame=int(apex), first=first, stop=stop, **turns)
                )
        out[kind] = rows
    return out


# == comparison rows and verdicts ===============================================================


@dataclass
class Row:
    """One statistic of one built-in clip against the CMU values that apply."""

    statistic: str
    group: str  # the built-in clip or action kind ("walk", "run (loop_to)", "idle", "reach", ...)
    builtin: dict[str, float]  # label ("L", "R", "" or "median") -> value
    cmu: dict[str, float]  # label ("16_21 L", "143_23 R@70", ...) -> value
    less_is_fine: bool = False
    detail: str = ""  # e.g. the built-in swing's min..max
    absolute: float = 0.0  # an absolute tolerance, for a statistic whose capture value is exactly 0

    @property
    def cmu_range(self) -> tuple[float, float]:
        values = [v for v in self.cmu.values() if math.isfinite(v)]
        return (min(values), max(values)) if values else (math.nan, math.nan)

    @property
    def passed(self) -> bool:
        return all(passes(v, self.cmu_range, self.less_is_fine, self.absolute) for v in self.builtin.values())

    def to_dict(self) -> dict:
        lo, hi = self.cmu_range
        return {**asdict(self), "cmu_range": [lo, hi], "passed": self.passed}


def passes(value: float, cmu_range: tuple[float, float], less_is_fine: bool = False, absolute: float = 0.0) -> bool:
    """The issue's rule: within [lo, hi], or within 25% of the nearest CMU value (lo or hi);
    with less_is_fine, anything up to hi passes too; with an absolute tolerance (only for a
    statistic whose capture value is exactly 0, see the module docstring), within it of the range."""
    lo, hi = cmu_range
    if not (math.isfinite(value) and math.isfinite(lo)):
        return False
    if lo <= value <= hi or (less_is_fine and value <= hi):
        return True
    nearest = lo if value < lo else hi
    return abs(value - nearest) <= max(TOLERANCE * abs(nearest), absolute)


def sided(values: dict[str, float], key: str | None = None) -> dict[str, float]:
    """{"L": .., "R": ..} from {"left": .., "right": ..} (optionally values[side][key])."""
    return {side[0].upper(): float(values[side] if key is None else values[side][key]) for side in ms.SIDES}


def cmu_sided(stats: dict[str, dict], names: tuple[str, ...], stat: str, key: str | None = None) -> dict[str, float]:
    return {f"{name} {k}": v for name in names for k, v in sided(stats[name][stat], key).items()}


def swing_detail(values: dict[str, dict[str, float]]) -> str:
    return ", ".join(f"{s[0].upper()} {values[s]['min']:+.0f}..{values[s]['max']:+.0f}" for s in ms.SIDES)


LOCOMOTION_ROWS = (
    # (statistic, stat key, sub-key for ranges, per side, less is fine)
    ("shoulder swing range (sagittal, deg)", "shoulder_swing_deg", "range", True, False),
    ("elbow flexion range (deg)", "elbow_flexion_deg", "range", True, False),
    ("L/R peak knee flexion difference (deg)", "knee_peak_difference_deg", None, False, False),
    ("early-stance knee flexion peak (deg)", "knee_early_stance_deg", None, True, False),
    ("ankle ang. acc. at toe-off, p99 (deg/s2)", "ankle_acc_toe_off_p99_deg_s2", None, True, False),
    ("ankle ang. acc. at foot strike, p99 (deg/s2)", "ankle_acc_strike_p99_deg_s2", None, True, False),
    ("forearm + wrist twist range (deg)", "forearm_wrist_twist_deg", "range", True, False),
    ("pelvis yaw range (deg)", "pelvis_yaw_deg", "range", False, False),
    ("chest-vs-pelvis twist std (deg)", "chest_twist_std_deg", None, False, False),
    ("step width at mid-stance (cm)", "step_width_cm", None, True, False),
    ("toe slide during stance (cm, less passes)", "toe_slide_cm", None, True, True),
    ("foot sink (cm)", "foot_sink_cm", None, True, False),
    ("loop seam: upper-body ang. acc. / median", "seam_ratio", None, False, False),
)
# the statistics Clip.loop_to's seam blend changes by more than 1% (chest twist std: 0.2-0.6%, others < 0.1%)
SERVICE_LOOP_ROWS = (
    "knee_peak_difference_deg",
    "ankle_acc_strike_p99_deg_s2",
    "step_width_cm",
    "toe_slide_cm",
    "foot_sink_cm",
    "seam_ratio",
)


def locomotion_rows(stats: dict[str, dict], gait: str, label: str, keys: tuple[str, ...] | None = None) -> list[Row]:
    names = CMU_GAITS[gait]
    rows = []
    for statistic, key, sub, has_sides, less_is_fine in LOCOMOTION_ROWS:
        if keys is not None and key not in keys:
            continue
        mine = stats[label][key]
        if key == "seam_ratio":  # CMU: the spread of ordinary frames, p1..p99 of each clip
            cmu = {f"{n} {p}": stats[n][key][p] for n in names for p in ("p1", "p99")}
            builtin = {"": mine}
        elif has_sides:
            cmu = cmu_sided(stats, names, key, sub)
            builtin = sided(mine, sub)
        else:
            cmu = {n: float(stats[n][key] if sub is None else stats[n][key][sub]) for n in names}
            builtin = {"": float(mine if sub is None else mine[sub])}
        detail = swing_detail(mine) if key == "shoulder_swing_deg" else ""
        if key == "pelvis_yaw_deg":
            detail = f"{mine['min']:+.1f}..{mine['max']:+.1f}"
        rows.append(Row(statistic, label, builtin, cmu, less_is_fine, detail))
    return rows


ACTION_STATS = (
    # (statistic, key, absolute tolerance, the kinds it applies to)
    ("peak wrist speed time / approach", "peak_time_ratio", 0.0, ("reach", "punch", "drink")),
    ("hold at apex, speed < 5% of peak (s)", "hold_s", HOLD_TOLERANCE_S, ("reach", "punch", "drink")),
    ("overshoot past the settling point (cm)", "overshoot_cm", 0.0, ("reach", "punch", "drink")),
    ("pelvis turn, onset to apex (deg)", "pelvis_turn_deg", 0.0, ("punch",)),
    ("chest turn, onset to apex (deg)", "chest_turn_deg", 0.0, ("punch",)),
    ("trunk flexion change, onset to apex (deg)", "trunk_flexion_change_deg", 0.0, ("punch", "drink")),
)


def action_rows(builtin: dict[str, list[dict]], cmu: dict[str, list[dict]]) -> list[Row]:
    rows = []
    for kind, references in ACTION_REFERENCE.items():
        examples = builtin[kind]
        for statistic, key, absolute, kinds in ACTION_STATS:
            if kind not in kinds:
                continue
            values = np.array([ex[key] for ex in examples])
            reference = {
                f"{ex['clip']} {ex['hand'][0].upper()}@{ex['apex_frame']}": float(ex[key])
                for ref in references
                for ex in cmu[ref]
            }
            detail = f"{len(values)} examples, {values.min():.2f}..{values.max():.2f}"
            median = {"median": float(np.median(values))}
            rows.append(Row(f"{kind}: {statistic}", kind, median, reference, False, detail, absolute))
    return rows


def idle_rows(idle: dict) -> list[Row]:
    mine, cmu = idle["builtin"], idle["cmu_131_01_standing"]
    speed = Row(
        "idle upper-body median joint speed (deg/s)",
        "idle",
        {"": mine["upper_body_median_speed_deg_s"]},
        {"131_01 standing": cmu["upper_body_median_speed_deg_s"]},
    )
    seam = Row(
        "loop seam: upper-body ang. acc. / median",
        "idle",
        {"": mine["seam_ratio"]},
        {f"131_01 standing {p}": cmu["seam_ratio"][p] for p in ("p1", "p99")},
    )
    return [speed, seam]


# == output ======================================================================================


def fmt(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    return f"{value:.2f}"


def builtin_text(row: Row) -> str:
    values = list(row.builtin.values())
    if len(values) == 1 or all(abs(v - values[0]) <= 1e-6 * max(1.0, abs(values[0])) for v in values):
        text = fmt(values[0]) + (" (L = R)" if len(values) > 1 else "")
    else:
        text = " / ".join(f"{k} {fmt(v)}" for k, v in row.builtin.items())
    return f"{text}  [{row.detail}]" if row.detail else text


def print_table(rows: list[Row], groups: dict[str, str]) -> None:
    width = (48, 44, 22)
    header = f"{'statistic':<{width[0]}} | {'built-in':<{width[1]}} | {'CMU range':<{width[2]}} | pass"
    print(header)
    print("-" * len(header))
    current = None
    for row in rows:
        if row.group != current:
            current = row.group
            print(f"== {groups[row.group]}")
        lo, hi = row.cmu_range
        cmu = f"{fmt(lo)}..{fmt(hi)}"
        verdict = "yes" if row.passed else "no"
        print(f"{row.statistic:<{width[0]}} | {builtin_text(row):<{width[1]}} | {cmu:<{width[2]}} | {verdict}")
    passed = sum(r.passed for r in rows)
    print(f"\n{passed} of {len(rows)} built-in statistics look like capture by the issue's rule.")


def gait_cycle_curves(loco: Locomotion, first_only: bool) -> dict[str, np.ndarray]:
    """Shoulder sagittal angle and knee flexion over each gait cycle (strike to strike of the same
    foot, both sides), time-normalised: {"shoulder": (N, 101), "knee": (N, 101)}."""
    clip, part = loco.clip, loco.partition
    signals = {"shoulder": ms.shoulder_sagittal_angle_deg(clip, part), "knee": ms.knee_flexion_deg(clip, part)}
    curves: dict[str, list[np.ndarray]] = {name: [] for name in signals}
    strikes = ms.foot_strike_frames(loco.contacts)
    for k, side in enumerate(ms.SIDES):
        cycles = ms.gait_cycles(strikes[side])
        for first, last in cycles[:1] if first_only else cycles:
            for name, signal in signals.items():
                curves[name].append(ms.time_normalised(signal[:, k], first, last))
    return {name: np.array(c).reshape(-1, 101) for name, c in curves.items()}


BUILTIN_COLOUR, CMU_COLOUR, PASS_COLOUR, FAIL_COLOUR = "tab:red", "0.15", "tab:green", "tab:red"


def plot(rows: list[Row], gait_curves: dict[str, tuple[dict, dict, str]], path: Path) -> None:
    statistics = list(dict.fromkeys(r.statistic for r in rows))
    columns = 5
    stat_rows = -(-len(statistics) // columns)
    fig = plt.figure(figsize=(4.0 * columns, 3.0 * (stat_rows + 1.2)))
    grid = fig.add_gridspec(
        stat_rows + 1, columns, height_ratios=[1.4] + [1.0] * stat_rows, hspace=0.8, wspace=0.3, top=0.95
    )
    # top row: gait-cycle curves, built-in vs CMU
    top = [fig.add_subplot(grid[0, c]) for c in range(4)]
    panels = [(g, name) for g in gait_curves for name in ("shoulder", "knee")]
    for ax, (gait, name) in zip(top, panels, strict=True):
        builtin, cmu, cmu_name = gait_curves[gait]
        x = np.linspace(0, 100, 101)
        for curve in cmu[name]:
            ax.plot(x, curve, color="0.7", lw=0.8)
        ax.plot(x, cmu[name].mean(axis=0), color=CMU_COLOUR, lw=2.0, label=f"CMU {cmu_name} (mean; cycles grey)")
        for curve, style in zip(builtin[name], ("-", "--"), strict=False):
            ax.plot(x, curve, color=BUILTIN_COLOUR, lw=2.0, ls=style)
        ax.plot([], [], color=BUILTIN_COLOUR, lw=2.0, label=f"built-in {gait} (L solid, R dashed)")
        what = "shoulder sagittal angle (deg, + forward)" if name == "shoulder" else "knee flexion (deg)"
        ax.set_title(f"{gait}: {what}", fontsize=9)
        ax.set_xlabel("% gait cycle (foot strike to strike)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6.5, loc="best")
    note = fig.add_subplot(grid[0, 4])
    note.axis("off")
    note.text(
        0.0,
        0.95,
        "Panels below: one per statistic.\n"
        "Red markers: built-in (< left, > right,\n  diamond: one value / median of examples).\n"
        "Black dots: CMU clips / sides / examples.\n"
        "Dark band: CMU range; light band: +-25%\n  of its ends (the pass region).\n"
        "Tick label green = passes, red = fails.",
        va="top",
        fontsize=8,
    )
    for i, statistic in enumerate(statistics):
        ax = fig.add_subplot(grid[1 + i // columns, i % columns])
        group_rows = [r for r in rows if r.statistic == statistic]
        for x, row in enumerate(group_rows):
            lo, hi = row.cmu_range
            lower = 0.0 if row.less_is_fine else lo - max(TOLERANCE * abs(lo), row.absolute)
            upper = hi + max(TOLERANCE * abs(hi), row.absolute)
            ax.fill_between([x - 0.4, x + 0.4], lower, upper, color=PASS_COLOUR, alpha=0.12)
            ax.fill_between([x - 0.4, x + 0.4], lo, hi, color=PASS_COLOUR, alpha=0.3)
            cmu = np.array(list(row.cmu.values()))
            jitter = np.linspace(-0.08, 0.08, len(cmu)) if len(cmu) > 1 else np.zeros(1)
            ax.plot(x + 0.18 + jitter, cmu, "o", color=CMU_COLOUR, ms=3)
            for label, value in row.builtin.items():
                marker, dx = {"L": ("<", -0.06), "R": (">", 0.06)}.get(label, ("D", 0.0))
                ax.plot(x - 0.18 + dx, value, marker, color=BUILTIN_COLOUR, ms=6)
        ax.set_xticks(range(len(group_rows)))
        ax.set_xticklabels([r.group.replace(" (", "\n(") for r in group_rows], fontsize=7)
        for tick, row in zip(ax.get_xticklabels(), group_rows, strict=True):
            tick.set_color(PASS_COLOUR if row.passed else FAIL_COLOUR)
        ax.set_xlim(-0.6, len(group_rows) - 0.4)
        ax.set_title(statistic, fontsize=8.5)
        ax.tick_params(axis="y", labelsize=7)
    fig.suptitle("Built-in generated motion vs CMU capture (bench/realism.py)", fontsize=12, y=0.985)
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)


def finite_or_null(value):
    """The result with numpy scalars as Python numbers and NaN / inf as null (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): finite_or_null(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_null(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


# == main ==========================================================================================


@dataclass
class Measurement:
    """Everything one run measures: the comparison rows (and their group titles) and the raw
    statistics behind them."""

    rows: list[Row]
    groups: dict[str, str]
    locos: list[Locomotion]
    loco_stats: dict[str, dict]
    idle: dict
    builtin_actions: dict[str, list[dict]]
    cmu_actions: dict[str, list[dict]]


def measure_all(db: Database, cmu_clips: dict[str, Clip]) -> Measurement:
    """The built-in database against the CMU clips (`load_cmu` of every CMU_FIRST_FRAME name):
    every statistic and every verdict of the benchmark (tests/test_builtin_database.py runs this)."""
    locos = [builtin_locomotion(db, gait) for gait in CMU_GAITS]
    locos += [builtin_locomotion(db, gait, service_loop=True) for gait in CMU_GAITS]
    locos += [cmu_locomotion(name, cmu_clips[name]) for names in CMU_GAITS.values() for name in names]
    loco_stats = {loco.label: measure_locomotion(loco) for loco in locos}
    idle = measure_idle(db, cmu_clips["131_01"])
    builtin_actions = measure_builtin_actions(db)
    cmu_actions = measure_cmu_actions(cmu_clips)

    rows: list[Row] = []
    groups = {}
    for gait, names in CMU_GAITS.items():
        rows += locomotion_rows(loco_stats, gait, gait)
        groups[gait] = f"built-in {gait} vs CMU {', '.join(names)} (cycle repeated by concatenation)"
    for gait, names in CMU_GAITS.items():
        label = f"{gait} (loop_to)"
        rows += locomotion_rows(loco_stats, gait, label, SERVICE_LOOP_ROWS)
        groups[label] = f"built-in {gait} as the service loops it (Clip.loop_to) vs CMU {', '.join(names)}"
    rows += idle_rows(idle)
    groups["idle"] = "built-in idle vs CMU 131_01 standing frames (start and end)"
    rows += action_rows(builtin_actions, cmu_actions)
    for kind, refs in ACTION_REFERENCE.items():
        groups[kind] = f"built-in {kind} examples vs CMU " + " + ".join(
            f"{CMU_ACTIONS[r][0]} {r}es" if r == "punch" else f"{CMU_ACTIONS[r][0]} {r}" for r in refs
        )
    return Measurement(rows, groups, locos, loco_stats, idle, builtin_actions, cmu_actions)


def main() -> int:
    start = time.perf_counter()
    db = load_database(None)
    cmu_clips = {name: load_cmu(name) for name in CMU_FIRST_FRAME}
    m = measure_all(db, cmu_clips)
    rows, groups, locos, loco_stats, idle = m.rows, m.groups, m.locos, m.loco_stats, m.idle
    builtin_actions, cmu_actions = m.builtin_actions, m.cmu_actions
    print_table(rows, groups)

    by_label = {loco.label: loco for loco in locos}
    gait_curves = {
        gait: (
            gait_cycle_curves(by_label[gait], first_only=True),
            gait_cycle_curves(by_label[names[0]], first_only=False),
            names[0],
        )
        for gait, names in CMU_GAITS.items()
    }
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    plot(rows, gait_curves, OUT_PNG)
    elapsed = time.perf_counter() - start
    result = {
        "meta": {
            "rule": "within the CMU range, or within 25% of the nearest CMU value; toe slide: less passes",
            "fps": FPS,
            "cmu_dir": str(CMU_DIR),
            "cmu_first_frame": CMU_FIRST_FRAME,
            "event_window_s": EVENT_WINDOW_S,
            "seconds": round(elapsed, 2),
        },
        "rows": [r.to_dict() for r in rows],
        "passed": sum(r.passed for r in rows),
        "total": len(rows),
        "locomotion": loco_stats,
        "idle": idle,
        "actions": {"builtin": builtin_actions, "cmu": cmu_actions},
    }
    OUT_JSON.write_text(json.dumps(finite_or_null(result), indent=1) + "\n")
    print(f"wrote {OUT_JSON.relative_to(HERE.parent)} and {OUT_PNG.relative_to(HERE.parent)} in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
