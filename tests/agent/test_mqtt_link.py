"""MqttLink against a real mosquitto: events in, retained status out, last will, broker restarts."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import aiomqtt
import pytest

from umca.agent.config import MqttConfig
from umca.agent.mqtt import MqttLink, client_logger
from umca.modules.contract import reply_payload, status_payload
from umca.sitl_scripts.broker import MosquittoBroker, free_port

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(60)


def link_config(host: str, port: int, **extra: object) -> MqttConfig:
    settings: dict[str, object] = {"reconnect_min_s": 0.1, "reconnect_max_s": 0.4}
    settings.update(extra)
    return MqttConfig(host=host, port=port, client_id="umca-uav1", **settings)  # type: ignore[arg-type]


def status(marker: str) -> dict[str, object]:
    return status_payload(t=1.0, link={"mqtt": {"status": "connected"}}, mode="MISSION", armed=True,
                          position={"lat": 47.0, "lon": 8.0, "rel_alt_m": 30.0}, battery=None,
                          progress={"marker": marker}, plan=None)


async def retained(host: str, port: int, topic: str, timeout: float = 5.0) -> dict[str, object]:
    """The retained message on ``topic`` as a late subscriber sees it."""
    async with aiomqtt.Client(host, port) as client:
        await client.subscribe(topic, qos=1)
        async with asyncio.timeout(timeout):
            async for message in client.messages:
                return json.loads(message.payload)
    raise AssertionError("unreachable")


async def next_payload(link: MqttLink, timeout: float = 5.0) -> bytes:
    async with asyncio.timeout(timeout):
        async for payload in link.messages():
            return payload
    raise AssertionError("unreachable")


async def test_receives_events_and_publishes_retained_status(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with MqttLink(link_config(host, port), "uav1") as link:
        await link.wait_ready(timeout=5)
        async with aiomqtt.Client(host, port) as operator:
            await operator.publish("umca/uav1/events", b'{"v":1,"id":"e1","type":"pause"}', qos=1)
            await operator.publish("umca/uav2/events", b"not for us", qos=1)
        assert await next_payload(link) == b'{"v":1,"id":"e1","type":"pause"}'

        await link.publish("status", status("first"), retain=True)
        await link.publish("status", status("second"), retain=True)
        seen = None
        for _ in range(50):
            seen = await retained(host, port, "umca/uav1/status")
            if seen["progress"] == {"marker": "second"}:
                break
            await asyncio.sleep(0.05)
        assert seen is not None and seen["state"] == "online"
        assert seen["progress"] == {"marker": "second"}
        assert link.state.status == "connected" and link.state.reconnects == 0


async def test_clean_exit_publishes_offline_status(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with MqttLink(link_config(host, port), "uav1") as link:
        await link.wait_ready(timeout=5)
        await link.publish("status", status("online"), retain=True)
    seen = await retained(host, port, "umca/uav1/status")
    assert seen["v"] == 1 and seen["state"] == "offline" and isinstance(seen["t"], float)


async def test_cancellation_propagates_and_still_says_offline(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    started = asyncio.Event()

    async def agent() -> None:
        async with MqttLink(link_config(host, port), "uav1") as link:
            await link.wait_ready(timeout=5)
            await link.publish("status", status("online"), retain=True)
            started.set()
            await asyncio.sleep(3600)

    task = asyncio.get_running_loop().create_task(agent())
    await started.wait()
    await asyncio.sleep(0.2)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert (await retained(host, port, "umca/uav1/status"))["state"] == "offline"


KILLED_AGENT = textwrap.dedent("""
    import asyncio, sys
    from umca.agent.config import MqttConfig
    from umca.agent.mqtt import MqttLink

    async def main():
        config = MqttConfig(host="127.0.0.1", port=int(sys.argv[1]), client_id="umca-uav1",
                            keepalive_s=5)
        async with MqttLink(config, "uav1") as link:
            await link.wait_ready(timeout=5)
            await link.publish("status", {"v": 1, "t": 0, "state": "online"}, retain=True)
            while link.state.queued:
                await asyncio.sleep(0.01)
            print("online", flush=True)
            await asyncio.sleep(3600)

    asyncio.run(main())
""")


async def test_last_will_offline_when_the_agent_is_killed(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    process = subprocess.Popen([sys.executable, "-c", KILLED_AGENT, str(port)], cwd=REPO,
                               stdout=subprocess.PIPE, text=True)
    try:
        line = await asyncio.wait_for(asyncio.to_thread(process.stdout.readline), 15)  # type: ignore[union-attr]
        assert line.strip() == "online"
        assert (await retained(host, port, "umca/uav1/status"))["state"] == "online"
        async with aiomqtt.Client(host, port) as observer:
            await observer.subscribe("umca/uav1/status", qos=1)
            os.kill(process.pid, signal.SIGKILL)
            async with asyncio.timeout(10):
                async for message in observer.messages:
                    if not message.retain:  # the will, as it is published (not the stored copy)
                        assert json.loads(message.payload) == {"v": 1, "state": "offline"}
                        break
        assert (await retained(host, port, "umca/uav1/status")) == {"v": 1, "state": "offline"}
    finally:
        process.kill()
        process.wait()
        process.stdout.close()  # type: ignore[union-attr]


async def test_survives_broker_restart_and_delivers_queued_messages() -> None:
    """Stop mosquitto under a connected link, publish while it is down, start it again on the
    same port: the link reconnects, re-subscribes, and the queued messages arrive. The observer
    holds a persistent session in a persistent broker, so it receives them whichever of the two
    reconnects first."""
    broker = MosquittoBroker(config_extra="persistence true\nautosave_interval 0\n")
    await broker.start()
    try:
        observer_id = {"identifier": "observer", "clean_session": False}
        async with aiomqtt.Client(broker.host, broker.port, **observer_id) as observer:
            await observer.subscribe("umca/uav1/events/reply", qos=1)

        async with MqttLink(link_config(broker.host, broker.port), "uav1") as link:
            await link.wait_ready(timeout=5)
            await broker.stop()
            for _ in range(100):
                if link.state.status == "disconnected":
                    break
                await asyncio.sleep(0.05)
            assert link.state.status == "disconnected"
            assert not link.is_ready

            await link.publish("events/reply", reply_payload("while-down", "accepted", t=2.0))
            await link.publish("status", status("stale"), retain=True)
            await link.publish("status", status("while-down"), retain=True)
            assert link.state.queued == 2  # the older retained status was superseded

            await broker.start()
            await link.wait_ready(timeout=10)
            assert link.state.reconnects == 1
            assert link.state.last_error

            async with aiomqtt.Client(broker.host, broker.port, **observer_id) as observer:
                async with asyncio.timeout(10):
                    async for message in observer.messages:
                        assert json.loads(message.payload)["id"] == "while-down"
                        break
                await observer.publish("umca/uav1/events", b'{"after": "restart"}', qos=1)
            assert await next_payload(link) == b'{"after": "restart"}'  # re-subscribed
            for _ in range(50):
                if link.state.queued == 0:
                    break
                await asyncio.sleep(0.05)
            seen = await retained(broker.host, broker.port, "umca/uav1/status")
            assert seen["progress"] == {"marker": "while-down"}
    finally:
        await broker.stop()
        broker.cleanup()


async def test_outbox_is_bounded_and_drops_the_oldest() -> None:
    port = free_port()  # nothing listens here: the link stays disconnected
    async with MqttLink(link_config("127.0.0.1", port), "uav1", max_queued_outgoing=3) as link:
        for i in range(5):
            await link.publish("events/reply", reply_payload(f"e{i}", "accepted", t=float(i)))
        await asyncio.sleep(0.3)
        state = link.state
        assert state.status == "disconnected" and state.last_error
        assert state.queued == 3 and state.dropped_outgoing == 2
        with pytest.raises(ValueError):
            await link.publish("status", {"v": 1, "x": float("nan")})


async def test_a_suback_after_its_subscribe_was_cancelled_is_one_debug_line_not_a_traceback(
        caplog: pytest.LogCaptureFixture) -> None:
    # aiomqtt's own path (its issue #356): a SUBACK whose subscribe is no longer pending -- the client
    # was stopped while subscribing (CI caught the console's shutdown doing it, with a traceback).
    client = aiomqtt.Client("127.0.0.1", 1, logger=client_logger("umca.test.mqtt"))
    caplog.set_level(logging.DEBUG)
    client._on_subscribe(client._client, None, 4242, [])  # the callback paho calls on a SUBACK
    records = [r for r in caplog.records if "Unexpected message ID" in r.getMessage()]
    assert [r.levelno for r in records] == [logging.DEBUG]
    assert "Traceback" not in caplog.text and "KeyError" not in caplog.text
