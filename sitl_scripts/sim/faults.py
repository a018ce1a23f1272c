"""Faults on the API link, for tests and experiments: loss, latency and silent windows.

Pure decisions; the server applies them. Each direction has its own seeded random stream, so
a run with one seed drops the same packets in the same order. Silent windows are in vehicle
time (the flight's clock); latency is wall time, because the client on the far end counts wall
time.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

UP, DOWN = "up", "down"  # client -> vehicle, vehicle -> client


@dataclass
class LinkFaults:
    loss_pct: float = 0.0
    latency_ms: float = 0.0
    drops: tuple[tuple[float, float], ...] = ()  # (start, duration), seconds of vehicle time
    seed: int = 0
    # The uplink alone (client -> vehicle) silent this long from the first mission upload begun in
    # flight: a radio whose uplink fades while telemetry still comes down. The transfer's items are
    # lost; the vehicle flies on and reports it (a retry must plan from where it is by then).
    uplink_drop_on_upload_s: float = 0.0
    uplink_drop: tuple[float, float] | None = None  # (start, duration) once it began
    _rng: dict[str, random.Random] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = {UP: random.Random(self.seed * 1000003 + 11),
                     DOWN: random.Random(self.seed * 1000003 + 12)}

    @property
    def active(self) -> bool:
        return self.loss_pct > 0 or self.latency_ms > 0 or bool(self.drops) or self.uplink_drop_on_upload_s > 0

    def mission_upload_begun(self, t: float, airborne: bool) -> bool:
        """A mission upload's MISSION_COUNT came at vehicle time ``t``: whether the uplink drop begins now."""
        if self.uplink_drop_on_upload_s <= 0 or self.uplink_drop is not None or not airborne:
            return False
        self.uplink_drop = (t, self.uplink_drop_on_upload_s)
        return True

    @property
    def delay_s(self) -> float:
        return self.latency_ms / 1000.0

    def silent(self, t: float) -> bool:
        return _inside(self.drops, t)

    def passes(self, direction: str, t: float) -> bool:
        """Whether one packet going ``direction`` at vehicle time ``t`` gets through."""
        if self.silent(t):
            return False
        if direction == UP and self.uplink_drop is not None and _inside((self.uplink_drop,), t):
            return False
        return self.loss_pct <= 0 or self._rng[direction].random() * 100.0 >= self.loss_pct


def _inside(windows: tuple[tuple[float, float], ...], t: float) -> bool:
    """Whether ``t`` falls in one of the (start, duration) windows."""
    return any(start <= t < start + length for start, length in windows)
