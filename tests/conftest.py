import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long-running test (deselect with -m 'not slow')")


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared data folder (``$UDGS_SHARED`` or ``<repo>/../shared``)."""
    return Path(os.environ.get("UDGS_SHARED", REPO / ".." / "shared")).resolve()
