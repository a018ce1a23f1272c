"""Console fixtures: the system Chromium (skip in one line if it truly is not there) and the e2e
``flights`` registry, so that a failing browser test prints every agent's log tail."""

from __future__ import annotations

import pytest
from e2e.conftest import flights, pytest_runtest_makereport  # noqa: F401  (fixtures shared with e2e)

from .support import find_chromium


@pytest.fixture(scope="session")
def chromium() -> str:
    path = find_chromium()
    if path is None:
        pytest.skip("chromium not found: apt-get install chromium chromium-driver (make test does it)")
    return path
