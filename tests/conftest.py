"""Shared fixtures. Golden cases come from ../shared/golden (see its README)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT.parent / "shared" / "golden"
ARTIFACTS = ROOT / "test-artifacts"


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    if not GOLDEN.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"golden cases missing at {GOLDEN}: CI must provide ../shared/golden")
        pytest.skip(f"golden cases not found at {GOLDEN} (../shared/golden beside the repo)")
    return GOLDEN


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
