"""An episode's .rrd rebuilt from its .mcap alone: the .mcap holds everything the loop handed to
the recorders, so a run made with `--no-rrd` (as sweeps are) can still be scrubbed in the viewer.

The .mcap's StepRecords are replayed into the same `RerunRecorder` the loop uses. Truth,
observations and prediction errors come back rounded to 0.1 mm (the .mcap's DECIMALS), the belief
and decisions at full precision; interactions are recomputed from the truth, as the writer does.
"""

from __future__ import annotations

import json
from pathlib import Path

from intersect.network import cache_dir
from recordings.format.codec import decode_episode
from recordings.format.history import read_history
from recordings.format.mcap_reader import RecordingError
from recordings.rerun.recorder import RerunRecorder


def rebuilt_rrd(mcap: str | Path) -> Path:
    """The .rrd of `mcap`, rebuilt once into the user's cache (keyed by the file's name, size and
    modification time), for episodes recorded without one."""
    stat = Path(mcap).stat()
    folder = cache_dir() / "rrd"
    target = folder / f"{Path(mcap).stem}-{stat.st_size}-{stat.st_mtime_ns}.rrd"
    if not target.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        rebuild_rrd(mcap, target)
    return target


def rebuild_rrd(mcap: str | Path, rrd: str | Path) -> Path:
    """Write `rrd` (crash-safe, as the loop's writer does) from the episode recorded in `mcap`."""
    history = read_history(mcap)
    try:
        header = history.header
        records = history.steps()
        result = decode_episode(history.recording.summary, records[-1].events if records else ())
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as err:
        raise RecordingError(f"{mcap}: cannot rebuild its .rrd: the recording lacks {err}") from None
    writer = RerunRecorder(Path(rrd), ended_at=history.ended_at)
    writer.begin(header)
    try:
        for record in records:
            writer.on_step(record)
    except BaseException:
        writer.abort()
        raise
    writer.end(result)
    return Path(rrd)
