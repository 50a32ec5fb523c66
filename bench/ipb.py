"""The paper's Fig. 10 as numbers: iterations of inverse pseudo-blending to reach 1 % displacement.

For each hand's reach space of the built-in database (and each CMU-manifest action space with
at least 5 non-coplanar apexes; the others are listed with the reason), 20 seeded targets per
target set, every method on the same targets:

- pseudo:  plain pseudo-blending (barycentric weights, no iteration)
- ipb:     the paper's eq. 4 (move the over-expressed pseudo-vertex; DESIGN.md Sec. 7)
- shift:   query shift q <- q + (P_G - P'_G), re-finding the tetrahedron
- secant:  query shift with a Broyden secant model, capped and backtracked (the default)
- inverse: inverse blending (SLSQP on the weights of the tetrahedron + nearest examples)

Target sets: "interior" (uniform in the hull, >= 2 cm inside its surface), "hull" (uniform in
the hull, no margin) and "reachable" (hand positions of random barycentric blends that lie in
the hull: targets that blending can reach). For targets no method reaches, "best_blend_m" is
a multi-start SLSQP optimum over the 12 nearest examples' weights: what any blend can do.

Reported per target and as mean/median: iterations (blend evaluations after the first),
convergence (|P_G - P'_G| / initial < 1 %, or < 0.1 mm), initial/final error, evaluations,
time (median of the run; shared machine: compare ratios). Also what the bounded two-bone
touch-up (<= 10 deg per joint) does to the default solver's residual. Plot: percentage displacement vs
iteration for every target and the mean, with the 1 % line (the best error so far, i.e. what
a solver stopped there returns; the secant's rejected, backtracked trials are not drawn).

Robustness (extra evidence, built-in only): the default solver on the interior sets of seeds
1..N (--robustness-seeds, default 20), each miss with its distance from the shoulder and best blend,
and the same solver without its stall stop beside it (converged, evaluations, mean error).

Run: .venv/bin/python bench/ipb.py [--targets 20] [--seed 11] [--robustness-seeds 20]
     -> bench/out/ipb.json, ipb.png
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from motionsplice.data.builtin.database import build_builtin_database
from motionsplice.method import pseudo_blending as pb
from motionsplice.method.action_space import ActionSpace, DegenerateActionSpaceError
from scipy.optimize import minimize

HERE = Path(__file__).resolve().parent
OUT = HERE / "out" / "ipb.json"
PLOT = HERE / "out" / "ipb.png"
MANIFEST = HERE.parent / "tests" / "data" / "cmu_manifest.toml"
INTERIOR_MARGIN_M = 0.02
PAPER_MEAN_ITERATIONS = 7.0


def best_blend_error(space: ActionSpace, evaluator, target: np.ndarray, starts: int = 3) -> float:
    """Multi-start SLSQP over the 12 nearest examples' weights: the least error blending allows."""
    near = np.argsort(np.linalg.norm(space.vertices - target, axis=1))[:12]
    rng = np.random.default_rng(0)
    best = np.inf

    def sq_error(x: np.ndarray) -> float:
        x = np.maximum(x, 0.0)
        w = np.zeros(space.num_vertices)
        w[near] = x / max(x.sum(), 1e-12)
        return float(np.sum((evaluator(w) - target) ** 2)) * 1e4

    for _ in range(starts):
        res = minimize(
            sq_error,
            rng.dirichlet(np.ones(len(near))),
            method="SLSQP",
            bounds=[(0.0, 1.0)] * len(near),
            constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1.0}],
            options={"maxiter": 100, "ftol": 1e-12},
        )
        best = min(best, float(np.sqrt(max(res.fun, 0.0) / 1e4)))
    return best


def run_space(space: ActionSpace, evaluator, targets: np.ndarray, with_best: bool) -> dict:
    per_method = {}
    for method in pb.METHODS:
        runs = [pb.solve_blend(space, evaluator, t, method=method) for t in targets]
        per_method[method] = runs
    summary = {}
    for method, runs in per_method.items():
        iterations = np.array([r.iterations for r in runs])
        converged = np.array([r.converged for r in runs])
        final = np.array([r.final_error_m for r in runs])
        summary[method] = {
            "converged": int(converged.sum()),
            "of": len(runs),
            "mean_iterations": float(iterations.mean()),
            "median_iterations": float(np.median(iterations)),
            "mean_iterations_converged": float(iterations[converged].mean()) if converged.any() else None,
            "mean_evaluations": float(np.mean([r.evaluations for r in runs])),
            "mean_initial_error_m": float(np.mean([r.initial_error_m for r in runs])),
            "mean_final_error_m": float(final.mean()),
            "median_final_error_m": float(np.median(final)),
            "max_final_error_m": float(final.max()),
            "median_time_ms": float(np.median([r.time_ms for r in runs])),
        }
    rows = []
    for i, target in enumerate(targets):
        row = {"target": [float(x) for x in target], "depth_m": float(space.depth(target))}
        for method, runs in per_method.items():
            r = runs[i]
            row[method] = {
                "iterations": r.iterations,
                "evaluations": r.evaluations,
                "converged": r.converged,
                "initial_error_m": r.initial_error_m,
                "final_error_m": r.final_error_m,
                "time_ms": r.time_ms,
                "history_m": [float(h) for h in r.history_m],
            }
            if method == pb.DEFAULT_METHOD:
                row["_weights"] = [float(x) for x in r.weights]
        if with_best and not any(per_method[m][i].converged for m in ("secant", "inverse")):
            row["best_blend_m"] = best_blend_error(space, evaluator, target)
        rows.append(row)
    return {"summary": summary, "targets": rows}


def robustness(space, evaluator, example, partition, hand: str, count: int, seeds: range) -> dict:
    """The default solver on `count` uniform interior targets for each of several seeds (extra
    evidence beside the fixed seed): per seed converged and mean iterations, and every miss with
    its distance from the shoulder (example 0's rest pose, character frame) and the best blend;
    beside it the same solver without its stall stop (evaluations it saves, what they cost)."""
    from motionsplice.core.clip import to_character_frame
    from motionsplice.method.action_space import clip_character_frame

    origin, heading = clip_character_frame(example.clip, 0, partition)
    upper_arm = int(example.clip.skeleton.parents[example.clip.skeleton.parents[partition.hand(hand)]])
    shoulder = to_character_frame(example.clip.global_positions()[0, upper_arm], origin, heading)
    per_seed, misses, stopped, unstopped = [], [], [], []
    for seed in seeds:
        targets = space.sample_interior(count, seed, INTERIOR_MARGIN_M)
        runs = [pb.solve_blend(space, evaluator, t) for t in targets]
        stopped += runs
        unstopped += [pb.solve_blend(space, evaluator, t, stall_evaluations=0) for t in targets]
        converged = sum(r.converged for r in runs)
        mean_it = float(np.mean([r.iterations for r in runs]))
        per_seed.append({"seed": seed, "converged": converged, "mean_iterations": mean_it})
        for t, r in zip(targets, runs, strict=True):
            if not r.converged:
                misses.append(
                    {
                        "seed": seed,
                        "target": [float(x) for x in t],
                        "shoulder_distance_m": float(np.linalg.norm(t - shoulder)),
                        "depth_m": float(space.depth(t)),
                        "initial_error_m": r.initial_error_m,
                        "final_error_m": r.final_error_m,
                        "best_blend_m": best_blend_error(space, evaluator, t),
                    }
                )
    meeting = sum(s["converged"] >= count - 1 and s["mean_iterations"] < PAPER_MEAN_ITERATIONS for s in per_seed)
    return {
        "seeds": [seeds.start, seeds.stop - 1],
        "targets_per_seed": count,
        "seeds_meeting_goal": meeting,
        "converged": int(sum(s["converged"] for s in per_seed)),
        "of": count * len(per_seed),
        "per_seed": per_seed,
        "misses": misses,
        "evaluations": int(sum(r.evaluations for r in stopped)),
        "final_error_m_mean": float(np.mean([r.final_error_m for r in stopped])),
        "without_stall_stop": {
            "converged": int(sum(r.converged for r in unstopped)),
            "evaluations": int(sum(r.evaluations for r in unstopped)),
            "final_error_m_mean": float(np.mean([r.final_error_m for r in unstopped])),
        },
    }


def touch_up_summary(space, stack, partition, hand: str, rows: list, max_angle_deg: float = 10.0) -> dict:
    """What the bounded two-bone touch-up does after the default solver, per target of a set."""
    from motionsplice.core.clip import from_character_frame
    from motionsplice.method.action_space import clip_character_frame
    from motionsplice.method.contact import effector_for, track_target

    before, after, limited = [], [], []
    for row in rows:
        weights = np.asarray(row["_weights"])
        blended = pb.blend_clip(stack, weights)
        origin, heading = clip_character_frame(blended.clip, blended.apex_frame, partition)
        world = from_character_frame(np.asarray(row["target"]), origin, heading)
        apex = blended.apex_frame
        wrist = effector_for(stack.skeleton, partition, hand, "wrist")
        _, info = track_target(blended.clip, partition, hand, wrist, world, (apex, apex), 12, max_angle_deg)
        before.append(info.contact_before_m)
        after.append(info.max_error_m)
        limited.append(info.limited)
        row["touch_up"] = info.to_dict()
    before, after = np.array(before), np.array(after)
    return {
        "max_angle_deg": max_angle_deg,
        "mean_before_m": float(before.mean()),
        "mean_after_m": float(after.mean()),
        "max_before_m": float(before.max()),
        "max_after_m": float(after.max()),
        "under_1mm_before": int(np.sum(before < 1e-3)),
        "under_1mm_after": int(np.sum(after < 1e-3)),
        "limited": int(np.sum(limited)),
    }


def evaluator_cost_us(evaluator, count: int, repeats: int = 200) -> float:
    rng = np.random.default_rng(0)
    times = []
    for _ in range(repeats):
        w = np.zeros(count)
        w[rng.choice(count, 4, replace=False)] = rng.dirichlet(np.ones(4))
        t0 = time.perf_counter()
        evaluator(w)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def bench_database(
    db, label: str, count: int, seed: int, min_examples: int, spaces_out: dict, skipped: list, robust_seeds=None
):
    for hand in ("left", "right"):
        for action_id, action in sorted(db.actions.get(hand, {}).items()):
            key = f"{label}/{hand}/{action_id}"
            if label == "builtin" and action.kind != "reach":
                continue
            if len(action.examples) < min_examples:
                skipped.append({"space": key, "reason": f"{len(action.examples)} examples (< {min_examples})"})
                continue
            try:
                space = ActionSpace.from_action(action, db.partition)
            except DegenerateActionSpaceError as e:
                skipped.append({"space": key, "reason": str(e)})
                continue
            stack = pb.time_normalize(action.examples)
            evaluator = pb.make_apex_evaluator(stack, db.partition, hand)
            target_sets = {
                "interior": space.sample_interior(count, seed, INTERIOR_MARGIN_M),
                "hull": space.sample_interior(count, seed + 1, 0.0),  # own draw, not interior's
                "reachable": pb.sample_blend_reachable(space, evaluator, count, seed),
            }
            entry = {
                "examples": len(action.examples),
                "tetrahedra": len(space.tetrahedra),
                "bounds": space.bounds.tolist(),
                "evaluator_us": evaluator_cost_us(evaluator, space.num_vertices),
                "sets": {},
            }
            for name, targets in target_sets.items():
                data = run_space(space, evaluator, targets, with_best=(name != "reachable"))
                data["touch_up"] = touch_up_summary(space, stack, db.partition, hand, data["targets"])
                for row in data["targets"]:
                    del row["_weights"]
                entry["sets"][name] = data
            if robust_seeds is not None and label == "builtin":
                entry["robustness"] = robustness(
                    space, evaluator, action.examples[0], db.partition, hand, count, robust_seeds
                )
            spaces_out[key] = entry


def plot(spaces: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in spaces if k.startswith("builtin/")][:2]
    sets = ("interior", "reachable")
    methods = ("ipb", "shift", "secant")
    fig, axes = plt.subplots(len(keys) * len(sets), len(methods), figsize=(13, 3.2 * len(keys) * len(sets)))
    axes = np.atleast_2d(axes)
    for row, (key, set_name) in enumerate((k, s) for k in keys for s in sets):
        rows = spaces[key]["sets"][set_name]["targets"]
        for col, method in enumerate(methods):
            ax = axes[row, col]
            curves = []
            for r in rows:
                h = np.minimum.accumulate(np.array(r[method]["history_m"]))  # best so far: what is returned
                pct = 100.0 * h / max(h[0], 1e-12)
                ax.plot(np.arange(len(pct)), np.maximum(pct, 1e-3), color="0.6", lw=0.8)
                curves.append(pct)
            longest = max(len(c) for c in curves)
            padded = np.array([np.pad(c, (0, longest - len(c)), mode="edge") for c in curves])
            ax.plot(np.arange(longest), np.maximum(padded.mean(axis=0), 1e-3), color="C3", lw=2, label="mean")
            ax.axhline(1.0, color="C0", ls="--", lw=1, label="1 %")
            s = spaces[key]["sets"][set_name]["summary"][method]
            ax.set_title(
                f"{key.split('/')[1]} {set_name}: {method}  {s['converged']}/{s['of']}, "
                f"mean it {s['mean_iterations']:.1f}",
                fontsize=9,
            )
            ax.set_yscale("log")
            ax.set_ylim(1e-3, 300)
            ax.set_xlim(0, min(longest - 1, 30))
            ax.set_xlabel("iteration")
            if col == 0:
                ax.set_ylabel("displacement (% of initial)")
            if row == 0 and col == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--min-examples", type=int, default=5)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--no-cmu", action="store_true")
    parser.add_argument("--robustness-seeds", type=int, default=20, help="built-in interior seeds 1..N (0: off)")
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)

    spaces: dict = {}
    skipped: list = []
    started = time.perf_counter()
    robust = range(1, args.robustness_seeds + 1) if args.robustness_seeds > 0 else None
    bench_database(
        build_builtin_database(), "builtin", args.targets, args.seed, args.min_examples, spaces, skipped, robust
    )
    if not args.no_cmu:
        cmu_dir = Path(os.environ.get("MOTIONSPLICE_CMU_DIR", HERE.parent.parent / "shared" / "mocap" / "cmu"))
        if (cmu_dir / "143_23.bvh").is_file():
            from motionsplice.data.manifest import load_manifest

            db = load_manifest(MANIFEST, root=cmu_dir)
            bench_database(db, "cmu", args.targets, args.seed, args.min_examples, spaces, skipped)
        else:
            skipped.append({"space": "cmu/*", "reason": f"CMU clips not found in {cmu_dir}"})

    result = {
        "about": "paper Fig. 10: iterations to 1 % displacement; see bench/ipb.py docstring",
        "default_method": pb.DEFAULT_METHOD,
        "paper_mean_iterations": PAPER_MEAN_ITERATIONS,
        "tolerance": pb.DEFAULT_TOLERANCE,
        "min_error_m": pb.DEFAULT_MIN_ERROR_M,
        "max_iterations": pb.DEFAULT_MAX_ITERATIONS,
        "interior_margin_m": INTERIOR_MARGIN_M,
        "targets_per_set": args.targets,
        "seed": args.seed,
        "spaces": spaces,
        "skipped": skipped,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "wall_s": time.perf_counter() - started,
    }
    args.out.write_text(json.dumps(result, separators=(",", ":")))
    plot(spaces, PLOT)

    print(
        f"{'space':24s} {'set':9s} {'method':8s} conv  mean_it  med_it  it|conv  evals  init_mm  final_mm(mean/med)  ms"
    )
    for key, entry in spaces.items():
        for set_name, data in entry["sets"].items():
            for method, s in data["summary"].items():
                conv_it = s["mean_iterations_converged"]
                print(
                    f"{key:24s} {set_name:9s} {method:8s} {s['converged']:2d}/{s['of']:<2d} "
                    f"{s['mean_iterations']:7.2f} "
                    f"{s['median_iterations']:7.1f} {conv_it if conv_it is not None else float('nan'):7.2f} "
                    f"{s['mean_evaluations']:6.1f} {s['mean_initial_error_m'] * 1e3:8.2f} "
                    f"{s['mean_final_error_m'] * 1e3:9.3f}/{s['median_final_error_m'] * 1e3:.3f} "
                    f"{s['median_time_ms']:7.2f}"
                )
            tu = data["touch_up"]
            print(
                f"{'':24s} {set_name:9s} touch-up (<= {tu['max_angle_deg']:.0f} deg/joint) after {pb.DEFAULT_METHOD}: "
                f"residual mean {tu['mean_before_m'] * 1e3:.2f} -> {tu['mean_after_m'] * 1e3:.2f} mm, max "
                f"{tu['max_before_m'] * 1e3:.1f} -> {tu['max_after_m'] * 1e3:.1f} mm, under 1 mm "
                f"{tu['under_1mm_before']} -> {tu['under_1mm_after']}, bound hit {tu['limited']}"
            )
            best = [r["best_blend_m"] for r in data["targets"] if "best_blend_m" in r]
            if best:
                print(
                    f"{'':24s} {set_name:9s} unreached by secant and inverse: {len(best)}; best blend error "
                    f"(mm): {', '.join(f'{b * 1e3:.1f}' for b in best)}"
                )
        rb = entry.get("robustness")
        if rb:
            print(
                f"{key:24s} robustness: interior, seeds {rb['seeds'][0]}-{rb['seeds'][1]} x {rb['targets_per_seed']}: "
                f"{rb['seeds_meeting_goal']}/{len(rb['per_seed'])} seeds with >= {rb['targets_per_seed'] - 1} "
                f"converged and mean < {PAPER_MEAN_ITERATIONS:.0f} it; converged {rb['converged']}/{rb['of']}; "
                "misses (shoulder distance m / best blend mm): "
                + ", ".join(f"{m['shoulder_distance_m']:.2f}/{m['best_blend_m'] * 1e3:.1f}" for m in rb["misses"])
            )
            off = rb["without_stall_stop"]
            print(
                f"{'':24s} robustness: {rb['evaluations']} evaluations, mean error "
                f"{rb['final_error_m_mean'] * 1e3:.2f} mm; without the stall stop converged "
                f"{off['converged']}/{rb['of']}, {off['evaluations']} "
                f"evaluations, mean error {off['final_error_m_mean'] * 1e3:.2f} mm"
            )
        print(f"{key:24s} evaluator {entry['evaluator_us']:.0f} us/call, {entry['examples']} examples")
    for s in skipped:
        print(f"skipped {s['space']}: {s['reason']}")
    print(f"wrote {args.out} and {PLOT} ({result['wall_s']:.1f} s)")


if __name__ == "__main__":
    main()
