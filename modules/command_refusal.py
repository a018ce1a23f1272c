"""Will a refused arm or take-off pass if we wait? Decided from MAV_RESULT and the autopilot's STATUSTEXT.

The MAVLink spec (MAV_RESULT) gives the intent of each code:

- ``TEMPORARILY_REJECTED`` (1): "should be fixed just by waiting (e.g. ... can't arm because have
  not got GPS lock)" -> passing: retry.
- ``DENIED`` (2): "Retrying same command and parameters will not work" -> permanent, unless the
  autopilot's STATUSTEXT names a passing reason (PX4 answers an arm before its position estimate
  is ready with DENIED and says why).
- ``UNSUPPORTED`` (3): the command is unknown -> permanent.
- ``FAILED`` (4): "any problem that must be fixed before the command can succeed" -> permanent in
  the spec, but ArduPilot answers FAILED to pre-arm failures while its EKF converges ("Arm: Need
  Position Estimate", notes 7.5) and to a take-off issued right after arming (notes 7.11), so a
  dialect lists FAILED among its passing results.

A STATUSTEXT that names a lasting cause (calibration, battery, safety switch, RC) ends the wait
whatever the code. No answer at all (a lost COMMAND_ACK) is passing: the link decides that.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from umca.modules.mavlink_commands import (
    RESULT_FAILED,
    RESULT_NAMES,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
)

PASSING_TEXT = re.compile(
    r"need position estimate|position estimate|\bekf|\bgps|gps fix|home position|not ready|waiting|"
    r"initiali[sz]|prearm: .*(?:yaw|gyros? (?:still )?settling|compass.*(?:calibrating|settling))|"
    r"takeoff.*(?:not armed|disarmed)|throttle too high", re.IGNORECASE)
LASTING_TEXT = re.compile(
    r"calibrat|battery|safety switch|\brc\b|radio|hardware|check board|config error|"
    r"mode not armable|not supported|unsupported|frame|motor (?:interlock|emergency)", re.IGNORECASE)


@dataclass(frozen=True, slots=True)
class Refusal:
    """What a refused command means: ``passing`` (retry until the deadline) and the reason to show."""

    passing: bool
    reason: str


def classify_refusal(result: int | None, texts: Sequence[str], passing_results: frozenset[int]) -> Refusal:
    """``result``: MAV_RESULT of the refusal (None: no acknowledgement); ``texts``: the autopilot's
    STATUSTEXT since the attempt, newest last; ``passing_results``: the dialect's passing codes."""
    why = next((t for t in reversed(texts) if t.strip()), None)
    code = "no acknowledgement" if result is None else RESULT_NAMES.get(result, f"MAV_RESULT {result}")
    reason = f"{why} ({code})" if why else code
    if result == RESULT_UNSUPPORTED:
        return Refusal(False, reason)
    if any(LASTING_TEXT.search(t) for t in texts) and not any(PASSING_TEXT.search(t) for t in texts):
        return Refusal(False, reason)
    if result is None or result in passing_results or any(PASSING_TEXT.search(t) for t in texts):
        return Refusal(True, reason)
    return Refusal(False, reason)


# Per-autopilot passing codes (see the module docstring).
ARDUPILOT_PASSING = frozenset({RESULT_TEMPORARILY_REJECTED, RESULT_FAILED})
PX4_PASSING = frozenset({RESULT_TEMPORARILY_REJECTED})
