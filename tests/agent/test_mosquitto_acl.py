"""The example broker security (systemd/mosquitto-umca.acl) on a real mosquitto, with MqttLink
logging in as a vehicle: passwords required, each vehicle confined to its own topics."""

from __future__ import annotations

import asyncio
import json
import subprocess
from collections.abc import AsyncIterator
from pathlib import Path

import aiomqtt
import pytest

from umca.agent.config import MqttConfig
from umca.agent.mqtt import MqttLink
from umca.sitl_scripts.broker import MosquittoBroker

REPO = Path(__file__).resolve().parents[2]
ACL = REPO / "systemd" / "mosquitto-umca.acl"
pytestmark = pytest.mark.timeout(60)


@pytest.fixture
async def secured() -> AsyncIterator[MosquittoBroker]:
    broker = MosquittoBroker(allow_anonymous=False,
                             config_extra=f"password_file {{dir}}/passwd\nacl_file {ACL}\n")
    passwd = broker.directory / "passwd"
    for user, password in (("operator", "op-pw"), ("uav1", "uav1-pw"), ("uav2", "uav2-pw")):
        subprocess.run(["mosquitto_passwd", "-b", *([] if passwd.exists() else ["-c"]),
                        str(passwd), user, password], check=True, capture_output=True)
    async with broker:
        yield broker


async def test_vehicles_are_confined_to_their_own_topics(secured: MosquittoBroker) -> None:
    host, port = secured.host, secured.port
    with pytest.raises(aiomqtt.MqttError):
        async with aiomqtt.Client(host, port):
            pass  # anonymous clients are refused
    with pytest.raises(aiomqtt.MqttError):
        async with aiomqtt.Client(host, port, username="uav1", password="wrong"):
            pass

    config = MqttConfig(host=host, port=port, username="uav1", password="uav1-pw",
                        client_id="umca-uav1", reconnect_min_s=0.1, reconnect_max_s=0.2)
    async with aiomqtt.Client(host, port, username="operator", password="op-pw") as operator:
        await operator.subscribe("umca/#", qos=1)
        async with MqttLink(config, "uav1") as link:
            await link.wait_ready(timeout=5)
            await operator.publish("umca/uav1/events", b"for uav1", qos=1)
            async with asyncio.timeout(5):
                async for payload in link.messages():
                    assert payload == b"for uav1"
                    break
            await link.publish("status", {"v": 1, "state": "online"}, retain=True)
            await link.publish("plan", {"v": 1, "plan": {}}, retain=True)

            seen: dict[str, object] = {}
            async with asyncio.timeout(5):
                async for message in operator.messages:
                    seen[str(message.topic)] = json.loads(message.payload) \
                        if message.payload != b"for uav1" else message.payload
                    if "umca/uav1/plan" in seen:
                        break
            assert "umca/uav1/status" in seen

        async with aiomqtt.Client(host, port, username="uav1", password="uav1-pw") as uav1:
            await uav1.publish("umca/uav2/status", b"forged", qos=1)  # denied by the ACL
            await uav1.publish("umca/uav1/errors", b"sentinel", qos=1)
            async with asyncio.timeout(5):
                async for message in operator.messages:
                    assert str(message.topic) != "umca/uav2/status"
                    if message.payload == b"sentinel":
                        break

        async with aiomqtt.Client(host, port, username="uav2", password="uav2-pw") as uav2:
            await uav2.subscribe("umca/uav1/events", qos=1)  # not its events: never delivered
            await uav2.subscribe("umca/uav2/events", qos=1)
            await operator.publish("umca/uav1/events", b"not for uav2", qos=1)
            await operator.publish("umca/uav2/events", b"for uav2", qos=1)
            async with asyncio.timeout(5):
                async for message in uav2.messages:
                    assert message.payload == b"for uav2"
                    break
