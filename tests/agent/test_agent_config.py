"""Loading the agent configuration: defaults, the example file, bad keys and values, overrides."""

from __future__ import annotations

from pathlib import Path

import pytest

from umca.agent.config import AgentConfig, apply_overrides, config_from_mapping, load_config
from umca.agent.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def test_example_file_is_the_defaults() -> None:
    loaded = load_config(REPO / "config" / "agent.yaml", env={})
    assert loaded == config_from_mapping(None, env={}) == AgentConfig()
    assert loaded.vehicle.url == "udpin://0.0.0.0:14540"
    assert loaded.mqtt.client_id == "umca-uav1" and loaded.mqtt.prefix == "umca"
    assert loaded.agent.domain_file == REPO / "config" / "domain.yaml"
    assert loaded.agent.domain_file.is_file()


def test_values_and_derived_defaults(tmp_path: Path) -> None:
    ca = tmp_path / "ca.crt"
    ca.write_text("not checked here")
    config = config_from_mapping({
        "vehicle": {"url": "serial:///dev/ttyACM0:57600", "id": "uav-7"},
        "mqtt": {"host": "broker.lan", "port": 8883, "prefix": "fleet/umca",
                 "tls": {"enabled": True, "ca_file": "ca.crt"}},
        "agent": {"no_safe_plan": "return_home", "log_level": "debug", "state_dir": "state"},
    }, env={}, base_dir=tmp_path)
    assert config.mqtt.client_id == "umca-uav-7"
    assert config.mqtt.tls.ca_file == ca
    assert config.agent.log_level == "DEBUG"
    assert config.agent.state_dir == tmp_path / "state"


def test_credentials_from_the_environment() -> None:
    env = {"UMCA_MQTT_USERNAME": "uav1", "UMCA_MQTT_PASSWORD": "s3cret"}
    config = config_from_mapping({}, env=env)
    assert (config.mqtt.username, config.mqtt.password) == ("uav1", "s3cret")
    assert "s3cret" not in repr(config)
    from_file = config_from_mapping({"mqtt": {"username": "op", "password": "file"}}, env=env)
    assert (from_file.mqtt.username, from_file.mqtt.password) == ("op", "file")


BAD = [
    ({"vehicel": {}}, "vehicel: unknown key"),
    ({"vehicle": []}, "vehicle: expected a mapping"),
    ({"vehicle": {"url": "http://x:1"}}, "vehicle.url: scheme must be one of"),
    ({"vehicle": {"url": "udpin://0.0.0.0"}}, "vehicle.url: expected udpin://HOST:PORT"),
    ({"vehicle": {"url": "udpin://0.0.0.0:70000"}}, "vehicle.url: port must be 1..65535"),
    ({"vehicle": {"url": "tcpout://:5760"}}, "vehicle.url: tcpout needs the host"),
    ({"vehicle": {"url": "serial:///dev/ttyACM0"}}, "vehicle.url: a serial URL needs a device and a baud"),
    ({"vehicle": {"url": "serial:///dev/ttyACM0:12"}}, "vehicle.url: baud rate 12 out of range"),
    ({"vehicle": {"id": "uav/1"}}, "vehicle.id: expected 1-64 characters"),
    ({"vehicle": {"id": "uav+"}}, "vehicle.id"),
    ({"vehicle": {"connect_timeout_s": 0}}, "vehicle.connect_timeout_s: must be > 0"),
    ({"vehicle": {"heartbeat_timeout_s": "3"}}, "vehicle.heartbeat_timeout_s: expected a number"),
    ({"mqtt": {"hots": "x"}}, "mqtt.hots: unknown key"),
    ({"mqtt": {"port": 0}}, "mqtt.port: must be an integer in 1..65535"),
    ({"mqtt": {"port": "1883"}}, "mqtt.port"),
    ({"mqtt": {"port": True}}, "mqtt.port"),
    ({"mqtt": {"prefix": "umca/#"}}, "mqtt.prefix"),
    ({"mqtt": {"prefix": "/umca"}}, "mqtt.prefix"),
    ({"mqtt": {"keepalive_s": 1}}, "mqtt.keepalive_s"),
    ({"mqtt": {"reconnect_min_s": 5, "reconnect_max_s": 1}}, "mqtt.reconnect_max_s: must be >="),
    ({"mqtt": {"password": "p"}}, "mqtt.username: a password is set but no username"),
    ({"mqtt": {"tls": {"enabled": True, "ca_file": "/nonexistent/ca.crt"}}}, "mqtt.tls.ca_file: no such file"),
    ({"mqtt": {"tls": {"cert_file": "a.crt"}}}, "mqtt.tls.key_file: a client certificate needs both"),
    ({"mqtt": {"tls": {"enabled": "yes"}}}, "mqtt.tls.enabled: expected true or false"),
    ({"mqtt": {"client_id": ""}}, "mqtt.client_id"),
    ({"agent": {"no_safe_plan": "land"}}, "agent.no_safe_plan: expected one of hold, return_home"),
    ({"agent": {"log_level": "LOUD"}}, "agent.log_level"),
    ({"agent": {"max_event_bytes": 10}}, "agent.max_event_bytes: must be an integer in 256.."),
    ({"agent": {"upload_retries": -1}}, "agent.upload_retries"),
    ({"agent": {"status_interval_s": 0}}, "agent.status_interval_s"),
    ({"agent": {"domain_file": "/nonexistent/domain.yaml"}}, "agent.domain_file: no such file"),
    ({"agent": {"colour": 1}}, "agent.colour: unknown key"),
    (["not", "a", "mapping"], "configuration: expected a mapping"),
]


@pytest.mark.parametrize(("data", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_keys_and_values_name_the_key(data: object, message: str) -> None:
    with pytest.raises(ConfigError) as caught:
        config_from_mapping(data, env={})
    assert message in str(caught.value)
    assert "\n" not in str(caught.value)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("mqtt:\n  host: [unclosed\n")
    with pytest.raises(ConfigError, match=r"not valid YAML \(line 3\)"):
        load_config(broken)
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing\n")
    assert load_config(empty, env={}) == AgentConfig()


def test_overrides() -> None:
    base = config_from_mapping({"mqtt": {"host": "broker.lan"}}, env={})
    config = apply_overrides(base, vehicle_url="tcpout://127.0.0.1:5760", vehicle_id="uav9",
                             mqtt_host="127.0.0.1", mqtt_port=1884, state_dir="/tmp/umca-state")
    assert config.vehicle.url == "tcpout://127.0.0.1:5760" and config.vehicle.id == "uav9"
    assert (config.mqtt.host, config.mqtt.port) == ("127.0.0.1", 1884)
    assert config.mqtt.client_id == "umca-uav9"  # the default client id follows the vehicle id
    assert str(config.agent.state_dir) == "/tmp/umca-state"
    assert apply_overrides(base) == base
    pinned = config_from_mapping({"mqtt": {"client_id": "pinned"}}, env={})
    assert apply_overrides(pinned, vehicle_id="uav9").mqtt.client_id == "pinned"
    with pytest.raises(ConfigError, match="--vehicle-url: scheme"):
        apply_overrides(base, vehicle_url="udp://:14540")
    with pytest.raises(ConfigError, match="--mqtt-port"):
        apply_overrides(base, mqtt_port=99999)
    with pytest.raises(ConfigError, match="--vehicle-id"):
        apply_overrides(base, vehicle_id="a b")


def test_tls_context_from_config() -> None:
    import ssl

    from umca.agent.config import TlsConfig
    from umca.agent.mqtt import tls_context

    assert tls_context(TlsConfig()) is None
    verified = tls_context(TlsConfig(enabled=True))
    assert verified is not None and verified.verify_mode == ssl.CERT_REQUIRED and verified.check_hostname
    insecure = tls_context(TlsConfig(enabled=True, insecure=True))
    assert insecure is not None and insecure.verify_mode == ssl.CERT_NONE


def test_baseline_strategies_are_configuration_and_survive_overrides() -> None:
    config = config_from_mapping({"agent": {"replanning": False, "replan_mode": "full"},
                                  "planning": {"ordering": "distance"}}, env={})
    assert (config.agent.replanning, config.agent.replan_mode, config.planning.ordering) == (False, "full", "distance")
    overridden = apply_overrides(config, vehicle_url="udpin://0.0.0.0:14600", mqtt_port=1999)
    assert overridden.planning.ordering == "distance" and overridden.agent.replanning is False
    with pytest.raises(ConfigError, match=r"planning.ordering"):
        config_from_mapping({"planning": {"ordering": "random"}}, env={})
    with pytest.raises(ConfigError, match=r"agent.replan_mode"):
        config_from_mapping({"agent": {"replan_mode": "sometimes"}}, env={})
