"""Rewrite tests/golden/frames.npz from the current code (on purpose only; tests never call this).

.venv/bin/python tests/golden/record.py [--cmu-dir ../shared/mocap/cmu]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))

from cases import CASES, fingerprint, frames_digest, platform_tag, run_case  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cmu-dir", default=str(REPO.parent / "shared" / "mocap" / "cmu"))
    args = parser.parse_args()
    from motionsplice.data.builtin.database import build_builtin_database
    from motionsplice.data.manifest import load_manifest
    from motionsplice.method.splicer import Splicer

    splicers = {
        "builtin": Splicer(build_builtin_database()),
        "cmu": Splicer(load_manifest(REPO / "tests" / "data" / "cmu_manifest.toml", root=args.cmu_dir)),
    }
    arrays = {"platform": np.array(platform_tag())}
    for name, case in CASES.items():
        clip = run_case(splicers[name.split("/")[0]], case)
        arrays[f"{name}/sha256"] = np.array(frames_digest(clip))
        arrays[f"{name}/positions"] = fingerprint(clip)
        print(f"{name:42s} {clip.num_frames:4d} frames  {frames_digest(clip)[:16]}")
    np.savez_compressed(HERE / "frames.npz", **arrays)
    print(f"wrote {HERE / 'frames.npz'} ({(HERE / 'frames.npz').stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
