"""Lint is part of the suite: ruff (configured in pyproject.toml) finds nothing."""

import shutil
import subprocess
import sys

from conftest import ROOT


def test_ruff_check_passes():
    """`ruff check .` exits 0 (ruff is a test extra). Includes the kernel import ban (TID251)."""
    ruff = shutil.which("ruff") or [sys.executable, "-m", "ruff"]
    cmd = [ruff] if isinstance(ruff, str) else ruff
    proc = subprocess.run([*cmd, "check", "."], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
