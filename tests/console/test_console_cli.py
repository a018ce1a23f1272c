"""``umca console`` as a user starts it: bad arguments are one line and exit 2; it serves and stops cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from umca.sitl_scripts.broker import free_port


def umca_console(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    environment = {k: v for k, v in os.environ.items() if k != "UMCA_CONSOLE_PASSWORD"} | (env or {})
    return subprocess.run([sys.executable, "-m", "umca.agent.cli", "console", *args], capture_output=True,
                          text=True, timeout=30, env=environment)


@pytest.mark.parametrize("args,expected", [
    (("--listen", "8080"), "--listen: expected HOST:PORT"),
    (("--listen", "127.0.0.1:99999"), "--listen: port must be 0..65535, got 99999"),
    (("--listen", "0.0.0.0:8080"), "--listen 0.0.0.0:8080: not a loopback address; set UMCA_CONSOLE_PASSWORD"),
    (("--listen", "[::]:8080"), "not a loopback address"),
    (("--mqtt-port", "0"), "--mqtt-port: must be an integer in 1..65535, got '0'"),
    (("--mqtt-port", "abc"), "--mqtt-port: must be an integer in 1..65535, got 'abc'"),
    (("--tiles", "tiles.example/{z}/{x}/{y}.png"), "--tiles: expected an http(s) URL with {z}, {x} and {y}"),
    (("--tiles", "https://tiles.example/{z}/{x}.png"), "--tiles: expected"),
    (("--prefix", "umca/+"), "mqtt.prefix: expected topic levels without wildcards"),
    (("--config", "/nonexistent/agent.yaml"), "/nonexistent/agent.yaml: cannot read"),
    (("--mqtt-tls", "--mqtt-ca-file", "/nonexistent/ca.pem"), "mqtt.tls.ca_file: no such file"),
    (("--mqtt-password", "p"), "mqtt.username: a password is set but no username"),
])
def test_bad_arguments_are_one_line_and_exit_2(args: tuple[str, ...], expected: str) -> None:
    result = umca_console(*args)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert lines[0].startswith("umca console: ") and expected in lines[0]


def test_a_busy_port_is_one_line_and_exit_1() -> None:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        result = umca_console("--listen", f"127.0.0.1:{sock.getsockname()[1]}", "--mqtt-port", str(free_port()))
    assert result.returncode == 1
    assert result.stderr.strip().splitlines()[-1].startswith("umca console: cannot listen on 127.0.0.1:")


def test_it_serves_the_page_and_stops_on_sigterm(tmp_path: Path) -> None:
    """Broker unreachable is no reason to exit: the page says so while the console retries."""
    process = subprocess.Popen([sys.executable, "-m", "umca.agent.cli", "console", "--listen", "127.0.0.1:0",
                                "--mqtt-port", str(free_port())], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, cwd=tmp_path)
    try:
        assert process.stdout is not None
        line = process.stdout.readline()
        assert line.startswith("console  http://127.0.0.1:") and "broker localhost:" in line
        url = line.split()[1]
        with urllib.request.urlopen(url, timeout=10) as page:
            assert b"UMCA operator console" in page.read()
    finally:
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=15) == 0


def test_the_agent_configuration_gives_the_broker(tmp_path: Path) -> None:
    config = tmp_path / "agent.yaml"
    config.write_text("mqtt:\n  host: 127.0.0.1\n  port: 1\n  prefix: fleet/umca\n")
    process = subprocess.Popen([sys.executable, "-m", "umca.agent.cli", "console", "--listen", "127.0.0.1:0",
                                "--config", str(config), "--mqtt-port", "2"], stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True)
    try:
        assert process.stdout is not None
        assert "broker 127.0.0.1:2, prefix fleet/umca" in process.stdout.readline()
    finally:
        process.terminate()
        process.wait(timeout=15)
