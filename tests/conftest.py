"""Shared test helpers: scenario builders and history comparison."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
sys.path.insert(0, str(Path(__file__).parent))  # tests/reference importable as `reference`


def max_relative_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per column: max |a - b| over max |a| (0 where the column is identically zero)."""
    scale = np.abs(a).max(axis=0)
    diff = np.abs(a - b).max(axis=0)
    return np.where(scale > 0, diff / np.where(scale > 0, scale, 1.0), diff)


@pytest.fixture
def scenario_dir() -> Path:
    """The scenarios/ folder of the repository."""
    return SCENARIOS
