"""USEM: the vehicle's filtered state from noisy, irregular telemetry.

A constant-velocity Kalman filter per axis group (east/north, and up) fuses position fixes and
velocity reports; battery charge is smoothed and its drain rate estimated; every source carries
its last-update time so staleness is a flag, not a guess. Time comes in with each observation
(``t_s``): the estimator never reads a clock, so replaying a log gives the same estimates.

The drain is a measurement only once it deserves trust (:class:`DrainFit`): a pack sags under
the take-off load (the first ``DRAIN_SAG_S`` airborne are left out), and a few seconds of a
sagging or quantised charge extrapolate to nonsense (issue 18: PX4 SITL's battery read 75 % four
seconds after take-off, and the agent went home with a pack that would have flown the mission).
Until ``DRAIN_CONFIDENT_S`` of airborne samples and ``DRAIN_CONFIDENT_USED`` of the charge are in,
the drain is "rated" (the pack's endurance, as the plan assumed); after, "measured".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from umca.modules.mission import Point

POSITION_STALE_S = 3.0
BATTERY_STALE_S = 10.0
LINK_STALE_S = 3.0
# The drain measurement (vehicle seconds and fractions of the pack). PX4 SITL drains linearly
# (SIM_BAT_DRAIN); a real pack sags for a few seconds at take-off and reports whole percents, so:
DRAIN_SAG_S = 10.0  # left out after each take-off
DRAIN_CONFIDENT_S = 30.0  # of samples after that, and
DRAIN_CONFIDENT_USED = 0.02  # of the charge used over them, before the measurement counts
DRAIN_MEMORY_S = 120.0  # older samples fade with this time constant (headwind, payload change)


@dataclass(frozen=True, slots=True)
class DrainFit:
    """Least-squares slope of charge against time, older samples fading (exponential weights).

    Sums are kept relative to the first sample (``t0``), so that they stay small and the fit
    stays exact over a long flight; ``used`` is the charge spent since ``t0`` by the raw reports.
    """

    t0: float | None = None
    f0: float = 0.0
    last_t: float = 0.0
    last_f: float = 0.0
    w: float = 0.0
    st: float = 0.0
    sf: float = 0.0
    stt: float = 0.0
    stf: float = 0.0

    def add(self, t_s: float, fraction: float) -> DrainFit:
        if self.t0 is None:
            return DrainFit(t0=t_s, f0=fraction, last_t=t_s, last_f=fraction, w=1.0, st=0.0, sf=fraction,
                            stt=0.0, stf=0.0)
        if t_s <= self.last_t:
            return self
        k = math.exp(-(t_s - self.last_t) / DRAIN_MEMORY_S)
        t = t_s - self.t0
        return replace(self, last_t=t_s, last_f=fraction, w=self.w * k + 1.0, st=self.st * k + t,
                       sf=self.sf * k + fraction, stt=self.stt * k + t * t, stf=self.stf * k + t * fraction)

    @property
    def span_s(self) -> float:
        return 0.0 if self.t0 is None else self.last_t - self.t0

    @property
    def used(self) -> float:
        return 0.0 if self.t0 is None else self.f0 - self.last_f

    @property
    def confident(self) -> bool:
        return self.span_s >= DRAIN_CONFIDENT_S and self.used >= DRAIN_CONFIDENT_USED

    @property
    def drain_per_s(self) -> float:
        """The measured drain (fraction per second, >= 0); 0 until the fit is :attr:`confident`."""
        denominator = self.w * self.stt - self.st * self.st
        if not self.confident or denominator <= 1e-12:
            return 0.0
        return max(0.0, -(self.w * self.stf - self.st * self.sf) / denominator)


@dataclass(frozen=True, slots=True)
class Kalman:
    """State ``[p, v]`` per axis (columns), shared 2x2 covariance (the axes are independent)."""

    t_s: float
    mean: np.ndarray  # (2, k): row 0 position, row 1 velocity; k axes
    cov: np.ndarray  # (2, 2)
    accel_sigma: float  # process noise: unmodelled acceleration, m/s^2

    def predict(self, t_s: float) -> Kalman:
        dt = max(0.0, t_s - self.t_s)
        if dt == 0.0:
            return self
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = self.accel_sigma**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        return Kalman(t_s, f @ self.mean, f @ self.cov @ f.T + q, self.accel_sigma)

    def update(self, row: int, measured: np.ndarray, sigma: float) -> Kalman:
        """Fuse a measurement of the position (row 0) or the velocity (row 1) of every axis."""
        h = np.zeros((1, 2))
        h[0, row] = 1.0
        s = float((h @ self.cov @ h.T)[0, 0]) + sigma**2
        gain = (self.cov @ h.T) / s  # (2, 1)
        innovation = measured - self.mean[row]
        mean = self.mean + gain @ innovation[None, :]
        cov = (np.eye(2) - gain @ h) @ self.cov
        return Kalman(self.t_s, mean, cov, self.accel_sigma)


def _new_filter(t_s: float, position: np.ndarray, sigma: float, accel_sigma: float) -> Kalman:
    mean = np.vstack([position, np.zeros_like(position)])
    return Kalman(t_s, mean, np.diag([sigma**2, 25.0]), accel_sigma)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the supervision modules know of the vehicle at ``t_s``."""

    t_s: float
    position: Point | None  # local ENU metres
    altitude_m: float | None  # above home
    velocity: Point  # east, north m/s
    climb_m_s: float
    position_sigma_m: float
    battery_fraction: float | None
    battery_drain_per_s: float  # measured, fraction per second, >= 0; 0 until the measurement is trusted
    armed: bool
    in_air: bool
    mode: str
    mission_seq: int | None  # the autopilot's current mission item (its own numbering)
    position_stale: bool
    battery_stale: bool
    link_stale: bool
    battery_drain_measured_s: float = 0.0  # the airborne span the measured drain comes from (0: rated)
    battery_drain_sampled_s: float = 0.0  # airborne span sampled so far, trusted or not
    battery_drain_used: float = 0.0  # charge used over that span

    @property
    def speed_m_s(self) -> float:
        return math.hypot(*self.velocity)

    def drain_per_s(self, endurance_s: float | None) -> float:
        """The drain to judge by: the measured one once trusted, else the pack's rated drain (the
        plan's own estimate), else 0 (nothing known)."""
        if self.battery_drain_measured_s > 0:
            return self.battery_drain_per_s
        return 1.0 / endurance_s if endurance_s else 0.0

    def drain_source(self, endurance_s: float | None) -> str:
        if self.battery_drain_measured_s > 0:
            return f"measured over {self.battery_drain_measured_s:.0f} s airborne"
        why = (f"{self.battery_drain_sampled_s:.0f} s and {self.battery_drain_used:.1%} sampled of "
               f"{DRAIN_CONFIDENT_S:.0f} s and {DRAIN_CONFIDENT_USED:.0%}")
        if endurance_s:
            return f"rated ({endurance_s / 60:.0f} min pack; measurement not trusted yet: {why})"
        return f"unknown (no rated endurance; measurement not trusted yet: {why})"


@dataclass(frozen=True, slots=True)
class StateEstimator:
    """Immutable: every ``with_*`` returns a new estimator."""

    horizontal: Kalman | None = None
    vertical: Kalman | None = None
    battery_fraction: float | None = None
    battery_raw: float | None = None  # the last reported charge, unsmoothed
    drain: DrainFit = DrainFit()
    airborne_t_s: float | None = None  # when the vehicle last left the ground (None: on it)
    battery_t_s: float | None = None
    position_t_s: float | None = None
    link_t_s: float | None = None
    armed: bool = False
    in_air: bool = False
    mode: str = "unknown"
    mission_seq: int | None = None
    accel_sigma: float = 2.0

    def with_position(self, t_s: float, xy: Point, altitude_m: float, sigma_m: float = 2.0) -> StateEstimator:
        p = np.asarray(xy, dtype=np.float64)
        h = self.horizontal
        h = _new_filter(t_s, p, sigma_m, self.accel_sigma) if h is None else h.predict(t_s).update(0, p, sigma_m)
        v = self.vertical
        alt = np.array([altitude_m])
        v = _new_filter(t_s, alt, sigma_m, self.accel_sigma) if v is None else v.predict(t_s).update(0, alt, sigma_m)
        return replace(self, horizontal=h, vertical=v, position_t_s=t_s, link_t_s=t_s)

    def with_velocity(self, t_s: float, east_m_s: float, north_m_s: float, up_m_s: float,
                      sigma_m_s: float = 0.3) -> StateEstimator:
        if self.horizontal is None or self.vertical is None:
            return replace(self, link_t_s=t_s)
        h = self.horizontal.predict(t_s).update(1, np.array([east_m_s, north_m_s]), sigma_m_s)
        v = self.vertical.predict(t_s).update(1, np.array([up_m_s]), sigma_m_s)
        return replace(self, horizontal=h, vertical=v, link_t_s=t_s)

    def with_battery(self, t_s: float, fraction: float) -> StateEstimator:
        fraction = min(1.0, max(0.0, fraction))
        smoothed = fraction
        if self.battery_fraction is not None and self.battery_t_s is not None and t_s > self.battery_t_s:
            smoothed = self.battery_fraction + 0.3 * (fraction - self.battery_fraction)
        drain = self.drain
        if self.airborne_t_s is not None and t_s - self.airborne_t_s >= DRAIN_SAG_S:
            drain = drain.add(t_s, fraction)  # raw reports: a smoothed charge lags, and bends the fit
        return replace(self, battery_fraction=smoothed, battery_raw=fraction, drain=drain, battery_t_s=t_s,
                       link_t_s=t_s)

    @property
    def battery_drain_per_s(self) -> float:
        return self.drain.drain_per_s

    def with_status(self, t_s: float, *, armed: bool | None = None, in_air: bool | None = None,
                    mode: str | None = None, mission_seq: int | None = None) -> StateEstimator:
        airborne_t = self.airborne_t_s
        if in_air is True and not self.in_air:
            airborne_t = t_s  # a take-off: the drain is measured afresh from here, after the sag
        elif in_air is False:
            airborne_t = None
        return replace(
            self,
            airborne_t_s=airborne_t,
            drain=DrainFit() if airborne_t != self.airborne_t_s else self.drain,
            armed=self.armed if armed is None else armed,
            in_air=self.in_air if in_air is None else in_air,
            mode=self.mode if mode is None else mode,
            mission_seq=self.mission_seq if mission_seq is None else mission_seq,
            link_t_s=t_s,
        )

    def estimate(self, t_s: float) -> VehicleState:
        position = altitude = None
        velocity = (0.0, 0.0)
        climb = 0.0
        sigma = math.inf
        if self.horizontal is not None and self.vertical is not None:
            h = self.horizontal.predict(t_s)
            v = self.vertical.predict(t_s)
            position = (float(h.mean[0, 0]), float(h.mean[0, 1]))
            velocity = (float(h.mean[1, 0]), float(h.mean[1, 1]))
            altitude = float(v.mean[0, 0])
            climb = float(v.mean[1, 0])
            sigma = math.sqrt(float(h.cov[0, 0]))
        return VehicleState(
            t_s=t_s, position=position, altitude_m=altitude, velocity=velocity, climb_m_s=climb,
            position_sigma_m=sigma, battery_fraction=self.battery_fraction,
            battery_drain_per_s=self.battery_drain_per_s, armed=self.armed, in_air=self.in_air,
            mode=self.mode, mission_seq=self.mission_seq,
            position_stale=self.position_t_s is None or t_s - self.position_t_s > POSITION_STALE_S,
            battery_stale=self.battery_t_s is None or t_s - self.battery_t_s > BATTERY_STALE_S,
            link_stale=self.link_t_s is None or t_s - self.link_t_s > LINK_STALE_S,
            battery_drain_measured_s=self.drain.span_s if self.drain.confident else 0.0,
            battery_drain_sampled_s=self.drain.span_s, battery_drain_used=max(0.0, self.drain.used),
        )


SETTLE_S = 1.0  # after a gap, fresh samples for this long before supervision judges again


@dataclass(frozen=True, slots=True)
class Freshness:
    """Whether supervision may judge the flight from the telemetry it has.

    A frozen or just-returned link shows a vehicle where it no longer is and a mission item it
    has long left: judging from that reports deviations and stalls that are not there. So no
    deviation, stall or battery decision is made on telemetry older than ``LINK_STALE_S``, and
    after a gap only once a position and a mission-progress report have arrived since the link
    came back and it has stayed up for ``SETTLE_S``. Times are the caller's clock (``t_s``).
    """

    last_t: float | None = None
    back_t: float | None = None  # when samples resumed after the latest gap
    position_t: float | None = None
    progress_t: float | None = None

    def observe(self, t_s: float, *, position: bool = False, progress: bool = False) -> Freshness:
        back = self.back_t
        if self.last_t is not None and t_s - self.last_t > LINK_STALE_S:
            back = t_s
        return Freshness(last_t=t_s, back_t=back,
                         position_t=t_s if position else self.position_t,
                         progress_t=t_s if progress else self.progress_t)

    def not_judgeable(self, t_s: float) -> str | None:
        """Why supervision must not decide now, or None when it may."""
        if self.last_t is None:
            return "no telemetry yet"
        if t_s - self.last_t > LINK_STALE_S:
            return f"telemetry is stale (nothing for {t_s - self.last_t:.0f} s): the autopilot keeps its mission"
        if self.back_t is not None:
            fresh = [k for k, seen in (("position", self.position_t), ("mission progress", self.progress_t))
                     if seen is None or seen < self.back_t]
            if fresh or t_s - self.back_t < SETTLE_S:
                waiting = " and ".join(fresh) if fresh else "settled data"
                return f"telemetry is back since {t_s - self.back_t:.1f} s: waiting for a fresh {waiting}"
        return None
