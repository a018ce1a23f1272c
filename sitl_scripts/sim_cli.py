"""``umca sim``: run the built-in simulated vehicle, or launch PX4/ArduPilot SITL.

Prints one ``READY ...`` line on stdout once its sockets are open (the harness waits for it),
runs until SIGINT/SIGTERM, then flushes the trace and exits 0. Bad arguments: one line on
stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys


def _one_line_error(parser: argparse.ArgumentParser):
    def error(message: str):
        print(f"{parser.prog}: {message}", file=sys.stderr)
        sys.exit(2)

    return error


def configure(parser: argparse.ArgumentParser) -> None:
    parser.error = _one_line_error(parser)  # type: ignore[method-assign]
    parser.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4",
                        help="which autopilot to behave like (default px4)")
    parser.add_argument("--speedup", type=float, default=1.0, metavar="FACTOR",
                        help="simulated seconds per wall second (default 1)")
    parser.add_argument("--api-port", type=int, default=14540, metavar="PORT",
                        help="UDP port the API link sends to (MAVSDK udpin://0.0.0.0:PORT)")
    parser.add_argument("--gcs-port", type=int, default=14550, metavar="PORT",
                        help="UDP port the ground-station link sends to (default 14550)")
    parser.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                        help="home position, degrees and metres AMSL (default PX4's Zurich)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="random seed")
    parser.add_argument("--trace", default=None, metavar="PATH",
                        help="write the ground-truth trace (JSON lines) here")
    parser.add_argument("--trace-hz", type=float, default=5.0, metavar="HZ",
                        help="track samples per simulated second in the trace (default 5)")
    parser.add_argument("--wind", default=None, metavar="SPEED_M_S,FROM_DEG",
                        help="steady wind; gusts add 30%% of it (see --gusts)")
    parser.add_argument("--gusts", type=float, default=None, metavar="SIGMA_M_S",
                        help="gust strength, 1-sigma m/s (default 30%% of the wind speed)")
    parser.add_argument("--gps-noise", type=float, default=0.0, metavar="SIGMA_M",
                        help="1-sigma GPS error on reported positions (truth stays exact)")
    parser.add_argument("--battery-wh", type=float, default=80.0, metavar="WH",
                        help="battery energy (default 80 Wh, about 25 min hover)")
    parser.add_argument("--ekf-delay", type=float, default=None, metavar="SECONDS",
                        help="simulated seconds until the estimate has its origin and arming "
                             "is allowed (default px4 1 s, ardupilot 3 s; a real ArduCopter SITL "
                             "took ~20 s)")
    parser.add_argument("--position-lag-s", type=float, default=None, metavar="SECONDS",
                        help="ardupilot: simulated seconds from the estimate's origin to a position "
                             "the GPS modes (GUIDED, AUTO, LOITER, RTL) accept; meanwhile arming in "
                             "STABILIZE works and GUIDED is refused (default 2 s; a real ArduCopter "
                             "SITL took ~20 s)")
    parser.add_argument("--takeoff-refusal-s", type=float, default=None, metavar="SECONDS",
                        help="a fault to inject: take-off commands refused (FAILED) for about this long "
                             "after every arming, seeded +-25%% (default 0: neither autopilot does "
                             "this; ArduCopter refuses a take-off by its mode and estimate)")
    parser.add_argument("--arm-refusals", type=int, default=None, metavar="N",
                        help="arm commands refused once the position estimate is first reported "
                             "(default ardupilot 1 as measured, px4 0)")
    parser.add_argument("--loss", type=float, default=0.0, metavar="PCT",
                        help="API link: drop each packet with this probability, per direction, "
                             "seeded (default 0)")
    parser.add_argument("--latency", type=float, default=0.0, metavar="MS",
                        help="API link: delay each packet by this many wall-clock ms (default 0)")
    parser.add_argument("--link-drop", action="append", default=[], metavar="AT:SECONDS",
                        help="API link silent both ways for SECONDS from AT s of vehicle time; "
                             "may be repeated")
    parser.add_argument("--uplink-drop-on-upload", type=float, default=0.0, metavar="SECONDS",
                        help="API link: the uplink alone silent for SECONDS of vehicle time from the "
                             "first mission upload begun in flight (its items are lost; telemetry "
                             "still comes down); default 0, off")
    parser.add_argument("--px4-mission-check", type=float, default=0.0, metavar="SECONDS",
                        help="px4: simulated seconds after each mission upload and home change (PX4 sets "
                             "home on arming) before the navigator has checked the mission; meanwhile "
                             "MISSION_CURRENT says NO_MISSION and a switch to Mission is acknowledged but "
                             "not made, as measured on PX4 SITL (default 0)")
    parser.add_argument("--battery", choices=("physics", "px4-sitl"), default="physics",
                        help="battery model: 'physics' (energy from power, --battery-wh) or 'px4-sitl', "
                             "PX4 SITL's own simulator (100%% per SIM_BAT_DRAIN s armed, floor "
                             "SIM_BAT_MIN_PCT; defaults 60 s and 50%%, as PX4's)")
    parser.add_argument("--battery-sag", type=float, default=0.0, metavar="PCT",
                        help="the reported charge reads this many percent low at take-off and recovers over "
                             "10 s, as a pack's voltage sags under the take-off load (default 0)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a parameter's value at boot, as PX4 SITL's PX4_PARAM_<NAME> or an ArduPilot "
                             "--defaults file sets it (e.g. SIM_BAT_DRAIN=1500); may be repeated")
    parser.add_argument("--control-stdin", action="store_true",
                        help="read control lines on stdin: 'NEW_FLIGHT SEED TRACE' ends this flight's "
                             "trace and starts a fresh vehicle (new seed, new trace, same ports), then "
                             "prints READY again; end of input stops the simulator (for experiments "
                             "that fly many flights through one simulator)")
    parser.add_argument("--camera-fov", default=None, metavar="ACROSS_DEG,ALONG_DEG",
                        help="the nadir camera's field of view; each photo's ground footprint goes to the "
                             "trace (default 73.7,53.1: a 1\" 13.2 x 8.8 mm sensor, 8.8 mm lens)")
    parser.add_argument("--world", default=None, metavar="FILE",
                        help="obstacles file (YAML/JSON, polygons in local metres about home)")
    parser.add_argument("--external", choices=("px4", "ardupilot"), default=None,
                        help="launch the real PX4 or ArduPilot SITL instead (see docs/simulator.md)")
    parser.add_argument("--instance", type=int, default=0, metavar="N",
                        help="with --external ardupilot: its -I N (TCP/RC-in ports + 10*N; default 0)")
    parser.add_argument("--workdir", default=None, metavar="DIR",
                        help="with --external: run the SITL here and keep it (eeprom, logs); "
                             "default a temporary directory, removed at exit")


def _config(args: argparse.Namespace):
    from .sim.config import DEFAULT_HOME, SimConfig, parse_fov, parse_home, parse_link_drop, parse_param, parse_wind
    from .sim.flavour import make_flavour
    from .sim.world import load_world

    home = parse_home(args.home) if args.home else DEFAULT_HOME
    wind = parse_wind(args.wind) if args.wind else (0.0, 0.0)
    if args.speedup <= 0 or args.speedup > 1000:
        raise ValueError(f"--speedup must be within (0, 1000], got {args.speedup}")
    for name in ("api_port", "gcs_port"):
        port = getattr(args, name)
        if not 1 <= port <= 65535:
            raise ValueError(f"--{name.replace('_', '-')} must be a UDP port, got {port}")
    if args.gps_noise < 0 or args.gps_noise > 100:
        raise ValueError(f"--gps-noise must be within 0..100 m, got {args.gps_noise}")
    if args.battery_wh <= 0:
        raise ValueError(f"--battery-wh must be positive, got {args.battery_wh}")
    if args.ekf_delay is not None and args.ekf_delay < 0:
        raise ValueError(f"--ekf-delay must be >= 0, got {args.ekf_delay}")
    if args.trace_hz <= 0:
        raise ValueError(f"--trace-hz must be positive, got {args.trace_hz}")
    if args.position_lag_s is not None and args.position_lag_s < 0:
        raise ValueError(f"--position-lag-s must be >= 0, got {args.position_lag_s}")
    if args.takeoff_refusal_s is not None and args.takeoff_refusal_s < 0:
        raise ValueError(f"--takeoff-refusal-s must be >= 0, got {args.takeoff_refusal_s}")
    if args.arm_refusals is not None and args.arm_refusals < 0:
        raise ValueError(f"--arm-refusals must be >= 0, got {args.arm_refusals}")
    if not 0 <= args.loss <= 100:
        raise ValueError(f"--loss must be within 0..100 %, got {args.loss}")
    if args.latency < 0:
        raise ValueError(f"--latency must be >= 0 ms, got {args.latency}")
    drops = tuple(parse_link_drop(d) for d in args.link_drop)
    if not 0 <= args.uplink_drop_on_upload <= 3600:
        raise ValueError(f"--uplink-drop-on-upload must be within 0..3600 s, got {args.uplink_drop_on_upload}")
    if not 0 <= args.battery_sag <= 50:
        raise ValueError(f"--battery-sag must be within 0..50 %, got {args.battery_sag}")
    params = tuple(parse_param(p) for p in args.param)
    known = make_flavour(args.flavour).params
    for name, _ in params:
        if name not in known:
            raise ValueError(f"--param {name}: no such {args.flavour} parameter in the simulator "
                             f"(it has {', '.join(sorted(known))})")
    if not 0 <= args.px4_mission_check <= 600:
        raise ValueError(f"--px4-mission-check must be within 0..600 s, got {args.px4_mission_check}")
    world = load_world(args.world) if args.world else ()
    return SimConfig(flavour=args.flavour, speedup=args.speedup, home=home, seed=args.seed,
                     wind_speed=wind[0], wind_from_deg=wind[1], gust_sigma=args.gusts,
                     gps_noise_m=args.gps_noise, battery_wh=args.battery_wh,
                     ekf_delay_s=args.ekf_delay, trace_hz=args.trace_hz, world=world,
                     world_file=args.world, takeoff_refusal_s=args.takeoff_refusal_s,
                     position_lag_s=args.position_lag_s,
                     arm_refusals=args.arm_refusals, loss_pct=args.loss,
                     latency_ms=args.latency, link_drops=drops,
                     uplink_drop_on_upload_s=args.uplink_drop_on_upload,
                     mission_check_s=args.px4_mission_check, battery_model=args.battery, params=params,
                     battery_sag=args.battery_sag / 100.0,
                     camera_fov_deg=parse_fov(args.camera_fov) if args.camera_fov else SimConfig.camera_fov_deg)


def run(args: argparse.Namespace) -> int:
    if args.external:
        from .external import launch

        return launch(args)
    import importlib.util
    if importlib.util.find_spec("pymavlink") is None:
        print("umca sim: the simulated vehicle needs the sim extra: pip install 'umca[sim]' (missing: pymavlink)",
              file=sys.stderr)
        return 2
    try:
        config = _config(args)
    except ValueError as exc:  # WorldError is a ValueError
        print(f"umca sim: {exc}", file=sys.stderr)
        return 2
    if args.trace:
        try:
            open(args.trace, "a").close()
        except OSError as exc:
            print(f"umca sim: cannot write trace {args.trace}: {exc.strerror}", file=sys.stderr)
            return 2

    import asyncio
    import signal

    from .sim.server import SimServer

    async def main() -> None:
        server = SimServer(config, args.api_port, args.gcs_port, args.trace)
        stop, ready = asyncio.Event(), asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        task = asyncio.create_task(server.run(stop, ready))
        await ready.wait()

        def say_ready() -> None:
            print(f"READY flavour={server.cfg.flavour} api=udp://127.0.0.1:{args.api_port} "
                  f"gcs=udp://127.0.0.1:{args.gcs_port} connect=udpin://0.0.0.0:{args.api_port} "
                  f"speedup={server.cfg.speedup:g} seed={server.cfg.seed}", flush=True)

        say_ready()
        if args.control_stdin:
            control = asyncio.create_task(_control(server, stop, say_ready))
            await task
            control.cancel()
        else:
            await task

    asyncio.run(main())
    return 0


async def _control(server, stop, say_ready) -> None:
    """``NEW_FLIGHT SEED TRACE`` lines on stdin (TRACE ``-`` for none); end of input stops."""
    import asyncio

    reader = asyncio.StreamReader()
    loop = asyncio.get_running_loop()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while line := await reader.readline():
        words = line.decode().split(maxsplit=2)
        if len(words) == 3 and words[0] == "NEW_FLIGHT":
            try:
                seed = int(words[1])
            except ValueError:
                print(f"ERROR bad seed {words[1]!r}", flush=True)
                continue
            trace = words[2].strip()
            server.new_flight(seed, None if trace == "-" else trace)
            say_ready()
        elif words:
            print(f"ERROR unknown control line {line.decode().strip()!r}", flush=True)
    stop.set()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="umca sim", description=__doc__.splitlines()[0])
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
