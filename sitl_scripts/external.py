"""``umca sim --external px4|ardupilot``: launch a real SITL with the built-in sim's links.

Both are wired so the agent connects exactly as to the built-in vehicle
(``udpin://0.0.0.0:API_PORT``) and a ground station listens on GCS_PORT.

- PX4: ``$PX4_AUTOPILOT_DIR/build/px4_sitl_default/bin/px4`` (build it once with
  ``make px4_sitl``), run with the SIH quadrotor (no Gazebo needed). PX4 itself sends to
  14540 (offboard/API link) and 14550 (GCS link); other ports need PX4's own ``mavlink start``
  configuration, so with PX4 ``--api-port``/``--gcs-port`` must stay at their defaults.
  ``--home`` and ``--speedup`` go through ``PX4_HOME_LAT/LON/ALT`` and ``PX4_SIM_SPEED_FACTOR``,
  ``--param NAME=VALUE`` through ``PX4_PARAM_<NAME>``. The battery gets ``SIM_BAT_DRAIN=1500`` (a
  25-minute pack) unless given: PX4's own 60 s leave it at 50 % half a minute after arming.
- ArduPilot: ``$ARDUPILOT_DIR/build/sitl/bin/arducopter`` (``./waf configure --board sitl &&
  ./waf copter``), or ``$ARDUPILOT_BIN``; run with ``--model +``, the copter defaults
  (``Tools/autotest/default_params/copter.parm`` of ``$ARDUPILOT_DIR``, or of the source tree
  ``$ARDUPILOT_BIN`` was built in), a wiped EEPROM, serial0/serial1 as UDP clients to
  API_PORT/GCS_PORT and serial2 closed. ``--instance N`` is its ``-I N`` (its TCP and RC-input
  ports shift by 10*N: use a different N for each SITL on one host); ``--param`` values go in a second
  defaults file. The battery monitor gets ``BATT_CAPACITY=12500`` (mAh: a 25-minute pack at the
  SITL's hover current) unless given: copter.parm's 3300 mAh last ~7 minutes (measured: 14.8 %/min
  in the air), shorter than the paper's basic missions. It runs in ``--workdir``
  (eeprom.bin, logs/, terrain/), by default a temporary directory removed when it exits.

Exit codes: the SITL's own, or 3 when it is not installed (one line on stderr says what).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

NOT_INSTALLED = 3
# PX4 SITL's links are its own startup script's (14540 API, 14550 ground station): other ports
# need PX4's mavlink start lines changed. ArduPilot's follow the caller's.
FIXED_PORTS: dict[str, dict[str, int]] = {"px4": {"api_port": 14540, "gcs_port": 14550}}


def _fail(text: str) -> int:
    print(f"umca sim: {text}", file=sys.stderr)
    return NOT_INSTALLED


def px4_command(args: argparse.Namespace) -> tuple[list[str], dict[str, str], str] | str:
    root = os.environ.get("PX4_AUTOPILOT_DIR")
    if not root:
        return "PX4 SITL not found: set PX4_AUTOPILOT_DIR to a PX4-Autopilot checkout"
    binary = Path(root) / "build" / "px4_sitl_default" / "bin" / "px4"
    if not binary.is_file():
        return f"PX4 SITL not built: {binary} missing (run 'make px4_sitl' in {root})"
    if {"api_port": args.api_port, "gcs_port": args.gcs_port} != FIXED_PORTS["px4"]:
        return "with --external px4 the ports are PX4's own: 14540 (API) and 14550 (GCS)"
    env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim",
               PX4_SIM_MODEL="sihsim_quadx", PX4_SIM_SPEED_FACTOR=f"{args.speedup:g}")
    params = _params(args)
    if "SIM_BAT_DRAIN" not in params:
        # PX4 SITL's battery_simulator empties its pack to SIM_BAT_MIN_PCT (50 %) 30 s after arming
        # (SIM_BAT_DRAIN 60 s for 100 %, measured): no mission lasts. A 25-minute pack instead.
        params["SIM_BAT_DRAIN"] = REALISTIC_BAT_DRAIN_S
        print(f"umca sim: PX4 SITL battery: SIM_BAT_DRAIN={REALISTIC_BAT_DRAIN_S:g} s (a 25-minute pack; PX4's "
              f"own 60 s empties it in half a minute: --param SIM_BAT_DRAIN=60 keeps it)", file=sys.stderr, flush=True)
    env.update({f"PX4_PARAM_{name}": f"{value:g}" for name, value in params.items()})
    if args.home:
        lat, lon, alt = args.home.split(",")
        env.update(PX4_HOME_LAT=lat, PX4_HOME_LON=lon, PX4_HOME_ALT=alt)
    rootfs = _workdir(args, "px4-sitl-")
    etc = Path(root) / "build" / "px4_sitl_default" / "etc"
    return [str(binary), "-d", str(etc)], env, rootfs


COPTER_DEFAULTS = Path("Tools") / "autotest" / "default_params" / "copter.parm"


def ardupilot_defaults(binary: Path, root: str | None) -> Path | None:
    """copter.parm of ``root``, else of the tree ``binary`` was built in (build/sitl/bin/)."""
    trees = [Path(root)] if root else []
    built_in = binary.resolve().parents
    if len(built_in) > 3:
        trees.append(built_in[3])
    for tree in trees:
        if (tree / COPTER_DEFAULTS).is_file():
            return tree / COPTER_DEFAULTS
    return None


def ardupilot_command(args: argparse.Namespace) -> tuple[list[str], dict[str, str], str] | str:
    binary_env = os.environ.get("ARDUPILOT_BIN")
    root = os.environ.get("ARDUPILOT_DIR")
    if binary_env:
        binary = Path(binary_env)
    elif root:
        binary = Path(root) / "build" / "sitl" / "bin" / "arducopter"
    else:
        return "ArduPilot SITL not found: set ARDUPILOT_DIR (or ARDUPILOT_BIN to arducopter)"
    if not binary.is_file():
        return f"ArduPilot SITL not built: {binary} missing (./waf configure --board sitl " \
               f"&& ./waf copter)"
    if not 0 <= args.instance <= 200:
        return f"--instance must be within 0..200, got {args.instance}"
    defaults = ardupilot_defaults(binary, root)
    if defaults is None:
        return f"ArduPilot copter defaults not found ({COPTER_DEFAULTS}): set ARDUPILOT_DIR to " \
               f"the source tree"
    workdir = _workdir(args, "ardupilot-sitl-")
    params = _params(args)
    if "BATT_CAPACITY" not in params:
        params["BATT_CAPACITY"] = REALISTIC_BATT_CAPACITY_MAH
        print(f"umca sim: ArduPilot SITL battery: BATT_CAPACITY={REALISTIC_BATT_CAPACITY_MAH:g} mAh (a 25-minute "
              f"pack; copter.parm's 3300 mAh lasts ~7 minutes: --param BATT_CAPACITY=3300 keeps it)",
              file=sys.stderr, flush=True)
    if params:  # a second defaults file, after copter.parm: ArduPilot reads them in order
        extra = Path(workdir) / "umca-params.parm"
        extra.write_text("".join(f"{name} {value:g}\n" for name, value in params.items()))
        defaults = f"{defaults},{extra}"
    cmd = [str(binary), "--model", "+", "--speedup", f"{args.speedup:g}", f"-I{args.instance}", "-w",
           "--defaults", str(defaults),
           "--serial0", f"udpclient:127.0.0.1:{args.api_port}",
           "--serial1", f"udpclient:127.0.0.1:{args.gcs_port}", "--serial2", "none"]
    if args.home:
        cmd += ["--home", f"{args.home},0"]
    return cmd, dict(os.environ), workdir


REALISTIC_BAT_DRAIN_S = 1500.0
# Measured on ArduCopter SITL (copter.parm, speed-up 5, the paper campaign's basic-0001, 2026-12-22):
# 14.8 %/min of BATT_CAPACITY 3300 mAh in the air, ~490 mAh/min; 25 minutes need ~12 200 mAh.
REALISTIC_BATT_CAPACITY_MAH = 12500.0


def _params(args: argparse.Namespace) -> dict[str, float]:
    """``--param NAME=VALUE`` as the SITL takes them (PX4: PX4_PARAM_<NAME>; ArduPilot: a defaults file)."""
    from .sim.config import parse_param

    return dict(parse_param(p) for p in getattr(args, "param", []) or [])


def _workdir(args: argparse.Namespace, prefix: str) -> str:
    if args.workdir:
        Path(args.workdir).mkdir(parents=True, exist_ok=True)
        return args.workdir
    return tempfile.mkdtemp(prefix=prefix)


LAUNCHERS = {"px4": px4_command, "ardupilot": ardupilot_command}


def launch(args: argparse.Namespace) -> int:
    try:
        made = LAUNCHERS[args.external](args)
    except ValueError as exc:  # a bad --param
        print(f"umca sim: {exc}", file=sys.stderr)
        return 2
    if isinstance(made, str):
        return _fail(made)
    cmd, env, cwd = made
    if shutil.which(cmd[0]) is None and not os.access(cmd[0], os.X_OK):
        return _fail(f"{cmd[0]} is not executable")
    print(f"READY external={args.external} connect=udpin://0.0.0.0:{args.api_port} "
          f"gcs=udpin:0.0.0.0:{args.gcs_port} workdir={cwd} cmd={' '.join(cmd)}", flush=True)
    proc = subprocess.Popen(cmd, env=env, cwd=cwd)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, _f: proc.send_signal(s))
    try:
        return proc.wait()
    finally:
        if not args.workdir:
            shutil.rmtree(cwd, ignore_errors=True)
