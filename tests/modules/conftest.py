from __future__ import annotations

import pytest
from chain_helpers import load_domain

from umca.modules.domain import Domain


@pytest.fixture(scope="session")
def domain() -> Domain:
    return load_domain()
