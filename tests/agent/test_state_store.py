"""The state store's writes survive a power cut: the file is synced, and so is the directory that
holds the rename (issue 20, item 9)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from umca.agent.state_store import StateStore


def test_the_rename_is_synced_with_its_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append("directory" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    store = StateStore(tmp_path / "state")
    store.save({"phase": "airborne", "mission": {}, "done": []})
    assert synced == ["file", "directory"]
    assert store.load() is not None and store.load()["phase"] == "airborne"
    assert [p.name for p in (tmp_path / "state").iterdir()] == ["agent-state.json"]  # no temporary left
