"""Everything that parameterises one simulated flight, with the parsers the CLI uses."""

from __future__ import annotations

from dataclasses import dataclass, field

from .world import Obstacle

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)


@dataclass(frozen=True)
class SimConfig:
    flavour: str = "px4"
    speedup: float = 1.0
    home: tuple[float, float, float] = DEFAULT_HOME
    seed: int = 0
    wind_speed: float = 0.0          # m/s, steady
    wind_from_deg: float = 0.0       # where the wind blows from, degrees true
    gust_sigma: float | None = None  # m/s; None: 30 % of the steady wind
    gps_noise_m: float = 0.0         # 1-sigma horizontal noise on *reported* position
    battery_wh: float = 80.0
    hover_power_w: float = 180.0
    ekf_delay_s: float | None = None  # None: the flavour default (PX4 1 s, ArduPilot 3 s)
    position_lag_s: float | None = None  # None: the flavour default (ArduPilot 2 s, PX4 0)
    takeoff_refusal_s: float | None = None  # an injected fault: refused this long after every arm (default 0)
    arm_refusals: int | None = None         # None: the flavour default (ArduPilot 1, PX4 0)
    # API link faults (per direction, seeded): drop probability, added delay, silent windows
    loss_pct: float = 0.0
    latency_ms: float = 0.0
    link_drops: tuple[tuple[float, float], ...] = ()  # (start s of vehicle time, duration s)
    uplink_drop_on_upload_s: float = 0.0  # uplink silent this long from the first mission upload in flight
    # PX4: seconds after an upload or a home change before the navigator has checked the mission
    # (meanwhile NO_MISSION, and Mission refused): PX4 waits for a valid home and a loaded geofence.
    mission_check_s: float = 0.0
    battery_model: str = "physics"  # or "px4-sitl": PX4 SITL's linear simulator (SIM_BAT_DRAIN)
    params: tuple[tuple[str, float], ...] = ()  # parameter values at boot (--param NAME=VALUE)
    battery_sag: float = 0.0  # fraction the reported charge reads low at take-off, recovering over 10 s
    # The camera's field of view, degrees (across the track, along it): a nadir camera on a gimbal
    # that holds it level, as survey drones carry. Default: a 1" sensor (13.2 x 8.8 mm) behind an
    # 8.8 mm lens, the usual mapping camera.
    camera_fov_deg: tuple[float, float] = (73.7, 53.1)
    physics_hz: float = 50.0
    trace_hz: float = 5.0
    world: tuple[Obstacle, ...] = field(default_factory=tuple)
    world_file: str | None = None


def parse_home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"--home wants LAT,LON,ALT, got {text!r}")
    lat, lon, alt = (float(p) for p in parts)
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ValueError(f"--home latitude/longitude out of range: {text!r}")
    return lat, lon, alt


def parse_wind(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"--wind wants SPEED_M_S,FROM_DEG, got {text!r}")
    speed, direction = float(parts[0]), float(parts[1])
    if speed < 0 or speed > 30:
        raise ValueError(f"--wind speed must be within 0..30 m/s, got {speed}")
    return speed, direction % 360.0


def parse_fov(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise ValueError(f"--camera-fov wants ACROSS_DEG,ALONG_DEG, got {text!r}")
    across, along = float(parts[0]), float(parts[1])
    if not (0 < across < 170 and 0 < along < 170):
        raise ValueError(f"--camera-fov angles must be within (0, 170) degrees, got {text!r}")
    return across, along


def parse_link_drop(text: str) -> tuple[float, float]:
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"--link-drop wants AT:SECONDS, got {text!r}")
    at, seconds = float(parts[0]), float(parts[1])
    if at < 0 or seconds <= 0:
        raise ValueError(f"--link-drop needs AT >= 0 and SECONDS > 0, got {text!r}")
    return at, seconds


def parse_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--param wants NAME=VALUE, got {text!r}")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise ValueError(f"--param {name}: {value!r} is not a number") from None
