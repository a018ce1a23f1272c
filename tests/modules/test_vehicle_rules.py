"""Pure rules of the vehicle adapter: which refusals pass, whether the fence is enforced."""

from __future__ import annotations

import pytest

from umca.modules.command_refusal import ARDUPILOT_PASSING, PX4_PASSING, classify_refusal
from umca.modules.fence_status import (
    ardupilot_fence_enable,
    ardupilot_fence_status,
    px4_fence_enable,
    px4_fence_status,
)


@pytest.mark.parametrize(("result", "texts", "passing_results", "passing"), [
    (4, ["Arm: Need Position Estimate"], ARDUPILOT_PASSING, True),     # notes 7.5
    (4, ["PreArm: EKF3 IMU0 waiting for GPS"], ARDUPILOT_PASSING, True),
    (4, [], ARDUPILOT_PASSING, True),                                  # take-off right after arming, 7.11
    (1, [], PX4_PASSING, True),                                        # TEMPORARILY_REJECTED: wait
    (2, ["Arming denied: GPS fix / position estimate not ready"], PX4_PASSING, True),
    (None, [], PX4_PASSING, True),                                     # no ack: the link decides
    (2, [], PX4_PASSING, False),                                       # DENIED: retrying will not work
    (4, [], PX4_PASSING, False),                                       # FAILED, per the spec
    (3, ["PreArm: Need Position Estimate"], ARDUPILOT_PASSING, False),  # UNSUPPORTED
    (4, ["PreArm: Accels not calibrated"], ARDUPILOT_PASSING, False),
    (4, ["Arm: Battery below minimum"], ARDUPILOT_PASSING, False),
    (2, ["Arming denied: low battery"], PX4_PASSING, False),
    (4, ["PreArm: Hardware safety switch"], ARDUPILOT_PASSING, False),
])
def test_refusals(result: int | None, texts: list[str], passing_results: frozenset[int], passing: bool) -> None:
    assert classify_refusal(result, texts, passing_results).passing is passing


def test_the_reason_quotes_the_autopilot() -> None:
    refusal = classify_refusal(4, ["Arming motors", "Arm: Need Position Estimate"], ARDUPILOT_PASSING)
    assert refusal.reason == "Arm: Need Position Estimate (FAILED)"
    assert classify_refusal(2, [], PX4_PASSING).reason == "DENIED"


@pytest.mark.parametrize(("params", "enforced", "why"), [
    ({"FENCE_ENABLE": 0, "FENCE_TYPE": 7, "FENCE_ACTION": 1}, False, "FENCE_ENABLE=0"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 3, "FENCE_ACTION": 1}, False, "FENCE_TYPE=3 (no polygon bit 4)"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 7, "FENCE_ACTION": 0}, False, "FENCE_ACTION=0 (report only)"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 4, "FENCE_ACTION": 1}, True, "FENCE_ENABLE=1, FENCE_TYPE=4, FENCE_ACTION=1"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": None, "FENCE_ACTION": 1}, None, "FENCE_TYPE unreadable"),
    ({}, None, "FENCE_ENABLE unreadable"),
])
def test_ardupilot_fence(params: dict, enforced: bool | None, why: str) -> None:
    status = ardupilot_fence_status(params)
    assert (status.enforced, status.why) == (enforced, why)


@pytest.mark.parametrize(("action", "enforced", "why"), [
    (0, False, "GF_ACTION=0 (none)"), (1, False, "GF_ACTION=1 (warning only)"), (2, True, "GF_ACTION=2"),
    (3, True, "GF_ACTION=3"), (None, None, "GF_ACTION unreadable"),
])
def test_px4_fence(action: int | None, enforced: bool | None, why: str) -> None:
    status = px4_fence_status({"GF_ACTION": action})
    assert (status.enforced, status.why) == (enforced, why)


def test_enabling_the_fence() -> None:
    assert ardupilot_fence_enable({"FENCE_ENABLE": 0, "FENCE_TYPE": 3, "FENCE_ACTION": 1}) == \
        {"FENCE_ENABLE": 1, "FENCE_TYPE": 7}
    assert ardupilot_fence_enable({"FENCE_ENABLE": 1, "FENCE_TYPE": 7}) == {}
    assert ardupilot_fence_enable({"FENCE_ENABLE": 0}) == {"FENCE_ENABLE": 1}
    assert px4_fence_enable({"GF_ACTION": 0}) == {"GF_ACTION": 2}
    assert px4_fence_enable({"GF_ACTION": 1}) == {"GF_ACTION": 2}
    assert px4_fence_enable({"GF_ACTION": 3}) == {}
