"""What the real-SITL flights share: the mission, the agent's configuration, the timings line and
the ground-truth checks (from the SITL's own position on the ground-station link)."""

from __future__ import annotations

import math
import re

from e2e.harness import AGENT_CONFIG, Flight

from .ground_station import GroundStation

T = {
    "T1": {"id": "T1", "at": [0, 150], "task": "photo"},
    "T2": {"id": "T2", "at": [220, 150], "task": "photo", "after": ["T1"]},
    "T3": {"id": "T3", "at": [220, 0], "task": "photo", "after": ["T2"]},
}
T4 = {"id": "T4", "at": [110, 70], "task": "photo"}
O1 = {"id": "O1", "polygon": [[100, -15], [120, -15], [120, 15], [100, 15]]}
MISSION = {
    "version": 1, "name": "sitl-ardupilot",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}, "home": [0, 0],
    "cruise_altitude": 25, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "targets": list(T.values()), "obstacles": [O1],
}
# The real SITL's take-off and landing are slow next to the built-in simulator's.
CONFIG = AGENT_CONFIG.replace("connect_timeout_s: 30", "connect_timeout_s: 60")
HOME = (0.0, 0.0)


def timings(f: Flight, gcs: GroundStation) -> dict[str, object]:
    """Boot (first heartbeat) to armed, in wall and vehicle seconds; each plan's planning and
    upload time (the agent's log); each event's receipt-to-reply time; the speed-up achieved."""
    first, armed = gcs.beats[0].t, next((b.t for b in gcs.beats if b.armed), None)
    armed_fix = next((x for x in gcs.fixes if armed is not None and x.t >= armed), None)
    plans = re.findall(r"plan \d+ \(([\w_]+)[^)]*\).*planned in ([\d.]+) ms, uploaded in (\d+) ms", f.log_text())
    span = gcs.fixes[-1].t - gcs.fixes[0].t
    return {"boot_to_armed_s": None if armed is None else round(armed - first, 1),
            "boot_to_armed_vehicle_s": None if armed_fix is None else round(armed_fix.boot_ms / 1e3, 1),
            "plans": [{"reason": r, "planned_ms": float(p), "upload_ms": int(u)} for r, p, u in plans],
            "event_to_reply_ms": {r["id"].split("-")[1]: r.get("handled_ms") for r in f.replies.values()},
            "speedup": round((gcs.fixes[-1].boot_ms - gcs.fixes[0].boot_ms) / 1e3 / span, 2),
            "wall_s": round(gcs.fixes[-1].t - first, 1)}


def assert_flown_home(f: Flight, gcs: GroundStation, targets: list[dict]) -> None:
    """One take-off, each target passed within 5 m, landed and disarmed at home, agent exit 0."""
    assert gcs.take_offs() == 1, f"{gcs.take_offs()} take-offs"
    for target in targets:
        closest = gcs.closest(tuple(target["at"]))
        assert closest <= 5.0, f"{target['id']} at {target['at']}: closest pass {closest:.1f} m"
    last = gcs.fixes[-1]
    # On the ground by the autopilot's own landed state; its altitude estimate may drift (PX4 SIH
    # read 1.2 m above home after landing, measured).
    assert gcs.landed and gcs.landed[-1][1] == 1, f"landed state {gcs.landed[-3:]}"
    assert last.rel_alt < 3.0 and math.dist((last.x, last.y), HOME) < 3.0, f"ended at {last}"
    assert not gcs.beats[-1].armed, "still armed at the end"
    assert f.agent_exits == [0], f.agent_exits
