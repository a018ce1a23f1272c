"""Target events end to end, both flavours: bad payloads, add_target, set_priority, remove_target.

One flight per flavour: the agent starts with ``--mission``; once airborne the test sends a batch
of broken payloads (each rejected, nothing changes), adds a target, reverses the priorities of
the pending targets and removes one. The trace (ground truth) must show the new target serviced
at its position, the service order following the new priorities, the removed target never
serviced, every other target serviced once, and the mission completed at home.
"""

from __future__ import annotations

import json

import pytest

from .checks import assert_completed_at_home, first_service_t
from .harness import done, flight

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

TARGETS = [
    {"id": "T1", "at": [-60, 420], "task": "photo"},
    {"id": "T2", "at": [260, 380], "task": "inspect", "duration": 4},
    {"id": "T3", "at": [380, 40], "task": "video", "duration": 4},
]
MISSION = {
    "version": 1, "name": "e2e-targets",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "home": [0, 0],
    "cruise_altitude": 30, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "targets": TARGETS,
}
NEW = {"id": "TN", "at": [120, 520], "task": "drop"}


def bad_payloads(new_id) -> list[tuple[str, bytes, str]]:  # type: ignore[no-untyped-def]
    """(what, payload, where the rejection goes: 'errors' or an event id for a rejected reply)."""
    ok_target = {"id": "TX", "at": [10, 10], "task": "photo"}
    ids = [new_id("bad") for _ in range(7)]
    return [
        ("not JSON", b"{this is not json", "errors"),
        ("not UTF-8", b"\xff\xfe\x00garbage", "errors"),
        ("no id", json.dumps({"v": 1, "type": "pause"}).encode(), "errors"),
        ("oversized", json.dumps({"v": 1, "id": ids[0], "type": "add_target", "target": ok_target,
                                  "pad": "x" * 70_000}).encode(), "errors"),
        ("unknown type", json.dumps({"v": 1, "id": ids[1], "type": "barrel_roll"}).encode(), ids[1]),
        ("wrong version", json.dumps({"v": 2, "id": ids[2], "type": "add_target",
                                      "target": ok_target}).encode(), ids[2]),
        ("out-of-schema target", json.dumps({"v": 1, "id": ids[3], "type": "add_target",
                                             "target": {"id": "TX", "at": [10, 10], "task": "dance"}}).encode(),
         ids[3]),
        ("target out of range", json.dumps({"v": 1, "id": ids[4], "type": "add_target",
                                            "target": {"id": "TX", "at": [10, "north"], "task": "photo"}}).encode(),
         ids[4]),
        ("extra field", json.dumps({"v": 1, "id": ids[5], "type": "pause", "please": True}).encode(), ids[5]),
        ("unknown target", json.dumps({"v": 1, "id": ids[6], "type": "remove_target",
                                       "target_id": "NOPE"}).encode(), ids[6]),
    ]


async def send_bad_payloads(f) -> None:  # type: ignore[no-untyped-def]
    plans_before = len(f.plans)
    for what, payload, where in bad_payloads(f.new_id):
        errors_before = len(f.errors)
        await f.send_raw(payload)
        if where == "errors":
            error = await f._wait(lambda n=errors_before: f.errors[n] if len(f.errors) > n else None, 10,
                                  f"an error for the {what} payload")
            assert error["v"] == 1 and error["error"], (what, error)
            if what == "oversized":
                assert "too large" in error["error"], error
                assert len(error["payload_excerpt"]) <= 200
            if what == "not JSON":
                assert "not JSON" in error["error"] and error["payload_excerpt"] == "{this is not json"
        else:
            reply = await f.reply(where, 10)
            assert reply["result"] == "rejected", (what, reply)
            assert reply["reason"], (what, reply)
    assert len(f.plans) == plans_before, "a bad payload changed the plan"
    assert f.agent.returncode is None


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_target_events_and_bad_payloads(flavour, tmp_path, flights) -> None:
    async with flight(tmp_path, flavour, MISSION, registry=flights) as f:
        await f.wait_airborne()
        await send_bad_payloads(f)

        reply = await f.send({"type": "add_target", "target": NEW})
        assert reply["result"] == "replanned", reply
        assert "TN" in f.current_plan()["route"]["order"]

        # Reverse the order of service of the pending targets by priority.
        status = f.status()
        assert not [t for t in done(status) if t.startswith("T")], "a target was done before set_priority"
        order = [s for s in f.current_plan()["route"]["order"] if s.startswith("T")]
        priorities = {stop: k + 1 for k, stop in enumerate(order)}  # the last one first now
        reply = await f.send({"type": "set_priority", "priorities": priorities})
        assert reply["result"] == "replanned", reply
        new_order = [s for s in f.current_plan()["route"]["order"] if s.startswith("T")]
        assert new_order == order[::-1], (order, new_order)

        # Remove an original target that is not the one being flown to.
        removed = next(s for s in new_order[1:] if s != "TN")
        reply = await f.send({"type": "remove_target", "target_id": removed})
        assert reply["result"] == "replanned", reply
        assert removed not in f.current_plan()["route"]["order"]
        reply = await f.send({"type": "remove_target", "target_id": removed})
        assert reply["result"] == "rejected", reply  # gone already

        await f.wait_finished()

    targets = {t["id"]: t for t in [*TARGETS, NEW]}
    kept = [targets[s] for s in new_order if s != removed]
    assert_completed_at_home(f, serviced=kept, not_serviced=[targets[removed]])
    # (The new target's drop is among them: once, within 4 m of it.)
    # The order of service follows the new priorities (higher first).
    times = [first_service_t(f.trace, t) for t in kept]
    assert times == sorted(times), list(zip([t["id"] for t in kept], times, strict=True))
    assert f.agent_exits == [0]
