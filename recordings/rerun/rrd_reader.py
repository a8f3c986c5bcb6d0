"""Read an episode's .rrd back (entity columns as polars frames, recording properties), with clear
errors on damaged files. Needs rerun-sdk[catalog]."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from recordings.format.mcap_reader import RecordingError


@dataclass
class RrdRecording:
    path: Path
    store: Any  # rerun.chunk.ChunkStore

    def entity(self, contents: str, index: str | None = "step") -> pl.DataFrame:
        """The columns of the entities matching `contents` (e.g. "/world/cars", "/plots/**"),
        one row per `index` value (None: static data)."""
        table = self.store.reader(index=index, contents=contents).to_arrow_table()
        return pl.from_arrow(table)  # type: ignore[return-value]

    def properties(self) -> dict[str, dict[str, Any]]:
        """Recording properties: {"episode": {...}, "config": {...}, "seeds": {...}, ...}."""
        frame = self.entity("/__properties/**", index=None)
        out: dict[str, dict[str, Any]] = {}
        for column in frame.columns:
            if not column.startswith("property:"):
                continue
            _, group, name = column.split(":", 2)
            name = name.removeprefix(f"{group}.")
            value = frame[column][0]
            out.setdefault(group, {})[name] = value[0] if isinstance(value, pl.Series) and len(value) == 1 else value
        return out

    @property
    def config(self) -> dict[str, Any]:
        return json.loads(self.properties()["config"]["json"])


def read_rrd(path: str | Path) -> RrdRecording:
    """Load one .rrd into memory; a missing, truncated or foreign file raises RecordingError."""
    import rerun as rr

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    # rerun's decoder panics on some damaged files (a bit flipped in a chunk's arrow schema), and
    # a panic aborts this whole process rather than raising: the file is decoded once in a child
    # process first (`rerun rrd verify`), which dies in its place.
    verify_rrd(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            store = rr.chunk.RrdReader(path).stream().collect()
    except Exception as err:  # noqa: BLE001 - rerun raises plain exceptions of several kinds
        raise RecordingError(f"{path}: not a readable Rerun recording ({type(err).__name__}: {err})") from None
    if any("no footer" in str(w.message) for w in caught):
        # Every .rrd the writer finishes has a footer; without one rerun still reads whatever
        # whole chunks survive, so a file cut at a chunk boundary would pass for a shorter episode.
        raise RecordingError(f"{path}: truncated Rerun recording (it has no footer): re-record the episode, "
                             "or rebuild it from its .mcap")
    return RrdRecording(path, store)


def verify_rrd(path: str | Path) -> None:
    """Run `rerun rrd verify` on the file; RecordingError naming it when it fails."""
    import subprocess

    from recordings.rerun.binary import viewer_binary

    out = subprocess.run([str(viewer_binary()), "rrd", "verify", str(path)], capture_output=True, text=True,
                         check=False, env=_quiet_env())
    if out.returncode != 0:
        reason = verify_reason(out.stderr or out.stdout)
        raise RecordingError(f"{path}: damaged Rerun recording (rerun rrd verify: {reason}): re-record the "
                             "episode, or rebuild it from its .mcap")


def damage(path: str | Path) -> str | None:
    """What is wrong with an .rrd at a glance (no decoding: an empty, cut or foreign file lacks the
    footer every finished recording ends with), or None when it looks whole."""
    from recordings.rerun.private_api import rrd_is_whole

    path = Path(path)
    try:
        whole = rrd_is_whole(path)
    except OSError as err:
        return f"unreadable ({err.strerror or err})"
    return None if whole else "not a whole Rerun recording (empty, cut short, or not an .rrd)"


def verify_reason(text: str) -> str:
    """The one line of `rerun rrd verify`'s output that says what is wrong (a panic's message, or
    the last line)."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    panic = next((line for line in lines if "panicked at" in line), None)
    return (panic or (lines[-1] if lines else "no output"))[:300]


def _quiet_env() -> dict[str, str]:
    import os

    env = dict(os.environ)
    env.setdefault("XDG_CONFIG_HOME", "/tmp/intersect-viewer-config")
    return env
