"""Persistence of the agent's mission state, so a restart (systemd, a crash) loses nothing.

One JSON document in the state directory, replaced atomically (write, fsync, rename, fsync of the
directory) on every
change that matters: the mission as it now stands (events applied), the stops already done, the
targets dropped, and the phase. A torn or foreign file is reported and ignored, never trusted.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import threading
from pathlib import Path
from typing import Any

STATE_VERSION = 1
PHASES = ("idle", "planned", "airborne", "finished")

log = logging.getLogger("umca.state")


class StateStore:
    def __init__(self, directory: Path) -> None:
        self.path = Path(directory) / "agent-state.json"
        # Writes are serialized: the persist task saves in a worker thread, and the last save at
        # shutdown runs on the loop; without the lock an older state still being written in the
        # thread could be renamed over the newer one.
        self._writing = threading.Lock()

    def load(self) -> dict[str, Any] | None:
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.error("state: %s is unreadable (%s); starting without it", self.path, exc)
            return None
        if not isinstance(data, dict) or data.get("v") != STATE_VERSION or data.get("phase") not in PHASES:
            log.error("state: %s is not an agent state of version %d; ignored", self.path, STATE_VERSION)
            return None
        return data

    def save(self, state: dict[str, Any]) -> None:
        with self._writing:
            self._write(state)

    def _write(self, state: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        body = json.dumps({"v": STATE_VERSION, **state}, indent=1).encode()
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".agent-state.")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(body)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        _fsync_directory(self.path.parent)


def _fsync_directory(directory: Path) -> None:
    """The rename itself reaches the disk: without this a power cut may keep the old name
    (the new state written, and lost). POSIX file systems need the directory synced."""
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return  # a platform with no directory descriptors: the rename is as durable as it gets
    try:
        os.fsync(fd)
    except OSError as exc:
        log.warning("state: could not sync %s (%s)", directory, exc)
    finally:
        os.close(fd)
