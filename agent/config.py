"""The agent's configuration: one frozen tree, loaded once from YAML and passed down explicitly.

``load_config(path)`` reads ``/etc/umca/agent.yaml`` (example: ``config/agent.yaml``), fills in
defaults, takes the MQTT credentials from the environment when the file leaves them out
(``UMCA_MQTT_USERNAME``, ``UMCA_MQTT_PASSWORD``: systemd passes them from
``/etc/umca/agent.env``, so secrets never need to live in the file), and validates every
key. Any problem is a :class:`ConfigError` whose one-line message starts with the key, e.g.
``mqtt.port: must be an integer in 1..65535, got 0``. ``apply_overrides`` applies the command
line on top, with the same checks.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from umca.agent.errors import ConfigError
from umca.modules import contract

__all__ = [
    "AgentConfig",
    "AgentSettings",
    "MqttConfig",
    "PlanningConfig",
    "TlsConfig",
    "VehicleConfig",
    "apply_overrides",
    "config_from_mapping",
    "load_config",
]

VEHICLE_URL_SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
NO_SAFE_PLAN_POLICIES = ("hold", "return_home")
REPLAN_MODES = ("incremental", "full")
ORDERINGS = ("optimal", "distance")  # = modules.ordering.ORDERINGS (kept import-free here)
ENV_USERNAME = "UMCA_MQTT_USERNAME"
ENV_PASSWORD = "UMCA_MQTT_PASSWORD"

_VEHICLE_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_NET_URL = re.compile(r"(?P<scheme>udpin|udpout|tcpin|tcpout)://(?P<host>[^:/\s]*):(?P<port>\d+)")
_SERIAL_URL = re.compile(r"serial://(?P<device>/[^:\s]+):(?P<baud>\d+)")
_PREFIX = re.compile(r"[^#+/\s]+(/[^#+/\s]+)*")


def _default_domain_file() -> Path:
    return Path(str(resources.files("umca.config").joinpath("domain.yaml")))


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """The autopilot link (MAVSDK connection URL) and the vehicle's id in MQTT topics.

    ``arm_deadline_s``: how long arming and take-off are retried while the autopilot refuses for a
    passing reason (EKF, GPS, pre-arm). ``enable_fence``: turn the autopilot's polygon fence on at
    connect (ArduPilot FENCE_ENABLE/FENCE_TYPE, PX4 GF_ACTION) so uploaded zones are enforced.
    """

    url: str = "udpin://0.0.0.0:14540"
    id: str = "uav1"
    connect_timeout_s: float = 30.0
    heartbeat_timeout_s: float = 3.0
    max_range_m: float | None = None  # hard cap on one plan's distance (None: the mission's, if any)
    endurance_s: float | None = None  # flight time on a full pack (None: the mission's vehicle.endurance)
    arm_deadline_s: float = 60.0
    enable_fence: bool = False


@dataclass(frozen=True, slots=True)
class TlsConfig:
    """TLS to the broker; ``insecure`` skips certificate and host-name checks (bench use only)."""

    enabled: bool = False
    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None
    insecure: bool = False


@dataclass(frozen=True, slots=True)
class MqttConfig:
    """The broker connection. ``password`` is excluded from ``repr`` so it never reaches a log."""

    host: str = "localhost"
    port: int = 1883
    tls: TlsConfig = field(default_factory=TlsConfig)
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    client_id: str = "umca-uav1"
    keepalive_s: int = 30
    prefix: str = contract.PREFIX
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 30.0


@dataclass(frozen=True, slots=True)
class AgentSettings:
    """The runtime's own knobs (the ``agent:`` section)."""

    state_dir: Path = Path("/var/lib/umca")
    domain_file: Path = field(default_factory=_default_domain_file)
    no_safe_plan: str = "hold"
    status_interval_s: float = 1.0
    max_event_bytes: int = 65536
    upload_retries: int = 3
    max_queued_events: int = 64
    log_level: str = "INFO"
    replanning: bool = True  # false: a fixed plan; goal and zone changes are rejected (a baseline)
    replan_mode: str = "incremental"  # full: every replan rebuilds the world from scratch (a baseline)


@dataclass(frozen=True, slots=True)
class PlanningConfig:
    """How the planning chain orders the stops (the ``planning:`` section)."""

    ordering: str = "optimal"  # distance: the paper's distance sorting alone (a baseline)


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """The whole configuration tree."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    mqtt: MqttConfig = field(default_factory=MqttConfig)
    agent: AgentSettings = field(default_factory=AgentSettings)
    planning: PlanningConfig = field(default_factory=PlanningConfig)


# --- value checks: each returns the clean value or raises ConfigError naming the key -------------

def _section(data: Any, key: str, allowed: set[str]) -> Mapping[str, Any]:
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{key or 'configuration'}: expected a mapping, got {type(data).__name__}")
    for name in data:
        if name not in allowed:
            where = f"{key}.{name}" if key else str(name)
            raise ConfigError(f"{where}: unknown key (expected one of {', '.join(sorted(allowed))})")
    return {name: value for name, value in data.items() if value is not None}  # null = default


def _number(value: Any, key: str, *, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if not low < value <= high:
        raise ConfigError(f"{key}: must be > {low:g} and <= {high:g}, got {value:g}")
    return float(value)


def _integer(value: Any, key: str, *, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{key}: must be an integer in {low}..{high}, got {value!r}")
    return value


def _boolean(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    return value


def _string(value: Any, key: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{key}: expected a non-empty string, got {value!r}")
    return value


def _choice(value: Any, key: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ConfigError(f"{key}: expected one of {', '.join(choices)}, got {value!r}")
    return str(value)


def _path(value: Any, key: str, *, must_exist: bool, base: Path | None) -> Path:
    path = Path(_string(value, key)).expanduser()
    if not path.is_absolute() and base is not None:
        path = base / path
    if must_exist and not path.is_file():
        raise ConfigError(f"{key}: no such file {str(path)!r}")
    return path


def check_vehicle_url(url: Any, key: str = "vehicle.url") -> str:
    """A MAVSDK 4 connection URL: ``udpin://0.0.0.0:14540``, ``tcpout://h:5760``,
    ``serial:///dev/ttyACM0:57600``."""
    url = _string(url, key)
    scheme = url.split("://", 1)[0]
    if "://" not in url or scheme not in VEHICLE_URL_SCHEMES:
        raise ConfigError(f"{key}: scheme must be one of {', '.join(VEHICLE_URL_SCHEMES)}, got {url!r}")
    if scheme == "serial":
        match = _SERIAL_URL.fullmatch(url)
        if match is None:
            raise ConfigError(f"{key}: a serial URL needs a device and a baud rate, "
                              f"e.g. serial:///dev/ttyACM0:57600, got {url!r}")
        if not 1200 <= int(match["baud"]) <= 4_000_000:
            raise ConfigError(f"{key}: baud rate {match['baud']} out of range 1200..4000000")
        return url
    match = _NET_URL.fullmatch(url)
    if match is None:
        raise ConfigError(f"{key}: expected {scheme}://HOST:PORT, got {url!r}")
    if not 1 <= int(match["port"]) <= 65535:
        raise ConfigError(f"{key}: port must be 1..65535, got {match['port']}")
    if scheme in ("udpout", "tcpout") and not match["host"]:
        raise ConfigError(f"{key}: {scheme} needs the host to connect to")
    return url


def check_vehicle_id(value: Any, key: str = "vehicle.id") -> str:
    """The id used in MQTT topics and as the broker user name in the example ACLs."""
    if not isinstance(value, str) or not _VEHICLE_ID.fullmatch(value):
        raise ConfigError(f"{key}: expected 1-64 characters of [A-Za-z0-9_-], got {value!r}")
    return value


def check_prefix(value: Any, key: str = "mqtt.prefix") -> str:
    if not isinstance(value, str) or not _PREFIX.fullmatch(value):
        raise ConfigError(f"{key}: expected topic levels without wildcards or empty levels "
                          f"(e.g. umca or fleet/umca), got {value!r}")
    return value


def _vehicle(data: Any) -> VehicleConfig:
    d = _section(data, "vehicle", {"url", "id", "connect_timeout_s", "heartbeat_timeout_s", "max_range_m",
                                   "endurance_s", "arm_deadline_s", "enable_fence"})
    default = VehicleConfig()
    return VehicleConfig(
        max_range_m=None if d.get("max_range_m") is None
        else _number(d["max_range_m"], "vehicle.max_range_m", low=0, high=10_000_000),
        endurance_s=None if d.get("endurance_s") is None
        else _number(d["endurance_s"], "vehicle.endurance_s", low=0, high=86_400),
        url=check_vehicle_url(d.get("url", default.url)),
        id=check_vehicle_id(d.get("id", default.id)),
        connect_timeout_s=_number(d.get("connect_timeout_s", default.connect_timeout_s),
                                  "vehicle.connect_timeout_s", low=0, high=3600),
        heartbeat_timeout_s=_number(d.get("heartbeat_timeout_s", default.heartbeat_timeout_s),
                                    "vehicle.heartbeat_timeout_s", low=0, high=600),
        arm_deadline_s=_number(d.get("arm_deadline_s", default.arm_deadline_s), "vehicle.arm_deadline_s",
                               low=0, high=3600),
        enable_fence=_boolean(d.get("enable_fence", default.enable_fence), "vehicle.enable_fence"),
    )


def _tls(data: Any, base: Path | None) -> TlsConfig:
    d = _section(data, "mqtt.tls", {"enabled", "ca_file", "cert_file", "key_file", "insecure"})
    enabled = _boolean(d.get("enabled", False), "mqtt.tls.enabled")
    files = {
        name: None if d.get(name) is None
        else _path(d[name], f"mqtt.tls.{name}", must_exist=enabled, base=base)
        for name in ("ca_file", "cert_file", "key_file")
    }
    if (files["cert_file"] is None) != (files["key_file"] is None):
        raise ConfigError("mqtt.tls.key_file: a client certificate needs both cert_file and key_file")
    return TlsConfig(enabled=enabled, insecure=_boolean(d.get("insecure", False), "mqtt.tls.insecure"),
                     **files)


def _mqtt(data: Any, vehicle_id: str, env: Mapping[str, str], base: Path | None) -> MqttConfig:
    d = _section(data, "mqtt", {"host", "port", "tls", "username", "password", "client_id",
                                "keepalive_s", "prefix", "reconnect_min_s", "reconnect_max_s"})
    default = MqttConfig()
    username = d.get("username") if d.get("username") is not None else env.get(ENV_USERNAME)
    password = d.get("password") if d.get("password") is not None else env.get(ENV_PASSWORD)
    if username is not None:
        username = _string(username, "mqtt.username")
    if password is not None and not isinstance(password, str):
        raise ConfigError("mqtt.password: expected a string")
    if password is not None and username is None:
        raise ConfigError(f"mqtt.username: a password is set but no username (file or ${ENV_USERNAME})")
    low = _number(d.get("reconnect_min_s", default.reconnect_min_s), "mqtt.reconnect_min_s",
                  low=0, high=600)
    high = _number(d.get("reconnect_max_s", default.reconnect_max_s), "mqtt.reconnect_max_s",
                   low=0, high=3600)
    if high < low:
        raise ConfigError(f"mqtt.reconnect_max_s: must be >= reconnect_min_s ({low:g}), got {high:g}")
    client_id = d.get("client_id", f"umca-{vehicle_id}")
    if not isinstance(client_id, str) or not 1 <= len(client_id) <= 64:
        raise ConfigError(f"mqtt.client_id: expected a string of 1-64 characters, got {client_id!r}")
    return MqttConfig(
        host=_string(d.get("host", default.host), "mqtt.host"),
        port=_integer(d.get("port", default.port), "mqtt.port", low=1, high=65535),
        tls=_tls(d.get("tls"), base),
        username=username,
        password=password,
        client_id=client_id,
        keepalive_s=_integer(d.get("keepalive_s", default.keepalive_s), "mqtt.keepalive_s",
                             low=5, high=3600),
        prefix=check_prefix(d.get("prefix", default.prefix)),
        reconnect_min_s=low,
        reconnect_max_s=high,
    )


def _agent(data: Any, base: Path | None) -> AgentSettings:
    d = _section(data, "agent", {"state_dir", "domain_file", "no_safe_plan", "status_interval_s",
                                 "max_event_bytes", "upload_retries", "max_queued_events", "log_level",
                                 "replanning", "replan_mode"})
    default = AgentSettings()
    domain = (default.domain_file if d.get("domain_file") is None
              else _path(d["domain_file"], "agent.domain_file", must_exist=True, base=base))
    level = d.get("log_level", default.log_level)
    return AgentSettings(
        state_dir=_path(d.get("state_dir", str(default.state_dir)), "agent.state_dir",
                        must_exist=False, base=base),
        domain_file=domain,
        no_safe_plan=_choice(d.get("no_safe_plan", default.no_safe_plan), "agent.no_safe_plan",
                             NO_SAFE_PLAN_POLICIES),
        status_interval_s=_number(d.get("status_interval_s", default.status_interval_s),
                                  "agent.status_interval_s", low=0, high=60),
        max_event_bytes=_integer(d.get("max_event_bytes", default.max_event_bytes),
                                 "agent.max_event_bytes", low=256, high=16 * 1024 * 1024),
        upload_retries=_integer(d.get("upload_retries", default.upload_retries),
                                "agent.upload_retries", low=0, high=100),
        max_queued_events=_integer(d.get("max_queued_events", default.max_queued_events),
                                   "agent.max_queued_events", low=1, high=100_000),
        log_level=_choice(level.upper() if isinstance(level, str) else level, "agent.log_level",
                          LOG_LEVELS),
        replanning=_boolean(d.get("replanning", default.replanning), "agent.replanning"),
        replan_mode=_choice(d.get("replan_mode", default.replan_mode), "agent.replan_mode", REPLAN_MODES),
    )


def _planning(data: Any) -> PlanningConfig:
    d = _section(data, "planning", {"ordering"})
    return PlanningConfig(ordering=_choice(d.get("ordering", PlanningConfig().ordering), "planning.ordering",
                                           ORDERINGS))


def config_from_mapping(data: Any, *, env: Mapping[str, str] | None = None,
                        base_dir: Path | None = None) -> AgentConfig:
    """Validate a parsed configuration mapping (``None`` = all defaults).

    ``env`` supplies the credential variables (default: ``os.environ``); relative paths are
    resolved against ``base_dir`` (the config file's directory).
    """
    d = _section(data, "", {"vehicle", "mqtt", "agent", "planning"})
    vehicle = _vehicle(d.get("vehicle"))
    return AgentConfig(
        vehicle=vehicle,
        mqtt=_mqtt(d.get("mqtt"), vehicle.id, os.environ if env is None else env, base_dir),
        agent=_agent(d.get("agent"), base_dir),
        planning=_planning(d.get("planning")),
    )


def load_config(path: str | os.PathLike[str], *, env: Mapping[str, str] | None = None) -> AgentConfig:
    """Read and validate a YAML configuration file; raises ConfigError with one line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from exc
    return config_from_mapping(data, env=env, base_dir=path.parent.resolve())


def apply_overrides(config: AgentConfig, *, vehicle_url: str | None = None,
                    vehicle_id: str | None = None, mqtt_host: str | None = None,
                    mqtt_port: int | None = None, state_dir: str | os.PathLike[str] | None = None,
                    ) -> AgentConfig:
    """The command line on top of the file (``None`` = keep the file's value).

    A client id that was left at its default follows a new vehicle id, so two agents started
    with different ``--vehicle-id`` never kick each other off the broker.
    """
    vehicle, mqtt, agent = config.vehicle, config.mqtt, config.agent
    if vehicle_url is not None:
        vehicle = dataclasses.replace(vehicle, url=check_vehicle_url(vehicle_url, "--vehicle-url"))
    if vehicle_id is not None:
        new_id = check_vehicle_id(vehicle_id, "--vehicle-id")
        if mqtt.client_id == f"umca-{vehicle.id}":
            mqtt = dataclasses.replace(mqtt, client_id=f"umca-{new_id}")
        vehicle = dataclasses.replace(vehicle, id=new_id)
    if mqtt_host is not None:
        mqtt = dataclasses.replace(mqtt, host=_string(mqtt_host, "--mqtt-host"))
    if mqtt_port is not None:
        mqtt = dataclasses.replace(mqtt, port=_integer(mqtt_port, "--mqtt-port", low=1, high=65535))
    if state_dir is not None:
        agent = dataclasses.replace(agent, state_dir=Path(_string(str(state_dir), "--state-dir")))
    return AgentConfig(vehicle=vehicle, mqtt=mqtt, agent=agent, planning=config.planning)
