"""``umca run --config FILE [--mission FILE]``: the onboard agent.

Exit codes: 0 after a clean shutdown (SIGTERM/SIGINT; the vehicle keeps flying its current,
valid mission), 2 for bad configuration or input, 1 when the agent stopped on an error.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="agent configuration (YAML; default: built-in defaults)")
    parser.add_argument("--mission", metavar="FILE",
                        help="plan, upload and fly this mission as soon as the vehicle is ready")
    parser.add_argument("--zones", action="append", default=[], metavar="GEOJSON",
                        help="extra no-fly zones for --mission")
    parser.add_argument("--vehicle-url",
                        help="MAVSDK connection URL, e.g. udpin://0.0.0.0:14540, tcpout://127.0.0.1:5760, "
                             "serial:///dev/ttyACM0:57600")
    parser.add_argument("--vehicle-id", help="vehicle id used in the MQTT topics")
    parser.add_argument("--mqtt-host", help="MQTT broker host")
    parser.add_argument("--mqtt-port", type=int, help="MQTT broker port")
    parser.add_argument("--state-dir", help="where the agent keeps its state across restarts")
    parser.add_argument("--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="override the config's log level")


def run(args: argparse.Namespace) -> int:
    from umca.agent.config import AgentConfig, apply_overrides, load_config
    from umca.agent.errors import ConfigError
    from umca.agent.mission_io import load_domain, load_mission
    from umca.modules.domain import DomainError
    from umca.modules.mission_schema import MissionError

    try:
        config = load_config(args.config) if args.config else AgentConfig()
        config = apply_overrides(config, vehicle_url=args.vehicle_url, vehicle_id=args.vehicle_id,
                                 mqtt_host=args.mqtt_host, mqtt_port=args.mqtt_port, state_dir=args.state_dir)
        domain = load_domain(config.agent.domain_file)
        mission = load_mission(args.mission, zones_files=tuple(args.zones)) if args.mission else None
    except (ConfigError, MissionError, DomainError) as exc:
        print(f"umca run: {exc}", file=sys.stderr)
        return 2
    level = args.log_level or config.agent.log_level
    logging.basicConfig(level=getattr(logging, level), stream=sys.stdout,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return asyncio.run(_main(config, domain, mission))


async def _main(config, domain, mission) -> int:  # type: ignore[no-untyped-def]
    from umca.agent.app import Agent
    from umca.agent.errors import AgentError

    agent = Agent(config, domain, mission=mission)
    task = asyncio.current_task()
    loop = asyncio.get_running_loop()
    stopping = False

    def stop() -> None:
        nonlocal stopping
        stopping = True
        assert task is not None
        task.cancel()

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop)
    failed = False
    try:
        try:
            await agent.run()
        except* AgentError as group:
            for exc in group.exceptions:
                print(f"umca run: {exc}", file=sys.stderr)
            failed = True
    except asyncio.CancelledError:
        if not stopping:
            raise
        logging.getLogger("umca.agent").info("shutting down; the vehicle keeps its current mission")
    return 1 if failed else 0
