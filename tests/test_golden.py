"""Golden splices: fixed requests whose frames change only on purpose (tests/golden/cases.py).

Bit-identical where the goldens were recorded on the same numpy, numba and CPU features (the
platform tag); elsewhere BLAS kernels may round differently, so the key joints' world
positions must then agree to 10 micrometres. So must the numpy paths the library falls back
to without numba (MOTIONSPLICE_KERNELS=numpy), replayed in a process of their own.
`python tests/golden/record.py` rewrites them when a change of behaviour is intended.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"
sys.path.insert(0, str(GOLDEN))

from cases import CASES, fingerprint, frames_digest, platform_tag, run_case  # noqa: E402

REPO = GOLDEN.parents[1]
POSITION_TOL_M = 1e-5


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN / "frames.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def builtin_splicer():
    from motionsplice.data.builtin.database import build_builtin_database
    from motionsplice.method.splicer import Splicer

    return Splicer(build_builtin_database())


@pytest.fixture(scope="module")
def cmu_splicer(cmu_dir):
    from motionsplice.data.manifest import load_manifest
    from motionsplice.method.splicer import Splicer

    return Splicer(load_manifest(REPO / "tests" / "data" / "cmu_manifest.toml", root=cmu_dir))


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_splice(name, golden, request):
    splicer = request.getfixturevalue(f"{name.split('/')[0]}_splicer")
    clip = run_case(splicer, CASES[name])
    expected = golden[f"{name}/positions"]
    got = fingerprint(clip)
    assert got.shape == expected.shape, f"{name}: {got.shape} frames x joints, golden {expected.shape}"
    deviation = float(np.abs(got.astype(float) - expected).max())
    assert deviation < POSITION_TOL_M, f"{name}: key joints moved by up to {deviation * 100:.4f} cm"
    if str(golden["platform"]) == platform_tag():
        assert frames_digest(clip) == str(golden[f"{name}/sha256"]), f"{name}: frames not bit-identical"


def test_golden_splices_without_the_compiled_kernels(golden, cmu_dir):
    """The numpy fallback (no numba) splices every golden case to the same motion: a fresh process
    with MOTIONSPLICE_KERNELS=numpy, the databases built there too."""
    import json
    import os
    import subprocess

    script = f"""
import json, sys
import numpy as np
sys.path.insert(0, {str(GOLDEN)!r})
from cases import CASES, fingerprint, run_case
from motionsplice.core import kernels
from motionsplice.data.builtin.database import build_builtin_database
from motionsplice.data.manifest import load_manifest
from motionsplice.method.splicer import Splicer
assert not kernels.ENABLED
manifest = {str(REPO / "tests" / "data" / "cmu_manifest.toml")!r}
splicers = {{"builtin": Splicer(build_builtin_database()),
            "cmu": Splicer(load_manifest(manifest, root={str(cmu_dir)!r}))}}
golden = np.load({str(GOLDEN / "frames.npz")!r})
print(json.dumps({{name: float(np.abs(fingerprint(run_case(splicers[name.split("/")[0]], case)).astype(float)
                   - golden[name + "/positions"]).max()) for name, case in CASES.items()}}))
"""
    env = dict(os.environ, MOTIONSPLICE_KERNELS="numpy")
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    deviations = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(deviations) == set(CASES)
    moved = {name: f"{d * 100:.4f} cm" for name, d in deviations.items() if not d < POSITION_TOL_M}
    assert not moved, f"the numpy paths move key joints: {moved}"
