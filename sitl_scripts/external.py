"""``umca sim --external px4|ardupilot``: launch a real SITL with the built-in sim's links.

Both are wired so the agent connects exactly as to the built-in vehicle
(``udpin://0.0.0.0:API_PORT``) and a ground station listens on GCS_PORT.

- PX4: ``$PX4_AUTOPILOT_DIR/build/px4_sitl_default/bin/px4`` (build it once with
  ``make px4_sitl``), run with the SIH quadrotor (no Gazebo needed). PX4 itself sends to
  14540 (offboard/API link) and 14550 (GCS link); other ports need PX4's own ``mavlink start``
  configuration, so with PX4 ``--api-port``/``--gcs-port`` must stay at their defaults.
  ``--home`` and ``--speedup`` go through ``PX4_HOME_LAT/LON/ALT`` and ``PX4_SIM_SPEED_FACTOR``.
- ArduPilot: ``$ARDUPILOT_DIR/build/sitl/bin/arducopter`` (``./waf configure --board sitl &&
  ./waf copter``), or ``$ARDUPILOT_BIN``; run with ``--model +``, the copter defaults
  (``Tools/autotest/default_params/copter.parm`` of ``$ARDUPILOT_DIR``, or of the source tree
  ``$ARDUPILOT_BIN`` was built in), a wiped EEPROM, serial0/serial1 as UDP clients to
  API_PORT/GCS_PORT and serial2 closed. ``--instance N`` is its ``-I N`` (its TCP and RC-input
  ports shift by 10*N: use a different N for each SITL on one host). It runs in ``--workdir``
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
    if (args.api_port, args.gcs_port) != (14540, 14550):
        return "with --external px4 the ports are PX4's own: 14540 (API) and 14550 (GCS)"
    env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim",
               PX4_SIM_MODEL="sihsim_quadx", PX4_SIM_SPEED_FACTOR=f"{args.speedup:g}")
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
    cmd = [str(binary), "--model", "+", "--speedup", f"{args.speedup:g}", f"-I{args.instance}", "-w",
           "--defaults", str(defaults),
           "--serial0", f"udpclient:127.0.0.1:{args.api_port}",
           "--serial1", f"udpclient:127.0.0.1:{args.gcs_port}", "--serial2", "none"]
    if args.home:
        cmd += ["--home", f"{args.home},0"]
    return cmd, dict(os.environ), _workdir(args, "ardupilot-sitl-")


def _workdir(args: argparse.Namespace, prefix: str) -> str:
    if args.workdir:
        Path(args.workdir).mkdir(parents=True, exist_ok=True)
        return args.workdir
    return tempfile.mkdtemp(prefix=prefix)


def launch(args: argparse.Namespace) -> int:
    made = px4_command(args) if args.external == "px4" else ardupilot_command(args)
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
