"""``umca inject`` end to end: a real process, a real mosquitto and a tiny responder in the test."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import aiomqtt
import pytest

from umca.agent.errors import EventError
from umca.modules.contract import RemoveTarget, error_payload, parse_event, reply_payload
from umca.sitl_scripts.broker import free_port

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(60)
TARGET = '{"id": "T9", "at": [60, 140], "task": "photo"}'


@contextlib.asynccontextmanager
async def responder(host: str, port: int) -> AsyncIterator[list[dict[str, object]]]:
    """Plays the agent: replies "accepted" to every valid event, except removing T404."""
    received: list[dict[str, object]] = []
    ready = asyncio.Event()

    async def serve() -> None:
        async with aiomqtt.Client(host, port) as client:
            await client.subscribe("umca/uav1/events", qos=1)
            ready.set()
            async for message in client.messages:
                payload = bytes(message.payload)  # type: ignore[arg-type]
                received.append(json.loads(payload))
                try:
                    event = parse_event(payload, max_bytes=65536, frame=None)
                except EventError as exc:
                    if exc.event_id is None:
                        await client.publish("umca/uav1/errors",
                                             json.dumps(error_payload(exc.reason, payload, t=0.0)))
                        continue
                    reply = reply_payload(exc.event_id, "rejected", t=0.0, reason=exc.reason)
                else:
                    if isinstance(event, RemoveTarget) and event.target_id == "T404":
                        reply = reply_payload(event.id, "rejected", t=0.0, reason="unknown target T404")
                    else:
                        reply = reply_payload(event.id, "accepted", t=0.0)
                await client.publish("umca/uav1/events/reply", json.dumps(reply), qos=1)

    async with asyncio.TaskGroup() as group:
        task = group.create_task(serve())
        await ready.wait()
        yield received
        task.cancel()


async def inject(port: int, *args: str) -> tuple[int, str, str]:
    process = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "umca.agent", "inject", "--mqtt-host", "127.0.0.1",
        "--mqtt-port", str(port), "--vehicle-id", "uav1", *args, cwd=REPO,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    out, err = await process.communicate()
    return process.returncode or 0, out.decode(), err.decode()


async def test_inject_waits_for_the_reply(mqtt_broker: tuple[str, int]) -> None:
    host, port = mqtt_broker
    async with responder(host, port) as received:
        code, out, _ = await inject(port, "--type", "add_target", "--target", TARGET,
                                    "--id", "op-1", "--wait", "10")
        assert code == 0
        assert json.loads(out) == {"v": 1, "t": 0.0, "id": "op-1", "result": "accepted",
                                   "reason": None}
        assert received[-1] == {"v": 1, "type": "add_target", "target": json.loads(TARGET),
                                "id": "op-1"}

        code, out, _ = await inject(port, "--file", str(REPO / "config/events/no_fly_zone.json"),
                                    "--wait", "10")
        assert code == 0 and json.loads(out)["result"] == "accepted"
        assert received[-1]["id"] != "example-no-fly-zone"  # a fresh id per injection
        assert received[-1]["zone"]["id"] == "NFZ-police"  # type: ignore[index]

        code, out, _ = await inject(port, "--type", "start_mission", "--mission",
                                    str(REPO / "config/missions/basic.yaml"), "--wait", "10")
        assert code == 0 and received[-1]["mission"]["name"] == "basic-survey"  # type: ignore[index]

        code, out, _ = await inject(port, "--type", "set_priority", "--priorities", '{"T1": 3}')
        assert code == 0 and out == ""  # without --wait: publish and go

        code, out, _ = await inject(port, "--type", "remove_target", "--target-id", "T404",
                                      "--wait", "10")
        assert code == 1
        assert json.loads(out)["reason"] == "unknown target T404"


async def test_no_reply_in_time(mqtt_broker: tuple[str, int]) -> None:
    _, port = mqtt_broker
    code, _, err = await inject(port, "--type", "pause", "--wait", "0.5")
    assert code == 1 and "no reply" in err


async def test_broker_unreachable() -> None:
    code, _, err = await inject(free_port(), "--type", "pause")
    assert code == 1 and err.strip().startswith("umca inject: broker")


@pytest.mark.parametrize(("args", "message"), [
    (["--type", "add_target"], "--type add_target needs --target"),
    (["--type", "add_target", "--target", "{oops"], "--target: not JSON"),
    (["--type", "add_target", "--target", '{"id": "T9", "at": [1, 2], "task": "dance"}'],
     "invalid event: target.task: unknown task 'dance'"),
    (["--type", "pause", "--zone", "{}"], "--zone does not go with --type pause"),
    (["--type", "set_priority", "--priorities", '{"T1": "high"}'],
     "invalid event: priorities.T1: expected an integer"),
    (["--file", str(REPO / "config/events/pause.json"), "--target-id", "T1"],
     "--target-id does not go with --file"),
    (["--type", "start_mission", "--mission", "/nonexistent.yaml"], "--mission: cannot read"),
    (["--type", "pause", "--wait", "-1"], "--wait: must be > 0"),
])
async def test_bad_arguments_exit_2_with_one_line(args: list[str], message: str) -> None:
    code, out, err = await inject(free_port(), *args)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err
