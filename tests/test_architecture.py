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
