"""The systemd notification protocol (``sd_notify(3)``) in the standard library, for Type=notify.

The unit runs the agent with ``Type=notify`` and ``WatchdogSec=``: systemd passes a datagram
socket in ``$NOTIFY_SOCKET`` (a path, or an abstract name written with a leading ``@``) and,
with a watchdog, ``$WATCHDOG_USEC``. The agent says ``READY=1`` once its links are up and then
``WATCHDOG=1`` from its supervision loop at least every half period; if the loop stalls, systemd
kills and restarts the agent. Outside systemd every call is a cheap no-op, so the same code runs
on a laptop.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

__all__ = ["Notifier"]

_log = logging.getLogger(__name__)


class Notifier:
    """Sends notifications to the service manager, if there is one.

    Args:
        env: where to find ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID``
            (default ``os.environ``).
    """

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        address = env.get("NOTIFY_SOCKET") or None
        if address is not None and address.startswith("@"):
            address = "\0" + address[1:]  # an abstract socket name
        self._address = address
        self._watchdog_s = self._read_watchdog(env)

    @staticmethod
    def _read_watchdog(env: Mapping[str, str]) -> float | None:
        try:
            usec = int(env.get("WATCHDOG_USEC", ""))
        except ValueError:
            return None
        pid = env.get("WATCHDOG_PID")
        if usec <= 0 or (pid is not None and pid != str(os.getpid())):
            return None  # the watchdog is meant for another process
        return usec / 1e6

    @property
    def enabled(self) -> bool:
        """True when running under a service manager that listens for notifications."""
        return self._address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send ``WATCHDOG=1`` (half the configured period), None if not wanted."""
        return None if self._watchdog_s is None else self._watchdog_s / 2

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=value`` lines in one datagram; returns whether it was sent.

        A failure is logged, never raised: a lost notification must not take the agent down
        (systemd's watchdog will act if they keep failing).
        """
        if self._address is None:
            return False
        message = "\n".join(assignments).encode()
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
                sock.connect(self._address)
                sock.sendall(message)
        except OSError as exc:
            _log.warning("sd_notify %s failed: %s", assignments[0] if assignments else "", exc)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")
