"""The paper's Fig. 9 as numbers: layered trunk interpolation vs limb transplanting.

k-fold cross-validation over the built-in database's two-handed samples (sample i is in fold
i % k): the weights are fitted on the other folds, the trunk of each held-out sample's
both-arms clip is predicted from its left-only and right-only clips, and the error is the
geodesic angle of every trunk joint's local rotation, in degrees, over all held-out frames
and trunk joints (mean, median, p95, max). Methods: the paper's constrained weights (eq. 3),
the unconstrained ("free") and additive variants, the influence fallback (no samples), and
the limb-transplant baseline (trunk from the left clip, the right clip, the base pose, or the
average). A second scenario, "one hand": the left-only (right-only) clip's trunk predicted from
its own layer and a neutral other layer, the case the splicer meets whenever one hand acts.

Also: spatial alignment residuals (built-in pairs, and the CMU drink on the walk if the clips
are present: one rotation per pair vs per frame), time alignment on the built-in idle, walk
and run, and the time per spliced frame of the stages the paper profiles (time alignment,
layered model, blending; the paper: 12% / 52% / 36%). Timings are medians of repeats on a
shared machine; compare ratios, not absolute numbers.

Run: .venv/bin/python bench/layered.py [--folds 4] [--repeats 7]   -> bench/out/layered.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from motionsplice.core.footsteps import detect_foot_contacts
from motionsplice.data.builtin.database import build_builtin_database
from motionsplice.method import layered_interpolation as li
from motionsplice.method import spatial_alignment as sa
from motionsplice.method import time_alignment as ta
from motionsplice.method.pseudo_blending import blend_clip, time_normalize

OUT = Path(__file__).resolve().parent / "out" / "layered.json"
LAYERED_MODES = ("constrained", "free", "additive", "influence")


def _stats(errors: list[np.ndarray]) -> dict:
    e = np.concatenate([x.reshape(-1) for x in errors])
    return {
        "mean_deg": float(e.mean()),
        "median_deg": float(np.median(e)),
        "p95_deg": float(np.percentile(e, 95)),
        "max_deg": float(e.max()),
        "count": int(e.size),
    }


def cross_validate(samples, partition, folds: int) -> dict:
    both: dict[str, list[np.ndarray]] = {}
    one_hand: dict[str, list[np.ndarray]] = {}
    moved: list[np.ndarray] = []
    weights_per_fold = []
    for fold in range(folds):
        fit = [s for i, s in enumerate(samples) if i % folds != fold]
        held_out = [s for i, s in enumerate(samples) if i % folds == fold]
        weights = {m: li.fit_trunk_weights(fit, partition, mode=m) for m in LAYERED_MODES}
        weights_per_fold.append({m: w.to_dict() for m, w in weights.items() if w.w_left is not None})
        for sample in held_out:
            base, left, right, truth = li.sample_trunks(sample, partition)
            moved.append(li.trunk_error_deg(base, truth) >= 0.5)
            for mode, w in weights.items():
                both.setdefault(mode, []).append(li.trunk_error_deg(li.layer_trunk(base, left, right, w), truth))
                one = one_hand.setdefault(mode, [])
                one.append(li.trunk_error_deg(li.layer_trunk(base, left, base, w), left))
                one.append(li.trunk_error_deg(li.layer_trunk(base, base, right, w), right))
            for variant in li.TRANSPLANT_VARIANTS:
                pred = li.transplant_trunk(base, left, right, variant)
                both.setdefault(f"transplant_{variant}", []).append(li.trunk_error_deg(pred, truth))
    both_stats = {k: _stats(v) for k, v in both.items()}
    # joint-frames where the true trunk moved at least 0.5 deg from the base (rest frames excluded)
    active = {k: _stats([e[m] for e, m in zip(v, moved, strict=True)]) for k, v in both.items()}
    # the trunk joints the model moves (LowerBack, Spine, Spine1 in the built-in model) alone
    moving = {k: _stats([e[:, :3] for e in v]) for k, v in both.items() if k in ("constrained", "free", "influence")}
    best_transplant = min(
        (k for k in both_stats if k.startswith("transplant_")), key=lambda k: both_stats[k]["mean_deg"]
    )
    ratios = {
        mode: {
            "mean": both_stats[mode]["mean_deg"] / both_stats[best_transplant]["mean_deg"],
            "p95": both_stats[mode]["p95_deg"] / both_stats[best_transplant]["p95_deg"],
        }
        for mode in LAYERED_MODES
    }
    return {
        "folds": folds,
        "samples": len(samples),
        "frames_per_sample": int(samples[0].both.num_frames),
        "trunk_joints": [partition_name for partition_name in _trunk_names(samples[0], partition)],
        "two_hands": both_stats,
        "two_hands_first_three_trunk_joints": moving,
        "two_hands_moved_joint_frames": active,
        "one_hand": {k: _stats(v) for k, v in one_hand.items()},
        "best_transplant": best_transplant,
        "ratio_to_best_transplant": ratios,
        "weights_last_fold": weights_per_fold[-1],
    }


def _trunk_names(sample, partition) -> list[str]:
    return [sample.both.skeleton.names[j] for j in partition.trunk]


def _median_time_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def stage_timings(db, repeats: int, frames: int = 240) -> dict:
    """Time per spliced frame of a `frames`-frame splice (4 s at 60 fps), per stage."""
    walk = db.locomotion["walk"]
    hand = "left"
    action = db.actions[hand]["reach"]
    examples = action.examples[:4]
    stack = time_normalize(examples)
    weights = np.full(len(examples), 1.0 / len(examples))
    trunk_weights = li.fit_trunk_weights(db.two_handed, db.partition, mode="constrained")
    rng = np.random.default_rng(0)
    base = np.tile(walk.clip.local_rot[:1, db.partition.trunk], (frames, 1, 1))
    left = li.from_deviation(base, rng.normal(scale=0.05, size=(frames, len(db.partition.trunk), 3)))
    right = li.from_deviation(base, rng.normal(scale=0.05, size=(frames, len(db.partition.trunk), 3)))
    per_request = {
        "time_alignment": _median_time_s(
            lambda: ta.time_align(walk.clip, walk.contacts, examples[0].clip, db.partition, hand), repeats
        ),
        "layered": _median_time_s(lambda: li.layer_trunk(base, left, right, trunk_weights), repeats),
        "layered_influence": _median_time_s(lambda: li.layer_trunk(base, left, right, li.influence_weights()), repeats),
        # blending one hand's action (4 examples) for the splice's frames
        "blending": _median_time_s(lambda: blend_clip(stack, weights), repeats) * frames / max(stack.num_frames, 1),
    }
    paper_stages = ("time_alignment", "layered", "blending")
    total = sum(per_request[k] for k in paper_stages)
    return {
        "frames": frames,
        "repeats": repeats,
        "ms_per_frame": {k: 1e3 * v / frames for k, v in per_request.items()},
        "share_of_three_stages": {k: per_request[k] / total for k in paper_stages},
        "paper_share": {"time_alignment": 0.12, "layered": 0.52, "blending": 0.36},
        "precompute_alignments_s": _median_time_s(lambda: sa.precompute_alignments(db), max(1, repeats // 3)),
    }


def splicer_timings(db, repeats: int) -> dict:
    """The composed pipeline's own per-stage timing (report["timing_ms"]), medians over requests."""
    try:
        from motionsplice.method.splicer import HandTask, Splicer, SpliceRequest
    except ImportError as err:  # the splicer is another module; the bench still runs without it
        return {"available": False, "error": str(err)}
    splicer = Splicer(db)
    requests = {
        "walk_reach_left_drink_right": SpliceRequest(
            locomotion="walk",
            left=HandTask("reach", np.array([0.5, 1.2, 2.0])),
            right=HandTask("drink"),
            on_unreachable="clamp",
        ),
        "run_punch_right": SpliceRequest(
            locomotion="run", right=HandTask("punch", np.array([-0.4, 1.4, 3.0])), on_unreachable="clamp"
        ),
    }
    out: dict = {"available": True}
    for name, request in requests.items():
        rows = [splicer.splice(request).report["timing_ms"] for _ in range(repeats)]
        median = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
        stages = ("time_alignment", "layered", "blending")
        total = sum(median[k] for k in stages)
        out[name] = {"median_ms": median, "share_of_three_stages": {k: median[k] / total for k in stages}}
    return out


def spatial_summary(db) -> dict:
    table = sa.precompute_alignments(db)
    before = np.array([a.rms_before_m for a in table.values()])
    after = np.array([a.rms_after_m for a in table.values()])
    angles = np.array([a.angle_deg for a in table.values()])
    out = {
        "builtin_pairs": len(table),
        "builtin_rms_before_m_median": float(np.median(before)),
        "builtin_rms_after_m_median": float(np.median(after)),
        "builtin_pairs_improved": int(np.count_nonzero(after < before)),
        "builtin_qr_angle_deg_median": float(np.median(angles)),
    }
    cmu = _cmu_dir()
    if (cmu / "16_21.bvh").is_file() and (cmu / "79_38.bvh").is_file():
        from motionsplice.core.body_partition import partition_skeleton
        from motionsplice.core.bvh import CMU_UNIT_M, load_bvh

        walk = load_bvh(cmu / "16_21.bvh", scale=CMU_UNIT_M).slice(1).resample(60.0)
        drink = load_bvh(cmu / "79_38.bvh", scale=CMU_UNIT_M).slice(1).resample(60.0)
        part = partition_skeleton(walk.skeleton)
        rows = {}
        for mode in sa.ALIGNMENT_MODES:
            for cloud in sa.CLOUDS:
                a = sa.align_upper_body(walk, drink, part, mode=mode, cloud=cloud)
                rows[f"{mode}/{cloud}"] = a.to_dict()
        pf = sa.align_upper_body(walk, drink, part, mode="per_frame")
        speed = np.degrees(
            2 * np.arcsin(np.clip(np.linalg.norm(_rel(pf.per_frame_qr[1:], pf.per_frame_qr[:-1]), axis=-1), 0, 1))
        )
        rows["per_frame_qr_speed_deg_per_s_median"] = float(np.median(speed) * 60.0)
        out["cmu_drink_on_walk"] = rows
    return out


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from motionsplice.core import quat

    return quat.mul(quat.conj(b), a)[..., :3]


def time_summary(db) -> dict:
    out = {}
    for hand in ("left", "right"):
        for action_id, action in db.actions[hand].items():
            clip = action.examples[0].clip
            for loco_id, loco in db.locomotion.items():
                r = ta.time_align(loco.clip, loco.contacts, clip, db.partition, hand)
                out[f"{loco_id}/{hand}/{action_id}"] = r.to_dict()
    if os.environ.get("MOTIONSPLICE_BENCH_CMU", "1") == "1":
        cmu = _cmu_dir()
        if (cmu / "16_21.bvh").is_file():
            from motionsplice.core.body_partition import partition_skeleton
            from motionsplice.core.bvh import CMU_UNIT_M, load_bvh

            clips = {
                n: load_bvh(cmu / f"{n}.bvh", scale=CMU_UNIT_M).slice(1).resample(60.0) for n in ("16_21", "16_35")
            }
            punch = load_bvh(cmu / "143_23.bvh", scale=CMU_UNIT_M).slice(1).resample(60.0).slice(0, 120)
            part = partition_skeleton(clips["16_21"].skeleton)
            for name, clip in clips.items():
                contacts = detect_foot_contacts(clip, part)
                for frame in ta.HAND_FRAMES:
                    r = ta.time_align(clip, contacts, punch, part, "right", frame=frame)
                    out[f"cmu_{name}/right/punch_143_23[0:120]/{frame}"] = r.to_dict()
    return out


def _cmu_dir() -> Path:
    override = os.environ.get("MOTIONSPLICE_CMU_DIR")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[1].parent / "shared" / "mocap" / "cmu"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--folds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    db = build_builtin_database()
    build_s = time.perf_counter() - t0
    result = {
        "bench": "layered",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "database": {"name": db.name, "build_s": build_s, "two_handed": len(db.two_handed)},
        "layered": cross_validate(db.two_handed, db.partition, args.folds),
        "timing": stage_timings(db, args.repeats),
        "splicer_timing": splicer_timings(db, max(3, args.repeats // 2)),
        "spatial_alignment": spatial_summary(db),
        "time_alignment": time_summary(db),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))

    lay = result["layered"]
    print(f"held-out trunk error over {lay['samples']} samples, {lay['folds']}-fold (degrees, all trunk joints)")
    print(f"{'method':24s} {'mean':>7s} {'median':>7s} {'p95':>7s} {'max':>7s}   one hand: mean / p95")
    for name, s in lay["two_hands"].items():
        one = lay["one_hand"].get(name)
        tail = f"   {one['mean_deg']:.3f} / {one['p95_deg']:.3f}" if one else ""
        print(f"{name:24s} {s['mean_deg']:7.3f} {s['median_deg']:7.3f} {s['p95_deg']:7.3f} {s['max_deg']:7.2f}{tail}")
    print("only joint-frames where the true trunk moved >= 0.5 deg:")
    for name, s in lay["two_hands_moved_joint_frames"].items():
        print(f"{name:24s} {s['mean_deg']:7.3f} {s['median_deg']:7.3f} {s['p95_deg']:7.3f} {s['max_deg']:7.2f}")
    print(f"best transplant: {lay['best_transplant']}")
    for mode, r in lay["ratio_to_best_transplant"].items():
        print(f"ratio {mode:12s} / best transplant: mean {r['mean']:.3f}, p95 {r['p95']:.3f}  (target <= 0.7)")
    tim = result["timing"]
    print("ms per spliced frame:", {k: round(v, 5) for k, v in tim["ms_per_frame"].items()})
    print(
        "share (ours):", {k: round(v, 3) for k, v in tim["share_of_three_stages"].items()}, "paper:", tim["paper_share"]
    )
    for name, row in result["splicer_timing"].items():
        if isinstance(row, dict):
            print(f"splicer {name}: median ms {row['median_ms']}, share {row['share_of_three_stages']}")
    sp = result["spatial_alignment"]
    print(
        f"spatial alignment, built-in: {sp['builtin_pairs_improved']}/{sp['builtin_pairs']} pairs improved, "
        f"median rms {sp['builtin_rms_before_m_median']:.4f} -> {sp['builtin_rms_after_m_median']:.4f} m"
    )
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
