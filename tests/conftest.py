"""Shared test fixtures.

``shared_dir`` is the ``../shared`` folder beside the repository (paper, facts, conformance data).
Tests that need it skip with a clear reason when it is absent; its data is never copied here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = REPO_ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED_DIR.is_dir():
        pytest.skip(f"../shared is absent (looked for {SHARED_DIR}); it holds external test data")
    return SHARED_DIR
