"""Quaternion averages against the eigen-decomposition one the blends use (issue 15's question).

Markley's mean (the principal eigenvector of M = sum w q q^T) is what every blend computes. The
reference is numpy's eigh of M (`quat.weighted_average_eigh`, the previous implementation).
Cheaper candidates, measured here on the real example stacks (every action of the built-in
database and the CMU manifest, seeded random tetrahedra of each goal hull with Dirichlet
weights, every frame and joint):

  nlerp     hemisphere-aligned normalised weighted sum (no iteration)
  power k   nlerp refined by k power iterations v <- normalise(sum w (q.v) q), which converge to
            Markley's mean at the rate of the matrix's second to first eigenvalue
  squared   power iteration with M squared 4 times (eigh where it has not converged): what
            blends used before the certified sum (`quat._markley_power`)
  certified what blends use (`quat.weighted_average`): nlerp where a Davis-Kahan certificate puts
            it within NLERP_TOLERANCE_DEG of Markley's mean, `squared` elsewhere; timed on its
            numpy path and on the compiled kernel (numba), and its share of certified means

Reported: the largest angle (degrees) between each and the eigh mean, and the time of one
blend-sized call (one tetrahedron, a stack's frames x 14 joints: what an action track blends).
The issue's bar for a replacement is < 0.1 degrees.

Run: .venv/bin/python bench/quat_average.py [--trials 30]  -> table, bench/out/quat_average.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import timeit
from pathlib import Path

import numpy as np
from motionsplice.core import kernels, quat
from motionsplice.data.builtin.database import build_builtin_database
from motionsplice.method.splicer import Splicer

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = (0, 1, 2, 4, 8)


def refined_average(q: np.ndarray, w: np.ndarray, iterations: int) -> np.ndarray:
    """nlerp (iterations=0), then power iterations toward the principal eigenvector."""
    q = quat.align_hemisphere(q, q[int(np.argmax(w))])
    wb = w.reshape((-1,) + (1,) * (q.ndim - 1))
    v = np.sum(wb * q, axis=0)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    for _ in range(iterations):
        v = np.sum(wb * np.sum(q * v, axis=-1, keepdims=True) * q, axis=0)
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return quat.canonical(v)


def _name(k) -> str:
    return k if isinstance(k, str) else f"power {k}" if k else "nlerp"


def _databases() -> dict:
    out = {"builtin": build_builtin_database()}
    cmu = Path(os.environ.get("MOTIONSPLICE_CMU_DIR", ROOT.parent / "shared" / "mocap" / "cmu"))
    if (cmu / "16_21.bvh").is_file():
        from motionsplice.data.manifest import load_manifest

        out["cmu"] = load_manifest(ROOT / "tests" / "data" / "cmu_manifest.toml", root=cmu)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=30)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    out: dict = {"machine": {"python": platform.python_version(), "load": os.getloadavg()}, "max_deg": {}, "ms": {}}
    sample = None
    for name, db in _databases().items():
        worst: dict = dict.fromkeys(ITERATIONS, 0.0)
        worst["squared"] = worst["certified"] = 0.0
        certified = total = 0
        for model in Splicer(db)._views[1.0].actions.values():
            stack, space = model.stack, model.space
            if stack.num_examples < 2:
                continue
            for _ in range(args.trials):
                corners = space.tetrahedra[rng.integers(len(space.tetrahedra))] if space is not None else None
                corners = np.arange(stack.num_examples) if corners is None else corners
                w = rng.dirichlet(np.ones(len(corners)))
                q = stack.local_rot[corners]
                exact = quat.weighted_average_eigh(q, w)
                for k in ITERATIONS:
                    angle = float(np.degrees(quat.angle_between(exact, refined_average(q, w, k))).max())
                    worst[k] = max(worst[k], angle)
                squared = quat.canonical(quat._markley_power(q, w / w.sum()))
                worst["squared"] = max(worst["squared"], float(np.degrees(quat.angle_between(exact, squared)).max()))
                mean = quat.weighted_average(q, w)
                worst["certified"] = max(worst["certified"], float(np.degrees(quat.angle_between(exact, mean)).max()))
                certified += int(np.count_nonzero(np.all(np.abs(mean - refined_average(q, w, 0)) < 1e-12, axis=-1)))
                total += mean.size // 4
            if sample is None and space is not None:
                sample = (stack.local_rot[space.tetrahedra[0]][:, :, :14], rng.dirichlet(np.ones(4)))
        out["max_deg"][name] = {_name(k): v for k, v in worst.items()}
        out.setdefault("certified_share", {})[name] = certified / total
    q, w = sample
    calls = {
        "eigh": lambda: quat.weighted_average_eigh(q, w),
        "squared": lambda: quat._markley_power(q, w),
        "certified": lambda: quat.weighted_average(q, w),
    }
    calls.update({_name(k): (lambda k=k: refined_average(q, w, k)) for k in ITERATIONS})
    for method, fn in calls.items():
        out["ms"][method] = min(timeit.repeat(fn, number=10, repeat=5)) / 10 * 1e3
    if kernels.ENABLED:  # the certified mean's numpy path, the one without numba
        kernels.ENABLED = False
        out["ms"]["certified (numpy path)"] = min(timeit.repeat(calls["certified"], number=10, repeat=5)) / 10 * 1e3
        kernels.ENABLED = True
    out["kernels"] = kernels.NAME
    print(f"{'average':22} " + " ".join(f"{n + ' max deg':>16}" for n in out["max_deg"]) + f" {'ms a call':>10}")
    for method, ms in out["ms"].items():
        errors = out["max_deg"][next(iter(out["max_deg"]))]
        row = method.split(" ")[0] if method not in errors else method
        cells = " ".join(f"{(0.0 if row == 'eigh' else out['max_deg'][n][row]):16.5f}" for n in out["max_deg"])
        print(f"{method:22} {cells} {ms:10.3f}")
    print(f"blend-sized call: {q.shape[1]} frames x {q.shape[2]} joints, 4 examples; the bar is 0.1 degrees")
    print("certified sums: " + ", ".join(f"{n} {v:.1%}" for n, v in out["certified_share"].items()) + " of the means")
    path = ROOT / "bench" / "out" / "quat_average.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
