"""Splicer compute time per request, per stage, on the built-in database (and the CMU manifest).

Cases (4 s, 60 fps unless said; every target sampled inside the hull the splice tests):
  walk_both       walk, left reach beside the path + right reach further on (two IPB solves)
  walk_reach_drink walk, left reach + right drink (one IPB solve, one gesture)
  run_reach       run, left reach
  idle_reach      idle, left reach (earliest-contact rule)
  walk_1.95m      walk_both on a 1.95 m character (scaled database view, cached after first use)
  resplice        walk_both re-spliced toward a new left target from frame 60
  cmu_walk_drink  CMU walk (16_21) with the right drink, if the CMU clips are present

Accuracy sweeps, for the walk, the run and idle: 30 seeded targets sampled inside the
locomotion's left-reach hull (contact at 2.0 s, GET /v1/action-spaces/left?locomotion=):
blending error before the IK touch-up (IPB final error), iterations, converged share, the
touch-up's largest joint turn (median) and limited share, the largest hand-target distance
through the hold, and the finished motion's contact error (share under 2 cm); unreachable
targets are counted, not splices.

Each case runs once to warm caches (placed locomotion, height views), then `--runs` times;
we report the median wall time and CPU time (time.process_time: steadier on a shared busy
machine; BLAS pinned to one thread, as the server runs, so no idle helper thread's spinning
counts), the median per-stage split from the report's timing_ms (time_alignment, layered,
blending; "other" = placement, composition, touch-up bookkeeping, report), and the share of
each of the three paper stages (the paper: 12% / 52% / 36%). Goal (issue 15): walk_both in 10 ms.

Heights (issue 15): a client cycling through 100 character heights (1.45-2.44 m, each new to a
fresh Splicer: its first splice at that height) against the same request repeated at one height;
medians and their ratio (targets inside each height's hull, computed on a separate Splicer).

Side by side: walk_both and the height cycle measured in worker processes alternating between
this checkout, this checkout on its numpy paths (MOTIONSPLICE_KERNELS=numpy: without numba's
compiled kernels, what every splice ran before them) and, with --compare DIR (e.g. an exported
checkout of main), DIR's `service/` (same bench code, same machine load): medians and ratios.

Run: .venv/bin/python bench/splicer.py [--runs 15] [--compare /tmp/main]   -> table, bench/out/splicer.json
     .venv/bin/python bench/splicer.py --profile   -> cProfile of walk_both (nothing written)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from motionsplice.core.clip import character_frame, from_character_frame
from motionsplice.data.builtin.database import build_builtin_database
from motionsplice.errors import UnreachableTargetError
from motionsplice.method.request import Character
from motionsplice.method.splicer import HandTask, Splicer, SpliceRequest
from motionsplice.server.blas import pin_blas_threads

ROOT = Path(__file__).resolve().parents[1]
GOAL_MS = 10.0  # issue 15: a splice inside a game frame or two
PAPER_SHARE = {"time_alignment": 0.12, "layered": 0.52, "blending": 0.36}  # the paper's split of its stages
HEIGHTS = [round(1.45 + 0.01 * i, 2) for i in range(100)]


def _cmu_dir() -> Path:
    override = os.environ.get("MOTIONSPLICE_CMU_DIR")
    return Path(override) if override else ROOT.parent / "shared" / "mocap" / "cmu"


def _target(
    splicer: Splicer, hand: str, locomotion: str, contact_s: float, seed: int, height_m: float = 1.75, other=None
):
    """A world point inside the hull the splice tests (GET /v1/action-spaces/{hand}?locomotion=
    &other_action=), placed at the locomotion's character frame at contact_s."""
    space = splicer.action_space(hand, "reach", height_m, locomotion=locomotion, other_action=other)
    plain = splicer.splice(SpliceRequest(locomotion, 4.0, character=Character(height_m))).clip
    origins, headings = character_frame(plain, splicer.partition)
    f = round(contact_s * plain.fps)
    return from_character_frame(space.sample_interior(1, seed)[0], origins[f], headings[f])


def _reach(
    splicer: Splicer, hand: str, locomotion: str, contact_s: float, seed: int, height_m: float = 1.75, other=None
):
    return HandTask("reach", tuple(_target(splicer, hand, locomotion, contact_s, seed, height_m, other)), contact_s)


def _cases(splicer: Splicer) -> dict:
    left, right = (
        _reach(splicer, "left", "walk", 1.5, 1, other="reach"),
        _reach(splicer, "right", "walk", 2.8, 2, other="reach"),
    )
    both = SpliceRequest("walk", 4.0, left=left, right=right)
    tall = SpliceRequest(
        "walk",
        4.0,
        character=Character(1.95),
        left=_reach(splicer, "left", "walk", 1.5, 1, 1.95, "reach"),
        right=_reach(splicer, "right", "walk", 2.8, 2, 1.95, "reach"),
    )
    return {
        "walk_both": lambda: splicer.splice(both),
        "walk_reach_drink": lambda: splicer.splice(
            SpliceRequest(
                "walk", 4.0, left=_reach(splicer, "left", "walk", 1.5, 1, other="drink"), right=HandTask("drink")
            )
        ),
        "run_reach": lambda: splicer.splice(SpliceRequest("run", 4.0, left=_reach(splicer, "left", "run", 2.0, 3))),
        "idle_reach": lambda: splicer.splice(SpliceRequest("idle", 4.0, left=_reach(splicer, "left", "idle", 1.5, 4))),
        "walk_1.95m": lambda: splicer.splice(tall),
        "resplice": _resplice_case(splicer, both),
    }


def _resplice_case(splicer: Splicer, request: SpliceRequest):
    previous = splicer.splice(request)
    target = _target(splicer, "left", "walk", 1.7, 5, other="reach")
    return lambda: splicer.resplice(request, previous, 60, "left", target)


def _measure(fn, runs: int) -> dict:
    result = fn()  # warm-up (caches)
    wall, cpu, stages = [], [], {}
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        for k, v in result.report["timing_ms"].items():
            stages.setdefault(k, []).append(v)
    median = {k: statistics.median(v) for k, v in stages.items()}
    paper = {k: median.get(k, 0.0) for k in ("time_alignment", "layered", "blending")}
    paper_total = sum(paper.values()) or 1.0
    errors = {h: info["contact_error_m"] for h, info in result.report["hands"].items()}
    return {
        "wall_ms_median": statistics.median(wall),
        "cpu_ms_median": statistics.median(cpu),
        "wall_ms_min": min(wall),
        "cpu_ms_min": min(cpu),  # the least disturbed run: steadier than the median on a shared machine
        "stage_ms_median": median,
        "other_ms_median": median["total"] - paper_total,
        "paper_stage_share": {k: v / paper_total for k, v in paper.items()},
        "contact_error_m": errors,
        "ipb_iterations": {h: info["ipb"]["iterations"] for h, info in result.report["hands"].items()},
    }


def height_cycle(db, heights: list[float]) -> dict:
    """walk_both's first splice at each of `heights` (a fresh Splicer: every height new) against the
    same request repeated at one height; wall times (ms), medians."""
    aux = Splicer(db)  # targets inside each height's hull, computed apart from the measured Splicer

    def request(height: float) -> SpliceRequest:
        return SpliceRequest(
            "walk",
            4.0,
            character=Character(height),
            left=_reach(aux, "left", "walk", 1.5, 1, height, "reach"),
            right=_reach(aux, "right", "walk", 2.8, 2, height, "reach"),
        )

    requests = [request(h) for h in heights]
    one = request(1.75)
    fresh = Splicer(db)
    fresh.splice(one)  # the base's caches warm, as on a server that has served the default height
    cycling, same = [], []
    for req in requests:
        t0 = time.perf_counter()
        fresh.splice(req)
        cycling.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        fresh.splice(one)
        same.append((time.perf_counter() - t0) * 1e3)
    return {
        "heights": len(heights),
        "cycling_ms_median": statistics.median(cycling),
        "cycling_ms_max": max(cycling),
        "one_height_ms_median": statistics.median(same),
        "ratio": statistics.median(cycling) / statistics.median(same),
    }


def profile_walk_both(splices: int = 10, top: int = 15) -> None:
    """cProfile of walk_both (after a warm-up): total and the functions with the most own time."""
    import cProfile
    import pstats

    fn = _cases(Splicer(build_builtin_database()))["walk_both"]
    fn()
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(splices):
        fn()
    profiler.disable()
    stats = pstats.Stats(profiler)
    print(f"walk_both x {splices} under cProfile: {stats.total_tt:.3f} s, {stats.total_calls} calls")
    stats.sort_stats("tottime").print_stats(top)


def _worker(runs: int, heights: int) -> None:
    """One side of --compare: walk_both and the height cycle, JSON on stdout."""
    db = build_builtin_database()
    splicer = Splicer(db)
    both = _measure(_cases(splicer)["walk_both"], runs)
    print(json.dumps({"walk_both": both, "heights": height_cycle(db, HEIGHTS[:heights])}))


def compare(sides: dict[str, tuple[Path, dict]], runs: int, rounds: int, heights: int) -> dict:
    """walk_both and the height cycle in alternating worker processes, one per side: name ->
    (a checkout's service/, extra environment), e.g. this checkout with MOTIONSPLICE_KERNELS=numpy
    (the numpy paths, its previous implementation) or another checkout. Ratios are each side's
    median over this checkout's ("this")."""
    got: dict[str, list[dict]] = {k: [] for k in sides}
    for _ in range(rounds):
        for name, (service, extra_env) in sides.items():
            env = dict(os.environ, PYTHONPATH=str(service), **extra_env)
            cmd = [sys.executable, __file__, "--worker", "--runs", str(runs), "--heights", str(heights)]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
            got[name].append(json.loads(out.strip().splitlines()[-1]))
    result: dict = {
        "sides": {name: {"service": str(service), "env": env} for name, (service, env) in sides.items()},
        "rounds": rounds,
        "runs": runs,
        "heights": heights,
    }
    for name, rows in got.items():
        result[name] = {
            "walk_both_cpu_ms_median": statistics.median(r["walk_both"]["cpu_ms_median"] for r in rows),
            "walk_both_wall_ms_median": statistics.median(r["walk_both"]["wall_ms_median"] for r in rows),
            "walk_both_cpu_ms_min": min(r["walk_both"]["cpu_ms_min"] for r in rows),
            "walk_both_stage_ms": rows[0]["walk_both"]["stage_ms_median"],
            "height_cycle_ms_median": statistics.median(r["heights"]["cycling_ms_median"] for r in rows),
            "height_ratio": statistics.median(r["heights"]["ratio"] for r in rows),
        }
    this = result["this"]
    for name in sides:
        if name != "this":
            side = result[name]
            side["walk_both_cpu_over_this"] = side["walk_both_cpu_ms_median"] / this["walk_both_cpu_ms_median"]
            side["walk_both_cpu_min_over_this"] = side["walk_both_cpu_ms_min"] / this["walk_both_cpu_ms_min"]
            side["height_cycle_over_this"] = side["height_cycle_ms_median"] / this["height_cycle_ms_median"]
    return result


def print_compare(cmp: dict) -> None:
    for name, side in cmp["sides"].items():
        r = cmp[name]
        ratio = ""
        if name != "this":
            ratio = (
                f"; {r['walk_both_cpu_over_this']:.2f}x this (of the least: {r['walk_both_cpu_min_over_this']:.2f}x),"
                f" new height {r['height_cycle_over_this']:.2f}x"
            )
        print(
            f"{name:6} ({side['service']} {side['env'] or ''}): walk_both CPU {r['walk_both_cpu_ms_median']:.1f} ms "
            f"(least {r['walk_both_cpu_ms_min']:.1f}, wall {r['walk_both_wall_ms_median']:.1f}), new height "
            f"{r['height_cycle_ms_median']:.1f} ms = {r['height_ratio']:.2f}x one height{ratio}"
        )
    print(f"({cmp['rounds']} alternating rounds of {cmp['runs']} splices)")


def accuracy_sweep(splicer: Splicer, locomotion: str = "walk", count: int = 30, seed: int = 5) -> dict:
    """Left reaches at 2.0 s to seeded targets inside the locomotion's splice hull: what the blend
    in context leaves (IPB), what the hold's IK does about it, and the finished contact."""
    space = splicer.action_space("left", "reach", 1.75, locomotion=locomotion)
    plain = splicer.splice(SpliceRequest(locomotion, 4.0)).clip
    origins, headings = character_frame(plain, splicer.partition)
    f = round(2.0 * plain.fps)
    rows, unreachable = [], 0
    for point in space.sample_interior(count, seed):
        target = from_character_frame(point, origins[f], headings[f])
        try:
            report = splicer.splice(SpliceRequest(locomotion, 4.0, left=HandTask("reach", tuple(target), 2.0))).report
        except UnreachableTargetError:
            unreachable += 1
            continue
        info = report["hands"]["left"]
        rows.append(
            (
                info["ipb"]["final_error_m"],
                info["ipb"]["iterations"],
                info["ipb"]["converged"],
                info["touch_up"]["limited"],
                info["contact_error_m"],
                info["touch_up"]["max_deg"],
                info["touch_up"]["max_error_m"],
            )
        )
    arr = np.array(rows, dtype=float)
    return {
        "targets": count,
        "unreachable": unreachable,
        "ipb_final_error_m_median": float(np.median(arr[:, 0])),
        "ipb_final_error_m_max": float(arr[:, 0].max()),
        "ipb_iterations_mean": float(arr[:, 1].mean()),
        "ipb_converged_share": float(arr[:, 2].mean()),
        "touch_up_limited_share": float(arr[:, 3].mean()),
        "touch_up_max_deg_median": float(np.median(arr[:, 5])),
        "hold_error_m_max": float(arr[:, 6].max()),
        "contact_error_m_median": float(np.median(arr[:, 4])),
        "contact_error_m_max": float(arr[:, 4].max()),
        "contact_under_2cm_share": float(np.mean(arr[:, 4] < 0.02)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--compare", type=Path, help="another checkout whose service/ to measure side by side")
    parser.add_argument("--rounds", type=int, default=3, help="side by side: alternating rounds of workers")
    parser.add_argument("--heights", type=int, default=len(HEIGHTS), help="heights in the cycle (at most 100)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--profile", action="store_true", help="only cProfile 10 walk_both splices: top 15 by own time")
    args = parser.parse_args()
    # one BLAS thread per process, as the server runs (MOTIONSPLICE_BLAS_THREADS): OpenBLAS's idle
    # helper threads spin, and their CPU time would count as the splice's (the workers inherit it)
    pin_blas_threads(1)
    if args.worker:
        _worker(args.runs, args.heights)
        return
    if args.profile:
        profile_walk_both()
        return
    t0 = time.perf_counter()
    db = build_builtin_database()
    t1 = time.perf_counter()
    splicer = Splicer(db)
    t2 = time.perf_counter()
    out = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()},
        "runs": args.runs,
        "goal_ms": GOAL_MS,
        "builtin_build_s": t1 - t0,
        "splicer_init_s": t2 - t1,
        "cases": {},
    }
    for name, fn in _cases(splicer).items():
        out["cases"][name] = _measure(fn, args.runs)
    for locomotion in ("walk", "run", "idle"):
        out[f"accuracy_{locomotion}_left_reach"] = accuracy_sweep(splicer, locomotion)
    out["height_cycle"] = hc = height_cycle(db, HEIGHTS[: args.heights])
    cmu = _cmu_dir()
    if (cmu / "16_21.bvh").is_file():
        from motionsplice.data.manifest import load_manifest

        c0 = time.perf_counter()
        cmu_splicer = Splicer(load_manifest(ROOT / "tests" / "data" / "cmu_manifest.toml", root=cmu))
        out["cmu_load_and_init_s"] = time.perf_counter() - c0
        out["cases"]["cmu_walk_drink"] = _measure(
            lambda: cmu_splicer.splice(SpliceRequest("walk", 4.0, right=HandTask("drink"))), args.runs
        )
    else:
        out["cmu_skipped"] = f"CMU clips not found in {cmu}"
    print(f"built-in build {out['builtin_build_s']:.2f} s, Splicer init {out['splicer_init_s']:.2f} s")
    print(
        f"{'case':18} {'wall ms':>8} {'cpu ms':>8} {'t_align':>8} {'layered':>8} {'blend':>8} {'other':>8}  errors (m)"
    )
    for name, r in out["cases"].items():
        st = r["stage_ms_median"]
        errs = ", ".join(f"{h}={e:.4f}" if e is not None else f"{h}=-" for h, e in r["contact_error_m"].items())
        print(
            f"{name:18} {r['wall_ms_median']:8.1f} {r['cpu_ms_median']:8.1f} {st['time_alignment']:8.2f} "
            f"{st['layered']:8.2f} {st['blending']:8.2f} {r['other_ms_median']:8.2f}  {errs}"
        )
    both = out["cases"]["walk_both"]
    out["walk_both_cpu_over_goal"] = both["cpu_ms_median"] / GOAL_MS
    print(
        f"walk_both: median CPU {both['cpu_ms_median']:.1f} ms = {out['walk_both_cpu_over_goal']:.2f} x the "
        f"{GOAL_MS:.0f} ms goal (wall {both['wall_ms_median']:.1f} ms, load {out['machine']['load'][0]:.1f}); "
        f"paper-stage shares "
        + ", ".join(f"{k} {v:.0%}" for k, v in both["paper_stage_share"].items())
        + " (the paper: "
        + ", ".join(f"{k} {v:.0%}" for k, v in PAPER_SHARE.items())
        + ")"
    )
    out["paper_stage_share"] = PAPER_SHARE
    print(
        f"heights: {hc['heights']} new heights median {hc['cycling_ms_median']:.1f} ms (max "
        f"{hc['cycling_ms_max']:.1f}), one height {hc['one_height_ms_median']:.1f} ms: {hc['ratio']:.2f}x"
    )
    # side by side: the numpy paths of this checkout (without numba's kernels), and --compare's
    sides = {"this": (ROOT / "service", {}), "numpy": (ROOT / "service", {"MOTIONSPLICE_KERNELS": "numpy"})}
    if args.compare is not None:
        sides["other"] = (args.compare / "service", {})
    out["compare"] = cmp = compare(sides, args.runs, args.rounds, min(args.heights, 10))
    print_compare(cmp)
    for locomotion in ("walk", "run", "idle"):
        acc = out[f"accuracy_{locomotion}_left_reach"]
        print(
            f"accuracy, {locomotion} ({acc['targets']} targets, {acc['unreachable']} unreachable): IPB error median "
            f"{acc['ipb_final_error_m_median'] * 100:.2f} cm, max {acc['ipb_final_error_m_max'] * 100:.2f} cm, "
            f"{acc['ipb_iterations_mean']:.1f} iterations, converged {acc['ipb_converged_share']:.0%}; touch-up "
            f"median {acc['touch_up_max_deg_median']:.1f} deg, limited {acc['touch_up_limited_share']:.0%}, hold "
            f"error max {acc['hold_error_m_max'] * 100:.1f} cm; contact error median "
            f"{acc['contact_error_m_median'] * 100:.3f} cm, max {acc['contact_error_m_max'] * 100:.2f} cm, under 2 cm "
            f"{acc['contact_under_2cm_share']:.0%}"
        )
    path = ROOT / "bench" / "out" / "splicer.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
