"""Where a recording came from, written into both formats (.mcap metadata, .rrd properties): the
source's git commit and the ego's path as JSON; and the checkout a run's manifest names."""

from __future__ import annotations

import functools
import json
import subprocess
from pathlib import Path
from typing import Any

from intersect.geometry import EgoPath


@functools.cache
def git_commit() -> str:
    """The source's commit, asked of git once per process."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent, check=False)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


@functools.cache
def source_checkout() -> dict[str, Any] | None:
    """The git checkout this code runs from, as a run's manifest records it: its commit and whether
    its tracked files differ from it (`dirty`); None when the code is not a checkout's (an installed
    package), or git is missing."""
    here = Path(__file__).resolve()

    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", *args], capture_output=True, text=True, timeout=10, cwd=here.parent,
                              check=False)

    try:
        if git("ls-files", "--error-unmatch", here.name).returncode != 0:  # not this checkout's file
            return None
        head, status = git("rev-parse", "HEAD"), git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.TimeoutExpired):
        return None
    if head.returncode != 0 or status.returncode != 0:
        return None
    return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}


def source_text(source: dict[str, Any] | None) -> str:
    """A manifest's checkout in a table cell: the commit's first 12 digits, `+dirty` when its files
    differed; "-" when the run names none."""
    if not source:
        return "-"
    return f"{str(source.get('commit', ''))[:12]}{' +dirty' if source.get('dirty') else ''}"


def path_json(path: EgoPath) -> str:
    """`json.dumps(path.to_dict())` (~15 KB), built once per path: the episodes of a run share it."""
    key = (path.s.tobytes(), path.x.tobytes(), path.y.tobytes(), path.heading.tobytes(), path.s_entry,
           path.s_exit, path.s_goal)
    text = _PATH_JSON.get(key)
    if text is None:
        if len(_PATH_JSON) >= 8:
            _PATH_JSON.clear()
        text = _PATH_JSON[key] = json.dumps(path.to_dict())
    return text


_PATH_JSON: dict[tuple[Any, ...], str] = {}
