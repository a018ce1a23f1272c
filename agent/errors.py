"""The agent's one exception family. Every error the runtime raises on purpose is an AgentError.

::

    AgentError                    anything the agent raises on purpose
    ├── ConfigError               the configuration file or a command-line override is unusable
    ├── LinkError                 a link to the outside world (autopilot, broker) misbehaves
    │   ├── LinkTimeout           a bounded wait on the link ran out
    │   └── LinkLost              the link went away (socket closed, heartbeat stopped)
    ├── CommandRejected(result, origin, params)
    │   │                         the autopilot answered a command with something other than success
    │   └── MissionInvalid        it took an upload, then found the mission not valid (PX4's check)
    └── SafetyViolation           a plan or an action would break a safety rule (zone, fence, battery)

Adapters translate vendor exceptions (aiomqtt, MAVSDK) into this tree at the boundary and keep
the cause (``raise LinkLost(...) from exc``), so nothing above ``agent/`` needs to know which
library is underneath. Recoverable link failures are handled inside their adapter's reconnect
loop; only what the agent cannot work around reaches the root task group.

Planning failures are not exceptions: the planners return a result with a reason. An inbound event
that cannot be accepted is the contract's :class:`~umca.modules.contract.EventError` (a ValueError,
re-exported here), not an AgentError: it is answered, never raised to the top.
"""

from __future__ import annotations

from collections.abc import Sequence

from umca.modules.contract import EventError

__all__ = [
    "AgentError",
    "CommandRejected",
    "ConfigError",
    "EventError",
    "LinkError",
    "LinkLost",
    "LinkTimeout",
    "MissionInvalid",
    "SafetyViolation",
]


class AgentError(Exception):
    """Root of the agent's exceptions; ``except* AgentError`` at the top exits non-zero."""


class ConfigError(AgentError):
    """One line naming the key and the problem, e.g. ``mqtt.port: must be 1..65535, got 0``."""


class LinkError(AgentError):
    """A link (MAVLink to the autopilot, MQTT to the broker) failed."""


class LinkTimeout(LinkError):
    """A bounded wait on a link expired (connect, command acknowledgement, upload)."""


class LinkLost(LinkError):
    """The peer went away: the connection closed or its heartbeat stopped."""


class CommandRejected(AgentError):
    """The autopilot refused a command: the machine-readable result, the call and its arguments."""

    def __init__(self, result: object, origin: str, params: Sequence[object] = ()) -> None:
        self.result = result
        self.origin = origin
        self.params = tuple(params)
        super().__init__(f"{result}; origin: {origin}; params: {self.params}")


class SafetyViolation(AgentError):
    """A plan or action would cross a known zone or obstacle, leave the fence, or strand the vehicle."""


class CommandRefused(CommandRejected):
    """The autopilot kept refusing an arm or a take-off; the message is the one-line reason."""

    def __init__(self, result: object, origin: str, reason: str) -> None:
        super().__init__(result, origin)
        self.reason = reason
        self.args = (f"{origin}: {reason}",)

    def __str__(self) -> str:
        return self.args[0]


class MissionInvalid(CommandRejected):
    """The autopilot acknowledged the upload and then judged the mission not valid (PX4's navigator
    checks feasibility after the transfer, and reports it in MISSION_CURRENT.mission_state). It
    holds that mission now: the previous one is gone from the vehicle. ``reason`` is in the
    autopilot's own words where it gave them."""

    def __init__(self, reason: str) -> None:
        super().__init__("INVALID", "upload check")
        self.reason = reason
        self.args = (f"the vehicle took the mission but found it not valid: {reason}",)

    def __str__(self) -> str:
        return self.args[0]
