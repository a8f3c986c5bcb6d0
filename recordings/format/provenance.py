"""Where a recording came from, written into both formats (.mcap metadata, .rrd properties): the
source's git commit and the ego's path as JSON."""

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
