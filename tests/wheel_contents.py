"""``make wheel-check``: what each built wheel carries. The base wheel (``pip install umca``, a
companion computer's) has the agent and nothing of the ground side; umca-ground has the console
with its page and vendored Leaflet. Usage: ``wheel_contents.py UMCA_WHEEL UMCA_GROUND_WHEEL``."""

from __future__ import annotations

import sys
import zipfile

BASE_NEEDS = ("umca/agent/app.py", "umca/modules/mission_control/__init__.py", "umca/config/agent.yaml")
GROUND_NEEDS = ("umca/ground/console/server.py", "umca/ground/console/static/console.js",
                "umca/ground/console/static/leaflet/leaflet.js", "umca/ground/inject_cli.py", "umca/ground/demo_cli.py")


def main(base: str, ground: str) -> int:
    base_names = set(zipfile.ZipFile(base).namelist())
    ground_names = set(zipfile.ZipFile(ground).namelist())
    problems = [f"{base}: lacks {n}" for n in BASE_NEEDS if n not in base_names]
    problems += [f"{base}: carries {n} (the ground side's)" for n in sorted(base_names)
                 if n.startswith("umca/ground/") or "/static/" in n]
    problems += [f"{ground}: lacks {n}" for n in GROUND_NEEDS if n not in ground_names]
    problems += [f"{ground}: carries {n} (the base wheel's)" for n in sorted(ground_names)
                 if n.startswith("umca/") and not n.startswith("umca/ground/")]
    for problem in problems:
        print(f"wheel-check: {problem}", file=sys.stderr)
    if not problems:
        print(f"wheel-check: the base wheel carries {len(base_names)} files, none of the ground side; "
              f"umca-ground {len(ground_names)}, the console's page and Leaflet among them")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
