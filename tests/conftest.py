"""Shared fixtures: the real CMU clips beside the checkout (shared/mocap/cmu)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from motionsplice.core.bvh import CMU_UNIT_M, load_bvh
from motionsplice.core.clip import Clip

pytest_plugins = ["conftest_server"]  # live uvicorn server fixtures (tests/conftest_server.py)

CMU_CLIP_NAMES = ("16_21", "16_11", "16_35", "131_01", "143_23", "79_38")


def _cmu_dir() -> Path:
    override = os.environ.get("MOTIONSPLICE_CMU_DIR")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[1].parent / "shared" / "mocap" / "cmu"


@pytest.fixture(scope="session")
def cmu_dir() -> Path:
    """Folder of the CMU BVH clips (env MOTIONSPLICE_CMU_DIR overrides); skips if absent."""
    folder = _cmu_dir()
    if not all((folder / f"{name}.bvh").is_file() for name in CMU_CLIP_NAMES):
        pytest.skip(f"CMU clips not found in {folder} (set MOTIONSPLICE_CMU_DIR)")
    return folder


@pytest.fixture(scope="session")
def cmu_clips(cmu_dir: Path) -> dict[str, Clip]:
    """All six CMU clips in metres, keyed by file stem ("16_21", ...), loaded once per session.

    Frames are as in the files (frame 0 of 16_21/16_35/79_38/143_23 is a T-pose reference).
    Clips are immutable dataclasses; do not modify their arrays in place.
    """
    return {name: load_bvh(cmu_dir / f"{name}.bvh", scale=CMU_UNIT_M) for name in CMU_CLIP_NAMES}


# -- no test writes into tracked files ------------------------------------------------------------
def _tracked_changes() -> dict[str, str]:
    """Modified tracked files -> their content hash (empty outside a git checkout)."""
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    try:
        names = subprocess.run(
            ["git", "diff", "--name-only", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return {}
    if not names:
        return {}
    hashes = subprocess.run(
        ["git", "hash-object", "--", *names], cwd=repo, capture_output=True, text=True, check=False
    ).stdout.split()
    return dict(zip(names, hashes, strict=False))


def pytest_sessionstart(session):
    session.config._tracked_before = _tracked_changes()


def pytest_sessionfinish(session, exitstatus):
    before = getattr(session.config, "_tracked_before", None)
    if before is None or hasattr(session.config, "workerinput"):
        return
    written = sorted(name for name, digest in _tracked_changes().items() if before.get(name) != digest)
    if written:
        session.config.get_terminal_writer().line(f"tests wrote into tracked files: {written}", red=True)
        session.exitstatus = 1
