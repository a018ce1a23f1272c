"""End-to-end fixtures: ``flights`` collects every flight of a test and, if the test fails,
prints each agent's log tail and the replies it published (pytest shows it with the failure)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from .harness import Flight


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):  # type: ignore[no-untyped-def]
    report = yield
    setattr(item, f"_e2e_{report.when}", report)
    return report


@pytest.fixture
def flights(request: pytest.FixtureRequest) -> Iterator[list[Flight]]:
    """Pass as ``registry=flights`` to ``flight(...)``; logs are printed when the test fails."""
    registry: list[Flight] = []
    yield registry
    report = getattr(request.node, "_e2e_call", None)
    if report is not None and report.failed:
        for f in registry:
            print(f"\n===== agent log tail ({f.flavour}, {f.directory}) =====\n{f.log_tail(80)}")
            print("===== replies =====")
            for reply in f.replies.values():
                print({k: v for k, v in reply.items() if k not in ("plan", "_wall")})
            if f.errors:
                print("===== errors =====")
                for e in f.errors:
                    print(e)
