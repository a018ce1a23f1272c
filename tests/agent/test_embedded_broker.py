"""The in-process amqtt broker that ``umca demo`` falls back to: enough for MqttLink's contract."""

from __future__ import annotations

import asyncio
import json

import aiomqtt
import pytest

from umca.agent.config import MqttConfig
from umca.agent.mqtt import MqttLink
from umca.sitl_scripts.broker import embedded_broker

pytestmark = pytest.mark.timeout(30)


async def test_link_works_through_the_embedded_broker() -> None:
    async with embedded_broker() as (host, port):
        config = MqttConfig(host=host, port=port, reconnect_min_s=0.1, reconnect_max_s=0.2)
        async with MqttLink(config, "uav1") as link:
            await link.wait_ready(timeout=5)
            async with aiomqtt.Client(host, port) as operator:
                await operator.publish("umca/uav1/events", b'{"v":1}', qos=1)
            async with asyncio.timeout(5):
                async for payload in link.messages():
                    assert payload == b'{"v":1}'
                    break
            await link.publish("status", {"v": 1, "state": "online"}, retain=True)
            while link.state.queued:
                await asyncio.sleep(0.01)
        async with aiomqtt.Client(host, port) as late:
            await late.subscribe("umca/uav1/status", qos=1)
            async with asyncio.timeout(5):
                async for message in late.messages:
                    assert json.loads(message.payload)["state"] == "offline"
                    break
