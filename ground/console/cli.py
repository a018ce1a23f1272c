"""``umca console``: the operator console, a web map of every vehicle under one broker.

    umca console --mqtt-host broker.local            # then open http://127.0.0.1:8080/
    UMCA_CONSOLE_PASSWORD=... umca console --listen 0.0.0.0:8080 --tiles 'https://tiles.example/{z}/{x}/{y}.png'

The broker options are the agent's (``--config FILE`` takes the ``mqtt`` section of an agent
configuration, credentials from ``$UMCA_MQTT_USERNAME``/``$UMCA_MQTT_PASSWORD`` as for the agent);
they stay on this server, never in the browser. Exit codes: 0 after Ctrl-C or SIGTERM, 1 when the
address cannot be bound, 2 for bad arguments or a missing extra (one line on stderr).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import importlib.util
import os
import re
import signal
import sys
from pathlib import Path
from typing import Any

ENV_PASSWORD = "UMCA_CONSOLE_PASSWORD"
DEFAULT_LISTEN = "127.0.0.1:8080"
_LISTEN = re.compile(r"(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[^:\[\]\s]+)):(?P<port>\d{1,5})")


class UsageError(Exception):
    """A bad argument: one line on stderr, exit 2."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (f"Bound to loopback by default; any other --listen address needs ${ENV_PASSWORD} (at least "
                     "12 characters), which the page then asks for; give --tls-cert/--tls-key (or a TLS proxy, "
                     "docs/console.md) so that it does not cross the network in the clear.")
    web = parser.add_argument_group("web")
    web.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                     help=f"address of the web page (default {DEFAULT_LISTEN}; port 0: any free port)")
    web.add_argument("--tiles", metavar="URL", help="a map tile URL with {z}, {x}, {y} (default: a local metric "
                                                    "grid, works offline)")
    web.add_argument("--tiles-attribution", metavar="TEXT", help="attribution shown with --tiles")
    web.add_argument("--tls-cert", metavar="FILE", help="serve HTTPS/WSS with this certificate (PEM; with --tls-key): "
                                                        "a console on the network then never sends its password in "
                                                        "the clear")
    web.add_argument("--tls-key", metavar="FILE", help="the private key of --tls-cert (PEM)")
    broker = parser.add_argument_group("broker (as for umca run)")
    broker.add_argument("--config", metavar="FILE", help="take the mqtt section of this agent configuration")
    broker.add_argument("--mqtt-host", help="MQTT broker host (default localhost)")
    broker.add_argument("--mqtt-port", metavar="PORT", help="MQTT broker port (default 1883)")
    broker.add_argument("--mqtt-username", help="broker user (default $UMCA_MQTT_USERNAME)")
    broker.add_argument("--mqtt-password", help="broker password (default $UMCA_MQTT_PASSWORD)")
    broker.add_argument("--mqtt-tls", action="store_true", help="connect to the broker with TLS")
    broker.add_argument("--mqtt-ca-file", metavar="FILE", help="CA certificate for --mqtt-tls")
    broker.add_argument("--mqtt-cert-file", metavar="FILE", help="client certificate for --mqtt-tls")
    broker.add_argument("--mqtt-key-file", metavar="FILE", help="client key for --mqtt-tls")
    broker.add_argument("--mqtt-tls-insecure", action="store_true", help="skip the certificate check (bench use only)")
    broker.add_argument("--prefix", "--mqtt-prefix", dest="prefix", help="topic prefix (default umca)")


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``[V6]:PORT`` -> (host, port); port 0 means any free port."""
    match = _LISTEN.fullmatch(text)
    if match is None:
        raise UsageError(f"--listen: expected HOST:PORT (e.g. {DEFAULT_LISTEN} or [::1]:8080), got {text!r}")
    port = int(match["port"])
    if port > 65535:
        raise UsageError(f"--listen: port must be 0..65535, got {port}")
    return match["v6"] or match["host"], port


def check_tiles(url: str | None) -> str | None:
    if url is None:
        return None
    if not re.match(r"https?://", url) or not all(part in url for part in ("{z}", "{x}", "{y}")):
        raise UsageError(f"--tiles: expected an http(s) URL with {{z}}, {{x}} and {{y}}, got {url!r}")
    return url


def mqtt_settings(args: argparse.Namespace, env: dict[str, str]) -> Any:
    """The broker connection: the agent configuration's ``mqtt`` section, then the options."""
    from umca.agent.config import config_from_mapping, load_config
    from umca.agent.errors import ConfigError

    try:
        base = load_config(args.config, env=env).mqtt if args.config else config_from_mapping(None, env=env).mqtt
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    section: dict[str, Any] = {
        "host": args.mqtt_host, "username": args.mqtt_username, "password": args.mqtt_password,
        "prefix": args.prefix, "port": _port(args.mqtt_port),
    }
    overrides = {key: value for key, value in section.items() if value is not None}
    tls = dataclasses.asdict(base.tls)
    if args.mqtt_tls or args.mqtt_tls_insecure or args.mqtt_ca_file or args.mqtt_cert_file or args.mqtt_key_file:
        tls.update(enabled=True, insecure=args.mqtt_tls_insecure or tls["insecure"])
        for name in ("ca_file", "cert_file", "key_file"):
            if getattr(args, f"mqtt_{name}") is not None:
                tls[name] = getattr(args, f"mqtt_{name}")
    tls = {key: (str(value) if isinstance(value, Path) else value) for key, value in tls.items()}
    mapping = {**_as_section(base), **overrides, "tls": tls}
    try:
        # The agent's own checks, with the same messages (they name the mqtt.* key).
        return config_from_mapping({"mqtt": mapping}, env={}, base_dir=Path.cwd()).mqtt
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def _as_section(mqtt: Any) -> dict[str, Any]:
    return {"host": mqtt.host, "port": mqtt.port, "username": mqtt.username, "password": mqtt.password,
            "keepalive_s": mqtt.keepalive_s, "prefix": mqtt.prefix}


def _port(text: str | None) -> int | None:
    if text is None:
        return None
    if not text.isdigit() or not 1 <= int(text) <= 65535:
        raise UsageError(f"--mqtt-port: must be an integer in 1..65535, got {text!r}")
    return int(text)


def settings_from_args(args: argparse.Namespace, env: dict[str, str] | None = None) -> Any:
    """Every option checked; raises UsageError with one line."""
    from umca.ground.console.server import ConsoleSettings, is_loopback

    env = dict(os.environ if env is None else env)
    host, port = parse_listen(args.listen)
    password = env.get(ENV_PASSWORD) or None
    if not is_loopback(host) and password is None:
        raise UsageError(f"--listen {args.listen}: not a loopback address; set {ENV_PASSWORD} so that the page "
                         f"asks for a password (the console can fly the vehicles)")
    for option in ("tls_cert", "tls_key"):
        path = getattr(args, option, None)
        if path is not None and not Path(path).is_file():
            raise UsageError(f"--{option.replace('_', '-')}: no such file: {path}")
    try:
        return ConsoleSettings(mqtt=mqtt_settings(args, env), host=host, port=port, password=password,
                               tiles=check_tiles(args.tiles), tiles_attribution=args.tiles_attribution,
                               tls_cert=getattr(args, "tls_cert", None), tls_key=getattr(args, "tls_key", None))
    except ValueError as exc:  # a weak password on the network, half a TLS pair
        raise UsageError(str(exc)) from None


def missing_extra() -> str | None:
    if importlib.util.find_spec("aiohttp") is None:
        return "needs the console extra: pip install 'umca[console]' (missing: aiohttp)"
    return None


def run(args: argparse.Namespace) -> int:
    if (why := missing_extra()) is not None:
        print(f"umca console: {why}", file=sys.stderr)
        return 2
    try:
        settings = settings_from_args(args)
    except UsageError as exc:
        print(f"umca console: {exc}", file=sys.stderr)
        return 2
    import logging
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return asyncio.run(_serve(settings))
    except OSError as exc:
        print(f"umca console: {exc}", file=sys.stderr)
        return 1


async def _serve(settings: Any) -> int:
    from umca.ground.console.server import ConsoleServer

    task = asyncio.current_task()
    assert task is not None
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, task.cancel)
    async with ConsoleServer(settings) as server:
        login = " (log in with $UMCA_CONSOLE_PASSWORD)" if settings.password else ""
        print(f"console  {server.url}{login}  broker {settings.mqtt.host}:{settings.mqtt.port}, "
              f"prefix {settings.mqtt.prefix}", flush=True)
        try:
            await server.serve_forever()
        except asyncio.CancelledError:
            return 0
    return 0
