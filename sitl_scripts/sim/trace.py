"""The ground-truth trace: one JSON object per line, ``t`` (simulated seconds) and ``ev``.

What was really flown, independent of anything the vehicle reports over MAVLink (GPS noise
is never in the trace). docs/simulator.md lists every event and its fields.
"""

from __future__ import annotations

import json
from typing import IO, Any


class Trace:
    def __init__(self, path: str | None) -> None:
        self._file: IO[str] | None = open(path, "w", buffering=1 << 16) if path else None  # noqa: SIM115

    def record(self, t: float, ev: str, **fields: Any) -> None:
        if self._file is None:
            return
        fields = {"t": round(t, 3), "ev": ev, **fields}
        self._file.write(json.dumps(fields, separators=(",", ":")) + "\n")

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None


def read_trace(path: str) -> list[dict[str, Any]]:
    """All events of a trace file (for tests and experiment scripts)."""
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]
