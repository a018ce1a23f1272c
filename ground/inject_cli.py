"""``umca inject``: publish one operator event over MQTT, optionally waiting for the agent's reply.

The event is built from the arguments (or read from ``--file``) and checked locally against the
same v1 schema the agent applies, so a typo fails here with the agent's own reason instead of
an ``errors`` message on the vehicle. Each injection gets a fresh id (``--id`` to choose one),
because the agent treats a repeated id as a QoS 1 redelivery.

Exit codes: 0 published (with ``--wait``: and the reply's result is neither rejected nor
failed); 1 the broker was unreachable, no reply came in time, or the agent rejected or failed
the event; 2 bad arguments or an invalid event (one line on stderr).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import uuid
from pathlib import Path
from typing import Any

from umca.agent.errors import EventError
from umca.modules.contract import EVENT_TYPES, PAYLOAD_VERSION, PREFIX, Topics, validate_event

# --type -> (argument dest, event field, how to read it) for the types that carry a body
_BODIES: dict[str, tuple[str, str, str]] = {
    "start_mission": ("mission", "mission", "file"),
    "add_target": ("target", "target", "json"),
    "add_no_fly_zone": ("zone", "zone", "json"),
    "set_priority": ("priorities", "priorities", "json"),
    "remove_target": ("target_id", "target_id", "text"),
    "remove_no_fly_zone": ("zone_id", "zone_id", "text"),
}
_FAILED_RESULTS = ("rejected", "failed")


class _UsageError(Exception):
    """A bad argument: one line on stderr, exit 2."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("example: umca inject --mqtt-host 127.0.0.1 --vehicle-id uav1 --type add_target "
                     "--target '{\"id\": \"T9\", \"at\": [60, 140], \"task\": \"photo\"}' --wait 10")
    broker = parser.add_argument_group("broker")
    broker.add_argument("--mqtt-host", default="localhost", help="broker host (default localhost)")
    broker.add_argument("--mqtt-port", type=int, default=1883, help="broker port (default 1883)")
    broker.add_argument("--vehicle-id", default="uav1", help="vehicle id in the topics (default uav1)")
    broker.add_argument("--prefix", default=PREFIX, help=f"topic prefix (default {PREFIX})")
    broker.add_argument("--username", default=None, help="broker user (default $UMCA_MQTT_USERNAME)")
    broker.add_argument("--password", default=None, help="broker password (default $UMCA_MQTT_PASSWORD)")
    broker.add_argument("--tls", action="store_true", help="connect with TLS")
    broker.add_argument("--ca-file", type=Path, default=None, help="CA certificate for --tls")

    event = parser.add_argument_group("event")
    source = event.add_mutually_exclusive_group(required=True)
    source.add_argument("--type", choices=EVENT_TYPES, help="the event type")
    source.add_argument("--file", type=Path, help="a whole event as JSON (see config/events/)")
    event.add_argument("--target", help="add_target: the target entry as JSON")
    event.add_argument("--zone", help="add_no_fly_zone: the zone entry as JSON")
    event.add_argument("--priorities", help='set_priority: JSON {"T1": 3, ...}')
    event.add_argument("--target-id", help="remove_target: the target's id")
    event.add_argument("--zone-id", help="remove_no_fly_zone: the zone's id")
    event.add_argument("--mission", type=Path, help="start_mission: a mission file (YAML or JSON)")
    event.add_argument("--id", default=None, help="event id (default: a new UUID4)")
    parser.add_argument("--wait", type=float, default=None, metavar="SECONDS",
                        help="wait this long for the reply with the same id and print it")


def _read_json(text: str, option: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise _UsageError(f"{option}: not JSON: {exc}") from None


def _read_mission(path: Path) -> Any:
    import yaml  # a mission file may be YAML or JSON; YAML is a superset

    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise _UsageError(f"--mission: cannot read {path}: {str(exc).splitlines()[0]}") from None


def build_event(args: argparse.Namespace) -> dict[str, Any]:
    """The event as a dict, from ``--file`` or ``--type`` and its one body argument."""
    given = {dest for dest, _, _ in _BODIES.values() if getattr(args, dest) is not None}
    if args.file is not None:
        if given:
            raise _UsageError(f"--{sorted(given)[0].replace('_', '-')} does not go with --file")
        try:
            data = _read_json(args.file.read_text(encoding="utf-8"), "--file")
        except (OSError, UnicodeDecodeError) as exc:
            raise _UsageError(f"--file: cannot read {args.file}: {exc}") from None
        if not isinstance(data, dict):
            raise _UsageError("--file: the event must be a JSON object")
    else:
        data = {"v": PAYLOAD_VERSION, "type": args.type}
        wanted = _BODIES.get(args.type)
        for dest in sorted(given - ({wanted[0]} if wanted else set())):
            raise _UsageError(f"--{dest.replace('_', '-')} does not go with --type {args.type}")
        if wanted is not None:
            dest, field, kind = wanted
            value = getattr(args, dest)
            option = f"--{dest.replace('_', '-')}"
            if value is None:
                raise _UsageError(f"--type {args.type} needs {option}")
            data[field] = (_read_json(value, option) if kind == "json"
                           else _read_mission(value) if kind == "file" else value)
    data["id"] = args.id if args.id is not None else str(uuid.uuid4())
    return data


async def _publish(args: argparse.Namespace, payload: bytes, event_id: str) -> int:
    import ssl

    import aiomqtt

    from umca.agent.mqtt import client_logger

    topics = Topics.for_vehicle(args.prefix, args.vehicle_id)
    context = ssl.create_default_context(cafile=args.ca_file) if args.tls else None
    client = aiomqtt.Client(
        args.mqtt_host, args.mqtt_port, tls_context=context,
        username=args.username or os.environ.get("UMCA_MQTT_USERNAME"),
        password=args.password or os.environ.get("UMCA_MQTT_PASSWORD"), timeout=10,
        logger=client_logger("umca.inject.mqtt"))
    try:
        async with client:
            if args.wait is not None:
                await client.subscribe(topics.reply, qos=1)
            await client.publish(topics.events, payload, qos=1)
            print(f"published {event_id} to {topics.events}", file=sys.stderr)
            if args.wait is None:
                return 0
            try:
                async with asyncio.timeout(args.wait):
                    async for message in client.messages:
                        try:
                            reply = json.loads(bytes(message.payload))  # type: ignore[arg-type]
                        except (TypeError, ValueError):
                            continue
                        if isinstance(reply, dict) and reply.get("id") == event_id:
                            break
            except TimeoutError:
                print(f"umca inject: no reply to {event_id} within {args.wait:g} s", file=sys.stderr)
                return 1
    except aiomqtt.MqttError as exc:
        print(f"umca inject: broker {args.mqtt_host}:{args.mqtt_port}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(reply))
    return 1 if reply.get("result") in _FAILED_RESULTS else 0


def run(args: argparse.Namespace) -> int:
    try:
        if args.wait is not None and args.wait <= 0:
            raise _UsageError("--wait: must be > 0 seconds")
        if not 1 <= args.mqtt_port <= 65535:
            raise _UsageError(f"--mqtt-port: must be 1..65535, got {args.mqtt_port}")
        data = build_event(args)
        payload = json.dumps(data).encode()
        try:
            validate_event(payload)  # the agent's default max_event_bytes
        except EventError as exc:
            raise _UsageError(f"invalid event: {exc.reason}") from None
    except _UsageError as exc:
        print(f"umca inject: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(_publish(args, payload, data["id"]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="umca inject", description=__doc__.splitlines()[0])
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
