"""Shared fixtures. Add yours below; keep each one's job in its docstring."""

from __future__ import annotations

from collections.abc import AsyncIterator

import pytest

from umca.sitl_scripts.broker import MosquittoBroker


@pytest.fixture
async def mosquitto() -> AsyncIterator[MosquittoBroker]:
    """A real mosquitto on a free loopback port, as an object that can be stopped and restarted."""
    async with MosquittoBroker() as broker:
        yield broker


@pytest.fixture
async def mqtt_broker(mosquitto: MosquittoBroker) -> AsyncIterator[tuple[str, int]]:
    """``(host, port)`` of a real mosquitto on loopback, anonymous access, fresh per test."""
    yield mosquitto.host, mosquitto.port
