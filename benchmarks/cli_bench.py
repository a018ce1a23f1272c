"""Command-line start-up benchmark (issue 21, item 1). A script, not a test: `make bench-cli`.

What a user feels of `umca plan MISSION`: one cold process, interpreter start to exit, over seeded
missions of the paper's sizes (8 basic, 8 complex, 8 dynamic), pictures on and with `--no-images`,
interleaved with `python -c pass` in the same run (the floor this machine gives any Python command).
Each figure is the median over the missions of each mission's median of --repeats runs; the spread
is the interquartile range over the missions. Prints the load average at start and end: on a shared
machine the figures move with it.

Options: --repeats N (cold runs per mission and variant, default 3), --missions N (per kind,
default 8), --json PATH.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from umca.modules.mission_schema import mission_to_dict
from umca.modules.scenarios import KINDS, random_mission

KIND_NAMES = ("basic", "complex", "dynamic")
GOALS_S = {"umca plan": 0.40, "umca plan --no-images": 0.25}


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# As installed: pip compiles a wheel's modules, and Python caches what it compiles. A shell that sets
# PYTHONDONTWRITEBYTECODE (this machine's does) would make every run compile ~30 modules (~60 ms).
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def cold_run(argv: list[str], cwd: Path) -> float:
    """Wall seconds of one process, start to exit; it must succeed."""
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False, env=ENV)
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"cli_bench: {' '.join(argv)} failed ({done.returncode}): {done.stderr.decode()[-300:]}")
    return elapsed


def missions(folder: Path, per_kind: int) -> list[Path]:
    paths = []
    for kind in KIND_NAMES:
        for seed in range(per_kind):
            path = folder / f"{kind}-{seed}.yaml"
            path.write_text(yaml.safe_dump(mission_to_dict(random_mission(KINDS[kind], seed))))
            paths.append(path)
    return paths


def quartiles(values: list[float]) -> tuple[float, float, float]:
    q = statistics.quantiles(values, n=4, method="inclusive") if len(values) > 1 else [values[0]] * 3
    return q[0], statistics.median(values), q[2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--missions", type=int, default=8, help="missions per kind (default 8: 24 in all)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    umca = [sys.executable, "-m", "umca.agent.cli", "plan"]
    print(f"cli_bench: {sys.executable} ({os.cpu_count()} CPUs), load average at start: {load()}")
    with tempfile.TemporaryDirectory(prefix="umca-cli-bench-") as tmp:
        root = Path(tmp)
        run_dir = root / "run"  # not the checkout: as a user runs it
        run_dir.mkdir()
        files = missions(root, args.missions)
        variants = {"python -c pass": lambda m: [sys.executable, "-c", "pass"],
                    "umca plan": lambda m: [*umca, str(m), "--out", str(root / "out"), "--quiet"],
                    "umca plan --no-images": lambda m: [*umca, str(m), "--out", str(root / "out-n"), "--quiet",
                                                        "--no-images"]}
        per_mission: dict[str, list[float]] = {v: [] for v in variants}
        for build in variants.values():  # once, untimed: the bytecode caches written
            cold_run(build(files[0]), run_dir)
        for mission in files:
            runs: dict[str, list[float]] = {v: [] for v in variants}
            for _ in range(args.repeats):
                for name, build in variants.items():  # interleaved: load drifts hit all alike
                    runs[name].append(cold_run(build(mission), run_dir))
            for name in variants:
                per_mission[name].append(statistics.median(runs[name]))
    print(f"{len(files)} missions x {args.repeats} cold runs each; median over the missions (IQR):")
    results = {}
    for name, values in per_mission.items():
        q1, med, q3 = quartiles(values)
        goal = GOALS_S.get(name)
        verdict = "" if goal is None else f"   goal <= {goal:.2f} s: {'met' if med <= goal else 'MISSED'}"
        print(f"  {name:24s} {med:6.3f} s  ({q1:.3f}-{q3:.3f}){verdict}")
        results[name] = {"median_s": med, "q1_s": q1, "q3_s": q3, "goal_s": goal}
    print(f"load average at end: {load()}")
    if args.json:
        args.json.write_text(json.dumps({"load_end": load(), "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
