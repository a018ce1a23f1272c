"""The flight rig's own parts (``umca.sitl_scripts.rig``); the e2e tests, the demo and the benchmarks
fly it whole."""

from __future__ import annotations

import aiomqtt

from umca.modules import contract
from umca.sitl_scripts.broker import MosquittoBroker
from umca.sitl_scripts.rig import Observer, agent_command


def test_the_agent_command_gives_only_what_is_set() -> None:
    assert agent_command("a.yaml") == ["--config", "a.yaml"]
    assert agent_command("a.yaml", mission="m.json", vehicle_id="uav2", mqtt_port=1884) == [
        "--config", "a.yaml", "--vehicle-id", "uav2", "--mqtt-port", "1884", "--mission", "m.json"]


async def test_the_observer_reads_on_after_payloads_that_are_not_objects() -> None:
    # A hostile or broken publisher on the vehicle's topics: JSON that is not an object, not JSON at all.
    async with MosquittoBroker() as broker, Observer(broker.host, broker.port, "uav1") as observer:
        topics = contract.Topics.for_vehicle(contract.PREFIX, "uav1")
        async with aiomqtt.Client(broker.host, port=broker.port) as client:
            for payload in (b"[1, 2]", b"7", b"not json", b'{"state": "online", "t": 1}'):
                await client.publish(topics.status, payload, qos=1)
            await client.publish(topics.reply, b'{"id": "e1", "result": "accepted"}', qos=1)
        await observer.wait_for(lambda: observer.replies.get("e1"), 10, "the reply")
        assert [s["t"] for s in observer.statuses] == [1]
        assert observer.status()["state"] == "online"
        assert observer.received == 5
