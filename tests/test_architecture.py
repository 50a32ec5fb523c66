"""The architecture of docs/architecture.md holds: layers, stage independence, the SDK's isolation, no cycles.

The contracts live in pyproject.toml ([tool.importlinter]); import-linter checks them on the
real import graph (every import in every module, including those inside functions).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_import_contracts_hold():
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(lint), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "BROKEN" not in proc.stdout and proc.stdout.count("KEPT") == 4, proc.stdout


def test_a_server_start_does_not_import_what_only_other_solvers_use():
    """scipy.optimize (0.15 s of a start) serves only solvers a server never calls by default."""
    script = "import sys, motionsplice.cli, motionsplice.server.app; print('scipy.optimize' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"
