"""Shared test fixtures."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The workspace's shared folder sits beside the checkout (absent on some machines: tests using it skip).
SHARED = REPO.parent / "shared"


@pytest.fixture
def real_mini() -> Path:
    """Path of the real-mini Omni3D JSON (KITTI + SUN RGB-D frames); skips when the shared folder is absent."""
    path = SHARED / "data" / "real-mini" / "real_mini.json"
    if not path.exists():
        pytest.skip("shared/data/real-mini is not available")
    return path
