"""The repository's own Python sources under some folders, for the tests that read them: what a build
leaves in a folder (``pip wheel ./ground`` writes ``ground/build/``) is not a source."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOT_SOURCES = frozenset({"build", "dist", "__pycache__"})


def python_sources(folders: Iterable[str], root: Path = ROOT) -> list[Path]:
    return [path for folder in folders for path in sorted((root / folder).rglob("*.py"))
            if not any(part in NOT_SOURCES or part.endswith(".egg-info") for part in path.relative_to(root).parts)]
