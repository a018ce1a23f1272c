"""Does the autopilot enforce the exclusion zones we upload? Decided from its fence parameters.

An uploaded fence is only a file on the vehicle until the autopilot is told to act on it:
ArduPilot enforces nothing while ``FENCE_ENABLE=0`` (its default, notes 7.8), ignores polygons
unless ``FENCE_TYPE`` has the polygon bit (4), and only reports a breach with ``FENCE_ACTION=0``;
PX4 does nothing visible on a breach with ``GF_ACTION`` 0 (none) or 1 (warning only).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

ARDUPILOT_FENCE_PARAMS = ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION")
PX4_FENCE_PARAMS = ("GF_ACTION",)
FENCE_TYPE_POLYGON = 4
PX4_GF_ACTION_HOLD = 2  # the least action that keeps the vehicle out: 0 none, 1 warning, 2 hold, 3 RTL...


@dataclass(frozen=True, slots=True)
class FenceStatus:
    """``enforced``: None when the parameters could not be read; ``why``: the deciding parameter."""

    enforced: bool | None
    why: str


def _value(params: Mapping[str, int | None], name: str) -> int | None:
    return params.get(name)


def ardupilot_fence_status(params: Mapping[str, int | None]) -> FenceStatus:
    enable, kind, action = (_value(params, n) for n in ARDUPILOT_FENCE_PARAMS)
    if enable is None:
        return FenceStatus(None, "FENCE_ENABLE unreadable")
    if enable == 0:
        return FenceStatus(False, "FENCE_ENABLE=0")
    if kind is None:
        return FenceStatus(None, "FENCE_TYPE unreadable")
    if not kind & FENCE_TYPE_POLYGON:
        return FenceStatus(False, f"FENCE_TYPE={kind} (no polygon bit {FENCE_TYPE_POLYGON})")
    if action == 0:
        return FenceStatus(False, "FENCE_ACTION=0 (report only)")
    return FenceStatus(True, f"FENCE_ENABLE={enable}, FENCE_TYPE={kind}, FENCE_ACTION={action}")


def px4_fence_status(params: Mapping[str, int | None]) -> FenceStatus:
    action = _value(params, "GF_ACTION")
    if action is None:
        return FenceStatus(None, "GF_ACTION unreadable")
    if action < PX4_GF_ACTION_HOLD:
        return FenceStatus(False, f"GF_ACTION={action} ({'none' if action == 0 else 'warning only'})")
    return FenceStatus(True, f"GF_ACTION={action}")


def ardupilot_fence_enable(params: Mapping[str, int | None]) -> dict[str, int]:
    """The parameter writes that make ArduPilot enforce polygon fences (FENCE_ACTION is the pilot's)."""
    writes: dict[str, int] = {}
    if _value(params, "FENCE_ENABLE") != 1:
        writes["FENCE_ENABLE"] = 1
    kind = _value(params, "FENCE_TYPE")
    if kind is not None and not kind & FENCE_TYPE_POLYGON:
        writes["FENCE_TYPE"] = kind | FENCE_TYPE_POLYGON
    return writes


def px4_fence_enable(params: Mapping[str, int | None]) -> dict[str, int]:
    """GF_ACTION raised to hold when it was none or warning; a stronger action is kept."""
    action = _value(params, "GF_ACTION")
    return {} if action is not None and action >= PX4_GF_ACTION_HOLD else {"GF_ACTION": PX4_GF_ACTION_HOLD}
