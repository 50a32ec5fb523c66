"""Do spliced motions look like one person walking and doing something? Measured from the frames.

    .venv/bin/python bench/naturalness.py [--cmu-dir ../shared/mocap/cmu] [--no-strips]

Every figure is recomputed from the spliced frames (joint positions and rotations), never taken
from the splice's report; the report is only used to find the windows to look at (when an action
starts and ends) and is itself checked against the frames (`contact`). Each case runs with the
splicer's defaults and with the paper's modes taken literally (`PAPER_MODES`) side by side, on the
built-in database and on the CMU capture. Writes bench/out/naturalness.json, prints a table, and
(unless --no-strips) renders film strips of every case in both modes (bench/strips.py) to
bench/out/strips/.

Statistics (per case, per mode):
- trunk: chest-vs-pelvis twist during the action vs the plain locomotion over the same frames:
  std ratio and "gait share" (least-squares coefficient of the plain twist in the spliced twist,
  fitted beside the action's own twist: 1 = the gait's counter-rotation goes on, 0 = it stopped);
  forward lean difference (mean, degrees); the largest change in lean (a bow) and in twist (a
  rotation) against the plain gait; for gestures on a cyclic gait also the share from a pair of
  splices half a gait cycle apart (`paired_gait_share`: the action's own turn cancels).
- transitions: the acting arm's largest elbow-angle change within 0.3 s around its start and its
  end; while each transition runs (the report's enter_s / exit_s from where it begins), the
  effector's peak speed relative to the body (character frame) over the faster of the two
  motions it joins: the action as played (its examples as the report blends them) and the plain
  gait in the same window (> 1: the transition is the fastest thing the arm does).
- tempo: the time scale that best maps the source example's arm motion onto the splice's (a
  least-squares fit anchored at the apex; > 1: slower than captured), beside the report's
  time_scale; whether the action ends in the clip.
- direction: for punches, the effector's direction from the shoulder at the punch's apex
  (the splice's contact frame, the example's apex frame) in the character frame, elevation and
  azimuth, spliced minus source, and the fist's height over the head's.
- contact: time the effector spends within 2 cm of the requested target (ms), its world speed at
  contact, its largest world acceleration within 0.4 s of the contact (arrival and release) and
  that over the 95th percentile of the rest of the action's own motion (from where its entry is
  over: a whipping entry would flatter it), the fingertip's distance to the
  target, and the report's contact_error_m minus the distance measured from the frames (must be
  0: the report tells the truth); an unreachable target 40 cm out with on_unreachable=clamp must
  report about 0.4 m, not 0.
- hull: targets sampled inside GET /v1/action-spaces/{hand}?locomotion=... (the library call
  behind it) and reached in the splice (contact error < 2 cm), as a fraction.
- update: a mid-stream target update; the effector's acceleration step at the switch frame over
  the median step before it.
- seam: the CMU run looped; upper-body angular acceleration at the cycle seams over its median.
- sweep: transitions beyond the fixed cases, on the built-in walk and run: reaches to seeded
  targets inside the hull (8 a hand) and punches and drinks started at four times (4 a hand);
  the entry's and exit's speed over the faster motion they join, median / max / count over 1.1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
REPO = HERE.parent
OUT = HERE / "out"

from motion_stats import chest_pelvis_twist_deg  # noqa: E402

CASES: dict[str, dict] = {
    "walk_reach_side": {
        "db": "builtin",
        "request": {"locomotion": "walk", "left": {"action": "reach", "target": [0.55, 1.3, 2.6]}},
    },
    "walk_reach_high": {
        "db": "builtin",
        "request": {"locomotion": "walk", "left": {"action": "reach", "target": [0.4, 1.7, 2.6]}},
    },
    "walk_reach_low": {
        "db": "builtin",
        "request": {"locomotion": "walk", "right": {"action": "reach", "target": [-0.45, 1.0, 2.6]}},
    },
    "walk_reach_and_drink": {
        "db": "builtin",
        "request": {
            "locomotion": "walk",
            "left": {"action": "reach", "target": [0.55, 1.3, 2.6]},
            "right": {"action": "drink"},
        },
    },
    "walk_punch_and_drink": {
        "db": "builtin",
        "request": {
            "locomotion": "walk",
            "duration_s": 5.0,
            "left": {"action": "drink", "start_time_s": 0.6},
            "right": {"action": "punch", "start_time_s": 1.0},
        },
    },
    "run_reach": {
        "db": "builtin",
        "request": {"locomotion": "run", "left": {"action": "reach", "target": [0.5, 1.3, 6.0]}},
    },
    "run_punch": {"db": "builtin", "request": {"locomotion": "run", "right": {"action": "punch", "start_time_s": 1.0}}},
    "run_drink": {"db": "builtin", "request": {"locomotion": "run", "left": {"action": "drink", "start_time_s": 0.8}}},
    "idle_drink_knock": {
        "db": "builtin",
        "request": {
            "locomotion": "idle",
            "duration_s": 5.0,
            "left": {"action": "knock", "start_time_s": 0.6},
            "right": {"action": "drink", "start_time_s": 0.8},
        },
    },
    "cmu_walk_punch": {
        "db": "cmu",
        "request": {"locomotion": "walk", "right": {"action": "punch", "start_time_s": 1.0}},
    },
    "cmu_walk_drink": {
        "db": "cmu",
        "request": {"locomotion": "walk", "duration_s": 5.0, "right": {"action": "drink", "start_time_s": 0.5}},
    },
    "cmu_run_punch": {"db": "cmu", "request": {"locomotion": "run", "left": {"action": "punch", "start_time_s": 0.8}}},
}
MODES = ("default", "paper")
CONTACT_WINDOW_S = 0.4  # arrival and release: this long either side of the contact
TWIST_WINDOW_PAD_S = 0.0
TRANSITION_WINDOW_S = 0.3


def load_splicers(modes=MODES, cmu_dir: str | None = None, builtin: str | None = None) -> dict:
    """Splicers per (database, mode); builtin: a database source for the built-in one (e.g. a baked
    .npz), default the generator itself."""
    from motionsplice.data.manifest import load_manifest
    from motionsplice.data.sources import load_database
    from motionsplice.method.splicer import DEFAULT_MODES, PAPER_MODES, Splicer

    presets = {"default": DEFAULT_MODES, "paper": PAPER_MODES}
    dbs = {"builtin": load_database(builtin)}
    folder = Path(cmu_dir) if cmu_dir else REPO.parent / "shared" / "mocap" / "cmu"
    if (folder / "16_21.bvh").is_file():
        dbs["cmu"] = load_manifest(REPO / "tests" / "data" / "cmu_manifest.toml", root=folder)
    return {(db, mode): Splicer(database, modes=presets[mode]) for db, database in dbs.items() for mode in modes}


def run_case(splicer, case: dict):
    from motionsplice.method.request import request_from_json

    return splicer.splice(request_from_json(case["request"]))


def plain_request(case: dict):
    from motionsplice.method.request import request_from_json

    body = {k: v for k, v in case["request"].items() if k not in ("left", "right")}
    return request_from_json(body)


# -- measurements from frames ------------------------------------------------------------------------


def body_frame_points(clip, splicer, points: np.ndarray) -> np.ndarray:
    """(F, 3) world points in each frame's character frame (the body's own frame)."""
    from motionsplice.core.clip import character_frame, to_character_frame

    origins, headings = character_frame(clip, splicer.partition)
    return to_character_frame(points, origins, headings)


def effector_path(clip, splicer, hand: str, kind: str) -> np.ndarray:
    from motionsplice.method.contact import effector_for

    return effector_for(clip.skeleton, splicer.partition, hand, kind).of_clip(clip)


def speed(path: np.ndarray, fps: float) -> np.ndarray:
    return np.r_[0.0, np.linalg.norm(np.diff(path, axis=0), axis=1) * fps]


def elbow_deg(clip, splicer, hand: str) -> np.ndarray:
    part = splicer.partition
    pos = clip.global_positions()
    hand_j = part.hand(hand)
    elbow = int(clip.skeleton.parents[hand_j])
    shoulder = int(clip.skeleton.parents[elbow])
    a, b = pos[:, elbow] - pos[:, shoulder], pos[:, hand_j] - pos[:, elbow]
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def trunk_lean_deg(clip, splicer) -> np.ndarray:
    """(F,) forward lean of the chest: its up axis's tilt toward the body's forward, degrees."""
    from motion_stats import chest_axes

    _, up, _ = chest_axes(clip, splicer.partition)
    from motionsplice.core.clip import heading_angles

    yaw = heading_angles(clip, splicer.partition)
    forward = np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], axis=-1)
    return np.degrees(np.arctan2(np.sum(up * forward, axis=1), up[:, 1]))


def _frames(clip, t0: float, t1: float) -> np.ndarray:
    lo = int(np.clip(round(t0 * clip.fps), 0, clip.num_frames - 1))
    hi = int(np.clip(round(t1 * clip.fps), 0, clip.num_frames - 1))
    return np.arange(lo, hi + 1)


def own_twist_deg(clip, splicer, info: dict, source, scale: float) -> np.ndarray:
    """(F,) the source action's own chest-vs-pelvis twist (from its first frame) where the splice
    plays it at `scale`; 0 outside the action."""
    src = chest_pelvis_twist_deg(source.clip, splicer.partition)
    t = np.arange(clip.num_frames) / clip.fps
    at = source_time_s(t, info, scale, source.apex_frame / source.clip.fps)
    own = np.interp(at, np.arange(source.clip.num_frames) / source.clip.fps, src - src[0])
    return np.where((t >= info["start_time_s"]) & (t <= info["end_time_s"]), own, 0.0)


def trunk_stats(clip, plain, splicer, info: dict, own_twists: list[np.ndarray]) -> dict:
    """Twist, lean, bow and turn during the action against the plain gait. The gait's share is
    the least-squares coefficient of the plain gait's twist in the spliced twist, fitted together
    with each acting hand's own source twist (`own_twist_deg`), so an action's own turn does not
    pass for (or hide) the gait's counter-rotation."""
    window = _frames(clip, info["start_time_s"], info["end_time_s"])
    twist, twist_plain = (
        chest_pelvis_twist_deg(clip, splicer.partition)[window],
        chest_pelvis_twist_deg(plain, splicer.partition)[window],
    )
    lean, lean_plain = trunk_lean_deg(clip, splicer)[window], trunk_lean_deg(plain, splicer)[window]
    gait = float(np.std(twist_plain)) > 1.0  # standing: no counter-rotation to keep
    share = None
    if gait:
        owns = [own[window] for own in own_twists if np.std(own[window]) > 1.0]
        columns = np.stack([twist_plain, np.ones(len(window)), *owns], axis=1)
        share = float(np.linalg.lstsq(columns, twist, rcond=None)[0][0])
    return {
        "twist_std_deg": float(np.std(twist)),
        "twist_std_plain_deg": float(np.std(twist_plain)),
        "twist_std_ratio": float(np.std(twist) / np.std(twist_plain)) if gait else None,
        "gait_twist_share": share,
        "lean_mean_deg": float(lean.mean()),
        "lean_plain_deg": float(lean_plain.mean()),
        "lean_change_deg": float(lean.mean() - lean_plain.mean()),
        "max_bow_deg": float(np.max(np.abs(lean - lean_plain))),
        "max_turn_deg": float(np.max(np.abs(twist - twist_plain))),
    }


def paired_gait_share(splicer, case: dict, result, plain) -> dict:
    """The gait's share of the spliced twist, from a pair of splices: the same gestures started
    half a gait cycle later, so the gait's twist is reversed under an identical action. The action's
    own part cancels in the difference, which keeps (share) x the plain gait's difference:
    1 = the counter-rotation goes on fully, 0 = the action froze it. Per hand, over its window;
    only for gestures on a cyclic gait (a target fixes its own contact time)."""
    request = case["request"]
    loco = splicer.db.locomotion[request["locomotion"]]
    hands = {h: t for h, t in request.items() if h in ("left", "right")}
    if not loco.loopable or loco.speed_mps <= 0 or any(t.get("target") is not None for t in hands.values()):
        return {}
    shift = round(0.5 * loco.clip.num_frames)  # half a gait cycle (the cycle is two steps)
    later = json.loads(json.dumps(request))
    for hand, task in hands.items():
        later[hand]["start_time_s"] = task.get("start_time_s", 0.0) + shift / loco.clip.fps
    later["duration_s"] = request.get("duration_s", 4.0) + shift / loco.clip.fps
    other = run_case(splicer, {"request": later})
    plain_later = splicer.splice(plain_request({"request": later})).clip
    twist = chest_pelvis_twist_deg(result.clip, splicer.partition)
    twist_later = chest_pelvis_twist_deg(other.clip, splicer.partition)
    gait, gait_later = (chest_pelvis_twist_deg(c, splicer.partition) for c in (plain, plain_later))
    out = {}
    for hand, info in result.report["hands"].items():
        twin = other.report["hands"][hand]
        moved = twin["start_time_s"] - info["start_time_s"]
        if (
            abs(moved - shift / loco.clip.fps) > 0.5 / loco.clip.fps
            or abs(twin["time_scale"] - info["time_scale"]) > 1e-6
        ):
            continue  # not the same action half a cycle later (moved or re-timed): no pair
        window = _frames(result.clip, info["start_time_s"], info["end_time_s"])
        d_spliced = twist[window] - twist_later[window + shift]
        d_plain = gait[window] - gait_later[window + shift]
        centred = d_plain - d_plain.mean()
        out[hand] = float(np.sum((d_spliced - d_spliced.mean()) * centred) / np.sum(centred**2))
    return out


def transition_stats(clip, plain, splicer, hand: str, info: dict, source, height_m: float) -> dict:
    """Around the action's start and end (0.3 s either side): the acting arm's largest elbow change
    within 0.3 s, and the effector's peak speed (body frame) over the faster of the two motions the
    transition joins (the action's own peak as played: its examples as the report blends them, at
    the splice's tempo; the plain gait's swing in the same window): above 1, the transition is the
    fastest thing the arm does."""
    kind = info["effector"]["kind"]
    body = body_frame_points(clip, splicer, effector_path(clip, splicer, hand, kind))
    v = speed(body, clip.fps)
    v_plain = speed(body_frame_points(plain, splicer, effector_path(plain, splicer, hand, kind)), clip.fps)
    source_peak = played_peak_mps(splicer, hand, info, height_m)
    elbow = elbow_deg(clip, splicer, hand)
    span = round(TRANSITION_WINDOW_S * clip.fps)
    src_elbow = elbow_deg(source, splicer, hand)
    src_span = max(round(TRANSITION_WINDOW_S * source.fps / info["time_scale"]), 1)
    src_change = float(np.abs(src_elbow[src_span:] - src_elbow[:-src_span]).max()) if len(src_elbow) > src_span else 0.0
    out = {"action_peak_speed_mps": source_peak, "source_elbow_change_deg": src_change}
    tr = info["transitions"]
    enter_from = tr["prepare_from_s"] if tr["prepare_from_s"] is not None else info["start_time_s"] - tr["enter_s"]
    # where each transition runs: the entry from its preparation (crossfade: the ease-in before the
    # start), the exit from where it starts (after the action's end, or its last pose held; crossfade:
    # the action's end)
    exit_from = tr.get("exit_from_s") or info["end_time_s"]
    spans = {
        "enter": (enter_from, enter_from + tr["enter_s"]),
        "exit": (exit_from, exit_from + tr["exit_s"]),
    }
    for name, at in (("enter", info["start_time_s"]), ("exit", info["end_time_s"])):
        window = _frames(clip, at - TRANSITION_WINDOW_S, at + TRANSITION_WINDOW_S)
        e = elbow[window]
        change = float(np.abs(e[span:] - e[: len(e) - span]).max()) if len(e) > span else float(np.ptp(e))
        window = _frames(clip, *spans[name])
        joined = max(source_peak, float(v_plain[window].max()))
        out[name] = {
            "elbow_change_deg": change,
            "peak_speed_mps": float(v[window].max()),
            "speed_over_joined_peak": float(v[window].max() / max(joined, 1e-9)),
        }
    return out


def played_peak_mps(splicer, hand: str, info: dict, height_m: float) -> float:
    """The effector's peak speed (body frame) in the action as the splice plays it: the examples
    the report names, on the medoid's timeline (the splice's), their paths mixed by the report's
    weights, at the report's time scale and the character's height."""
    from motionsplice.method.pseudo_blending import time_normalize

    examples = {e.source: e for e in splicer.db.actions[hand][info["action"]].examples}
    played = [examples[e["source"]] for e in info["examples"]]
    medoid = source_example(splicer, hand, info["action"])
    stack = time_normalize(
        played,
        frame_count=medoid.clip.num_frames,
        apex_fraction=medoid.apex_frame / max(medoid.clip.num_frames - 1, 1),
    )
    kind = info["effector"]["kind"]
    path = 0.0
    for k, e in enumerate(info["examples"]):
        clip = played[k].clip.with_(root_pos=stack.root_pos[k], local_rot=stack.local_rot[k], local_translation=None)
        path = path + e["weight"] * body_frame_points(clip, splicer, effector_path(clip, splicer, hand, kind))
    return float(speed(path, stack.fps).max()) * height_m / splicer.base_height_m / info["time_scale"]


def arm_path(clip, splicer, hand: str, kind: str) -> np.ndarray:
    """(F, 3) the effector relative to its shoulder, in the character frame: the arm's own motion."""
    pos = clip.global_positions()
    eff = effector_path(clip, splicer, hand, kind)
    shoulder = pos[:, splicer.partition.shoulder(hand)]
    return body_frame_points(clip, splicer, eff) - body_frame_points(clip, splicer, shoulder)


def source_time_s(t: np.ndarray, info: dict, scale: float, source_apex_s: float) -> np.ndarray:
    """Splice time -> source time for an action played at `scale` (times longer than captured):
    its apex at the hold's start, frozen through the hold, then on from the apex at its end."""
    arrival, release = info["hold"]["start_s"], info["hold"]["end_s"]
    before = source_apex_s + (t - arrival) / scale
    after = source_apex_s + (t - release) / scale
    return np.where(t < arrival, before, np.where(t > release, after, source_apex_s))


def fitted_time_scale(spliced: np.ndarray, source: np.ndarray, fps: float, info: dict, source_apex_s: float):
    """The time scale that best maps the source's arm path onto the splice's (least squares over
    a grid of 0.30..3.00, 0.005 apart), anchored at the apex (the hold's start and end) and fitted
    where the arm plays the action: from the end of the entry's offset (half the entry runs before
    the start) to the hold, from the hold to the action's end (the exit follows it). Returns
    (scale, rms error m)."""
    t = np.arange(len(spliced)) / fps
    lo, hi = info["start_time_s"] + 0.5 * info["transitions"]["enter_s"], info["end_time_s"]
    inside = (t >= lo) & (t <= hi) & ((t <= info["hold"]["start_s"]) | (t >= info["hold"]["end_s"]))
    if inside.sum() < 4:
        return float("nan"), float("nan")
    src_t = np.arange(len(source)) / fps
    best = (float("nan"), np.inf)
    for scale in np.arange(0.30, 3.0001, 0.005):
        at = source_time_s(t[inside], info, scale, source_apex_s)
        ok = (at >= 0) & (at <= src_t[-1])
        if ok.sum() < 0.8 * inside.sum():
            continue
        sampled = np.stack([np.interp(at[ok], src_t, source[:, k]) for k in range(3)], axis=1)
        err = float(np.sqrt(np.mean(np.sum((sampled - spliced[inside][ok]) ** 2, axis=1))))
        if err < best[1]:
            best = (float(scale), err)
    return best


def tempo_stats(clip, splicer, hand: str, info: dict, source) -> dict:
    """The spliced action's tempo against its source example, from the frames: the time scale
    that best maps the source's arm motion (effector relative to the shoulder, character frame)
    onto the splice's (`fitted_time_scale`); tempo_ratio = how many times longer the splice
    takes than the capture (1 = captured tempo)."""
    kind = info["effector"]["kind"]
    spliced = arm_path(clip, splicer, hand, kind)
    src = arm_path(source.clip, splicer, hand, kind)
    scale, rms = fitted_time_scale(spliced, src, clip.fps, info, source.apex_frame / source.clip.fps)
    return {
        "tempo_ratio": scale,
        "fit_rms_m": rms,
        "reported_scale": float(info["time_scale"]),
        "finishes_in_clip": bool(info["end_time_s"] <= clip.duration_s + 1e-9),
    }


def direction_stats(clip, plain, splicer, hand: str, info: dict, source) -> dict:
    """Punch direction at its apex: elevation and azimuth of shoulder -> effector, for the source
    example at its apex frame in the character frame of its first frame (before the punch turns
    the hips) and for the splice at its contact (apex) frame in the plain locomotion's travel
    frame (its hips sway)."""
    from motionsplice.core import quat
    from motionsplice.core.clip import character_frame

    part = splicer.partition
    kind = info["effector"]["kind"]

    def direction(c, frame: int) -> np.ndarray:
        return effector_path(c, splicer, hand, kind)[frame] - c.global_positions()[frame, part.shoulder(hand)]

    def angles(d: np.ndarray, heading: np.ndarray) -> tuple[float, float]:
        local = quat.rotate(quat.conj(heading), d)
        return float(np.degrees(np.arctan2(local[1], np.hypot(local[0], local[2])))), float(
            np.degrees(np.arctan2(local[0], local[2]))
        )

    f1 = min(round(info["contact_time_s"] * clip.fps), clip.num_frames - 1)
    travel = plain.root_pos[min(f1 + 30, plain.num_frames - 1)] - plain.root_pos[max(f1 - 30, 0)]  # over a cycle
    if np.hypot(travel[0], travel[2]) > 0.05:
        heading = quat.from_yaw(np.arctan2(travel[0], travel[2]))
    else:
        heading = character_frame(plain, part)[1][f1]
    e1, a1 = angles(direction(clip, f1), heading)
    _, src_headings = character_frame(source.clip.slice(0, 1), part)
    e0, a0 = angles(direction(source.clip, source.apex_frame), src_headings[0])
    pos = clip.global_positions()
    return {
        "elevation_deg": e1,
        "source_elevation_deg": e0,
        "elevation_change_deg": e1 - e0,
        "azimuth_change_deg": (a1 - a0 + 180) % 360 - 180,
        "fist_over_head_m": float(effector_path(clip, splicer, hand, kind)[f1, 1] - pos[f1, part.head, 1]),
    }


def contact_stats(clip, splicer, hand: str, info: dict) -> dict:
    target = np.asarray(info["target"])
    eff = effector_path(clip, splicer, hand, info["effector"]["kind"])
    distance = np.linalg.norm(eff - target, axis=1)
    frame = round(info["contact_time_s"] * clip.fps)
    within = distance < 0.02
    runs, run = [], 0
    for inside in within:
        run = run + 1 if inside else 0
        runs.append(run)
    tip = effector_path(clip, splicer, hand, "fingertip")
    # arrival and release: the effector's world acceleration near the contact against the rest
    # of the action's own motion, from where the entry is over (a hand pinned and let go at once
    # jumps by the gait's speed in a frame; a whipping entry would flatter the ratio)
    acceleration = np.linalg.norm(np.diff(eff, 2, axis=0), axis=1) * clip.fps**2
    t = (np.arange(len(acceleration)) + 1) / clip.fps
    near = np.abs(t - info["contact_time_s"]) <= CONTACT_WINDOW_S
    tr = info["transitions"]
    entered = info["start_time_s"] if tr["prepare_from_s"] is None else tr["prepare_from_s"] + tr["enter_s"]
    rest = (t >= entered) & (t <= info["end_time_s"]) & ~near
    return {
        "within_2cm_ms": 1000.0 * max(runs) / clip.fps,
        "acc_near_contact_max_mps2": float(acceleration[near].max()),
        "acc_near_contact_over_action_p95": float(acceleration[near].max() / np.percentile(acceleration[rest], 95))
        if rest.sum() >= 4
        else float("nan"),
        "speed_at_contact_mps": float(speed(eff, clip.fps)[frame]),
        "measured_error_m": float(distance[frame]),
        "reported_minus_measured_m": float(info["contact_error_m"] - distance[frame]),
        "fingertip_to_target_m": float(np.linalg.norm(tip[frame] - target)),
    }


def source_example(splicer, hand: str, action: str):
    """The example a gesture plays (its medoid), as the tempo/direction reference."""
    view = splicer._view(splicer.base_height_m)
    model = view.actions[(hand, action)]
    return splicer.db.actions[hand][action].examples[model.medoid]


# -- the suite --------------------------------------------------------------------------------------


def case_stats(splicer, case: dict) -> dict:
    result = run_case(splicer, case)
    plain = splicer.splice(plain_request(case)).clip
    out = {"hands": {}}
    hands = result.report["hands"]
    examples = {hand: source_example(splicer, hand, info["action"]) for hand, info in hands.items()}
    tempi = {hand: tempo_stats(result.clip, splicer, hand, info, examples[hand]) for hand, info in hands.items()}
    own_twists = [
        own_twist_deg(result.clip, splicer, info, examples[hand], tempi[hand]["tempo_ratio"])
        for hand, info in hands.items()
        if np.isfinite(tempi[hand]["tempo_ratio"])
    ]
    paired = paired_gait_share(splicer, case, result, plain)
    for hand, info in hands.items():
        stats = {
            "trunk": trunk_stats(result.clip, plain, splicer, info, own_twists)
            | {"paired_gait_share": paired.get(hand)},
            "transitions": transition_stats(
                result.clip, plain, splicer, hand, info, examples[hand].clip, result.report["height_m"]
            ),
            "tempo": tempi[hand],
        }
        if info["kind"] == "punch":
            stats["direction"] = direction_stats(result.clip, plain, splicer, hand, info, examples[hand])
        if info["target"] is not None:
            stats["contact"] = contact_stats(result.clip, splicer, hand, info)
        out["hands"][hand] = stats
    return out


def honest_clamp(splicer) -> dict:
    """A target 40 cm beyond the hand's reach, clamped: what the report says vs the frames."""
    from motionsplice.method.request import request_from_json

    space = splicer.action_space("left", "reach", height_m=1.75, locomotion="walk")
    far = space.vertices[np.argmax(space.vertices[:, 0])] + [0.4, 0.0, 0.0]  # 40 cm out to the left
    req = request_from_json(
        {
            "locomotion": "walk",
            "left": {"action": "reach", "target": [float(far[0]), float(far[1]), 2.6]},
            "on_unreachable": "clamp",
        }
    )
    result = splicer.splice(req)
    info = result.report["hands"]["left"]
    measured = contact_stats(result.clip, splicer, "left", info)["measured_error_m"]
    return {
        "reported_error_m": info["contact_error_m"],
        "measured_error_m": measured,
        "aim_error_m": info["aim_error_m"],
    }


def hull_reachability(splicer, hand: str, action: str, locomotion: str, count: int, seed: int) -> dict:
    """Targets sampled inside the advertised hull, placed at 2.0 s along the path: reached?"""
    from motionsplice.core.clip import character_frame, from_character_frame
    from motionsplice.errors import RequestError
    from motionsplice.method.request import request_from_json

    space = splicer.action_space(hand, action, height_m=1.75, locomotion=locomotion)  # the requests' height
    plain = splicer.splice(request_from_json({"locomotion": locomotion})).clip
    origins, headings = character_frame(plain, splicer.partition)
    contact_s = 2.0
    f = round(contact_s * plain.fps)
    reached, errors = 0, []
    for p in space.sample_interior(count, seed):
        world = from_character_frame(p, origins[f], headings[f])
        body = {
            "locomotion": locomotion,
            hand: {"action": action, "target": [float(v) for v in world], "contact_time_s": contact_s},
        }
        try:
            result = splicer.splice(request_from_json(body))
        except RequestError as err:
            errors.append(str(err)[:80])
            continue
        info = result.report["hands"][hand]
        measured = contact_stats(result.clip, splicer, hand, info)["measured_error_m"]
        reached += measured < 0.02
    return {"sampled": count, "reached": int(reached), "fraction": reached / count, "errors": errors[:3]}


SWEEP_TARGETS = 8  # seeded hull targets per gait and hand
SWEEP_STARTS_S = (0.6, 0.83, 1.06, 1.29)  # start times of the gestures


def transition_sweep(splicer) -> dict:
    """Entries and exits beyond the fixed cases: reaches to seeded targets inside each gait's hull
    (left and right, contacts 1.6-2.8 s) and punches and drinks started at four times, on the
    walk and the run; per group, the effector's transition speed over the faster motion it joins
    (`transition_stats`): median, largest, and how many are over 1.1."""
    from motionsplice.core.clip import character_frame, from_character_frame
    from motionsplice.method.request import request_from_json

    groups: dict[str, list[tuple[float, float]]] = {}
    for locomotion in ("walk", "run"):
        plain = splicer.splice(request_from_json({"locomotion": locomotion})).clip
        origins, headings = character_frame(plain, splicer.partition)
        requests = []
        for hand in ("left", "right"):
            space = splicer.action_space(hand, "reach", height_m=1.75, locomotion=locomotion)
            for seed in range(SWEEP_TARGETS):
                contact_s = 1.6 + 0.17 * seed
                f = round(contact_s * plain.fps)
                target = from_character_frame(space.sample_interior(1, seed)[0], origins[f], headings[f])
                task = {"action": "reach", "target": [float(v) for v in target], "contact_time_s": contact_s}
                requests.append((f"{locomotion} reach", hand, {"locomotion": locomotion, hand: task}))
            for action in ("punch", "drink"):
                for start_s in SWEEP_STARTS_S:
                    task = {"action": action, "start_time_s": start_s}
                    requests.append((f"{locomotion} {action}", hand, {"locomotion": locomotion, hand: task}))
        for group, hand, body in requests:
            result = splicer.splice(request_from_json(body))
            info = result.report["hands"][hand]
            source = source_example(splicer, hand, info["action"]).clip
            t = transition_stats(result.clip, plain, splicer, hand, info, source, result.report["height_m"])
            groups.setdefault(group, []).append(
                (t["enter"]["speed_over_joined_peak"], t["exit"]["speed_over_joined_peak"])
            )
    out = {}
    for group, rows in groups.items():
        arr = np.array(rows)
        out[group] = {
            "splices": len(rows),
            **{
                f"{name}_{stat}": value
                for k, name in enumerate(("enter", "exit"))
                for stat, value in (
                    ("median", float(np.median(arr[:, k]))),
                    ("max", float(arr[:, k].max())),
                    ("over_1_1", int(np.sum(arr[:, k] > 1.1))),
                )
            },
        }
    return out


def update_step(splicer) -> dict:
    """Mid-stream target updates (walking while the hand is on its way; standing): the effector's
    largest one-frame acceleration change around the switch, with and without the update."""
    from motionsplice.method.request import request_from_json

    out = {}
    for name, body, new_target in (
        ("walk", {"locomotion": "walk", "left": {"action": "reach", "target": [0.55, 1.3, 2.6]}}, [0.5, 1.4, 2.9]),
        (
            "idle",
            {"locomotion": "idle", "left": {"action": "reach", "target": [0.45, 1.4, 0.35], "contact_time_s": 2.0}},
            [0.4, 1.2, 0.45],
        ),
    ):
        req = request_from_json(body)
        first = splicer.splice(req)
        info = first.report["hands"]["left"]
        switch = round((info["start_time_s"] + 0.25) * first.clip.fps)  # the hand is on its way
        moved = splicer.resplice(req, first, switch, "left", new_target)
        steps, peaks = {}, {}
        for label, result in (("without", first), ("with", moved)):
            eff = effector_path(result.clip, splicer, "left", "palm")
            acc = np.diff(eff, n=2, axis=0) * result.clip.fps**2  # acc[i]: at frame i + 1
            jump = np.linalg.norm(np.diff(acc, axis=0), axis=1)  # jump[i]: from frame i + 1 to i + 2
            steps[label] = float(jump[switch - 3 : switch + 1].max())
            peaks[label] = float(np.linalg.norm(acc[switch - 1 : switch + 3], axis=1).max())
        out[name] = {
            "acc_step_with_update": steps["with"],
            "acc_step_without": steps["without"],
            "acc_before_mps2": float(np.linalg.norm(acc[switch - 3])),
            "acc_after_with_update_mps2": peaks["with"],
            "acc_after_without_mps2": peaks["without"],
            "frame": int(switch),
        }
    return out


def seam_stats(splicer, locomotion: str) -> dict:
    from motion_stats import upper_body_acceleration_deg_s2
    from motionsplice.method.request import request_from_json

    clip = splicer.splice(request_from_json({"locomotion": locomotion, "duration_s": 4.0})).clip
    period = splicer.db.locomotion[locomotion].clip.num_frames - 1
    acc = upper_body_acceleration_deg_s2(clip, splicer.partition)
    seams = np.arange(period, clip.num_frames - 2, period)
    at_seams = [float(np.nanmax(acc[max(s - 2, 0) : s + 2])) for s in seams]
    return {"seam_over_median": float(np.max(at_seams) / np.nanmedian(acc)), "seams": len(seams)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cmu-dir", default=None)
    parser.add_argument("--builtin", default=None, help="database source for the built-in one (default: generate)")
    parser.add_argument("--no-strips", action="store_true")
    parser.add_argument("--hull-samples", type=int, default=40)
    args = parser.parse_args()
    started = time.perf_counter()
    splicers = load_splicers(MODES, args.cmu_dir, args.builtin)
    results: dict = {"cases": {}, "hull": {}, "clamp": {}, "update": {}, "seam": {}, "sweep": {}}
    for name, case in CASES.items():
        for mode in MODES:
            key = (case["db"], mode)
            if key not in splicers:
                continue
            results["cases"].setdefault(name, {})[mode] = case_stats(splicers[key], case)
    for mode in MODES:
        builtin = splicers[("builtin", mode)]
        results["clamp"][mode] = honest_clamp(builtin)
        results["update"][mode] = update_step(builtin)
        results["hull"].setdefault("builtin walk left reach", {})[mode] = hull_reachability(
            builtin, "left", "reach", "walk", args.hull_samples, 1
        )
        results["hull"].setdefault("builtin walk right punch", {})[mode] = hull_reachability(
            builtin, "right", "punch", "walk", args.hull_samples, 3
        )
        if ("cmu", mode) in splicers:
            cmu = splicers[("cmu", mode)]
            results["hull"].setdefault("cmu walk right punch", {})[mode] = hull_reachability(
                cmu, "right", "punch", "walk", args.hull_samples, 2
            )
            results["seam"].setdefault("cmu run", {})[mode] = seam_stats(cmu, "run")
        results["seam"].setdefault("builtin run", {})[mode] = seam_stats(builtin, "run")
        results["sweep"][mode] = transition_sweep(builtin)
    results["seconds"] = time.perf_counter() - started
    print_table(results)
    OUT.mkdir(exist_ok=True)
    (OUT / "naturalness.json").write_text(json.dumps(results, indent=1))
    print(f"wrote {OUT / 'naturalness.json'}")
    if not args.no_strips:
        from strips import render

        for name, case in CASES.items():
            for mode in MODES:
                key = (case["db"], mode)
                if key in splicers:
                    splicer = splicers[key]
                    result = run_case(splicer, case)
                    plain = splicer.splice(plain_request(case)).clip
                    print(render(f"{name}_{mode}", result, plain, splicer))


def print_table(results: dict) -> None:
    def row(label: str, values: dict) -> None:
        cells = []
        for mode in MODES:
            v = values.get(mode)
            cells.append("-" if v is None else (f"{v:9.2f}" if isinstance(v, float) else f"{v!s:>9}"))
        print(f"{label:58s} " + "  ".join(cells))

    print(f"{'':58s} " + "  ".join(f"{m:>9s}" for m in MODES))
    for name, per_mode in results["cases"].items():
        hands = per_mode[MODES[0]]["hands"]
        for hand in hands:

            def pick(*path, per_mode=per_mode, hand=hand):
                out = {}
                for mode in MODES:
                    node = per_mode.get(mode, {}).get("hands", {}).get(hand)
                    for key in path:
                        node = None if node is None else node.get(key)
                    out[mode] = node
                return out

            print(f"-- {name} {hand}")
            row("  twist std ratio (spliced / plain, during action)", pick("trunk", "twist_std_ratio"))
            row("  gait twist share (plain twist's coefficient)", pick("trunk", "gait_twist_share"))
            row("  gait twist share (half-cycle pair)", pick("trunk", "paired_gait_share"))
            row("  lean change vs plain (deg)", pick("trunk", "lean_change_deg"))
            row(
                "  max bow / max turn vs plain (deg)",
                {m: f"{v['max_bow_deg']:.1f}/{v['max_turn_deg']:.1f}" if v else None for m, v in pick("trunk").items()},
            )
            row("  action's own largest elbow change in 0.3 s (deg)", pick("transitions", "source_elbow_change_deg"))
            row("  enter: elbow change in 0.3 s (deg)", pick("transitions", "enter", "elbow_change_deg"))
            row(
                "  enter: effector speed / faster of action, gait",
                pick("transitions", "enter", "speed_over_joined_peak"),
            )
            row("  exit: elbow change in 0.3 s (deg)", pick("transitions", "exit", "elbow_change_deg"))
            row(
                "  exit: effector speed / faster of action, gait", pick("transitions", "exit", "speed_over_joined_peak")
            )
            row("  tempo (times longer than captured, fitted)", pick("tempo", "tempo_ratio"))
            row("  report's time scale", pick("tempo", "reported_scale"))
            row("  finishes inside the clip", pick("tempo", "finishes_in_clip"))
            if pick("direction")[MODES[0]] is not None:
                row("  punch elevation change (deg)", pick("direction", "elevation_change_deg"))
                row("  punch azimuth change (deg)", pick("direction", "azimuth_change_deg"))
                row("  fist over head at apex (m)", pick("direction", "fist_over_head_m"))
            if pick("contact")[MODES[0]] is not None:
                row("  within 2 cm of the target (ms)", pick("contact", "within_2cm_ms"))
                row("  effector speed at contact (m/s)", pick("contact", "speed_at_contact_mps"))
                row("  largest acc within 0.4 s of contact (m/s2)", pick("contact", "acc_near_contact_max_mps2"))
                row("  ... over the action's p95", pick("contact", "acc_near_contact_over_action_p95"))
                row("  fingertip to target at contact (m)", pick("contact", "fingertip_to_target_m"))
                row("  report - frames contact error (m)", pick("contact", "reported_minus_measured_m"))
    for name, per_mode in results["hull"].items():
        row(f"hull: {name}, reached / sampled", {m: f"{v['reached']}/{v['sampled']}" for m, v in per_mode.items()})
    row("clamped target 40 cm out: reported error (m)", {m: v["reported_error_m"] for m, v in results["clamp"].items()})
    row("clamped target 40 cm out: measured error (m)", {m: v["measured_error_m"] for m, v in results["clamp"].items()})
    for kind in ("walk", "idle"):
        row(
            f"update ({kind}): effector acc step at switch, with/without (m/s2)",
            {
                m: f"{v[kind]['acc_step_with_update']:.1f}/{v[kind]['acc_step_without']:.1f}"
                for m, v in results["update"].items()
            },
        )
    for name, per_mode in results["seam"].items():
        row(f"seam: {name} upper-body acc at seams / median", {m: v["seam_over_median"] for m, v in per_mode.items()})
    for group in results["sweep"][MODES[0]]:
        for side in ("enter", "exit"):
            row(
                f"sweep: {group} ({results['sweep'][MODES[0]][group]['splices']}), {side} median / max / over 1.1",
                {
                    m: f"{v[group][side + '_median']:.2f}/{v[group][side + '_max']:.2f}/{v[group][side + '_over_1_1']}"
                    for m, v in results["sweep"].items()
                },
            )


if __name__ == "__main__":
    main()
