"""Every call into Rerun's private or undocumented API, pinned to the release it was written for.

Written for rerun-sdk 0.41.0 (`WRITTEN_FOR`); importing this module with any other release fails
with one line naming both. To upgrade rerun: read each workaround below against the new release
(what it works around may be fixed, or the private call renamed), remove or adapt it, rerun
tests/test_golden.py and `intersect bench recording`, then change WRITTEN_FOR.

No other module of the project calls Rerun's private API: tests/test_rerun_private_api.py scans
the sources for it.
"""

from __future__ import annotations

import functools
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

WRITTEN_FOR = "0.41.0"


class RerunVersionError(ImportError):
    """The installed rerun-sdk is not the release these workarounds were written for."""


if rr.__version__ != WRITTEN_FOR:
    raise RerunVersionError(f"recordings/rerun/private_api.py was written for rerun-sdk {WRITTEN_FOR}, found "
                            f"{rr.__version__}: check its workarounds against the new release, or install "
                            f"rerun-sdk=={WRITTEN_FOR}")

import rerun_bindings  # noqa: E402 - after the version check: other releases may lack these names
from rerun import bindings  # noqa: E402
from rerun._send_columns import build_column_args  # noqa: E402
from rerun.recording_stream import RecordingStream  # noqa: E402

# -- is a saved file whole? ---------------------------------------------------------------------------
# Why: the file sink only logs a failed write (a full disk: "No space left on device" in a log line)
# and leaves the file cut short, so the caller cannot tell. A file the sink finished ends with a
# 32-byte trailer: the footer's offset and length (u64), a CRC (u32), b"RRF2FOOT", a version (u32);
# the footer ends where the trailer begins. Remove when the sink reports write errors to its caller.
RRD_TRAILER = struct.Struct("<QQI8sI")


def rrd_is_whole(path: Path) -> bool:
    """Whether the .rrd at `path` ends with the footer the file sink writes last."""
    with open(path, "rb") as f:
        size = f.seek(0, os.SEEK_END)
        if size < RRD_TRAILER.size:
            return False
        f.seek(size - RRD_TRAILER.size)
        offset, length, _crc, magic, _version = RRD_TRAILER.unpack(f.read(RRD_TRAILER.size))
    return magic == b"RRF2FOOT" and offset + length + RRD_TRAILER.size == size


# -- saving with a default blueprint -----------------------------------------------------------------
# Why: the public `rec.save(path, default_blueprint=...)` builds the blueprint in a stream of its
# own that nothing ever closes (8 threads and ~2 MiB left behind per episode in 0.41: +478 MiB
# over 160 episodes), and building it from the `rrb` objects costs ~15 ms per episode. So the
# blueprint's chunks are built once per process (`blueprint_chunks`) and each save sends them into
# a fresh blueprint stream that is closed as soon as the file sink holds them.
# Remove when `rec.save(path, default_blueprint=...)` leaves no threads behind and costs little
# (scripts/bench_recording.py: flat RSS and threads; `intersect bench recording`): call it instead.


def _blueprint_stream(application_id: str) -> RecordingStream:
    """A blueprint stream we own (and so can close): the public API only builds one inside `save`."""
    return RecordingStream._from_native(bindings.new_blueprint(
        application_id=application_id, make_default=False, make_thread_default=False, default_enabled=True))


def save_with_blueprint(rec: rr.RecordingStream, path: Path, blueprint: list[Any], application_id: str) -> None:
    """`rec.save(path, default_blueprint=...)`, with the blueprint given as its chunks
    (`blueprint_chunks`): the file sink takes the blueprint from a memory storage that
    `bindings.save` drains, and the stream that filled it is closed at once."""
    stream = _blueprint_stream(application_id)
    try:
        stream.send_chunks(blueprint)
        memory = stream.memory_recording()
        bindings.save(path=str(path), default_blueprint=memory.storage, recording=rec.to_native(),
                      write_footer=True)
        del memory
    finally:
        stream.disconnect()
        del stream


def blueprint_chunks(blueprint: Any, application_id: str) -> list[Any]:
    """A blueprint (`rrb.Blueprint`) as rerun chunks, through a temporary file. `_log_to_stream` is
    what `save` itself calls to log a blueprint; the public API has no way to get its chunks."""
    import tempfile

    stream = _blueprint_stream(application_id)
    with tempfile.TemporaryDirectory(prefix="intersect-blueprint-") as tmp:
        try:
            stream.set_time("blueprint", sequence=0)
            blueprint.to_blueprint()._log_to_stream(stream)
            bindings.save_blueprint(str(Path(tmp) / "blueprint.rrd"), stream.to_native())
        finally:
            stream.disconnect()
            del stream
        reader = rr.chunk.RrdReader(Path(tmp) / "blueprint.rrd")
        (entry,) = reader.blueprints()
        return list(reader.stream(store=entry).to_chunks())


# -- the leak of finished recordings ------------------------------------------------------------------
# Why: every RecordingStream leaves two threads and ~2.6 MiB behind in 0.41, even after flush and
# disconnect (+478 MiB and 325 threads after 160 episodes in one worker). Only `rr.init` calls the
# cleanup, and it also replaces the global recording. Remove when scripts/bench_recording.py shows
# flat RSS and threads without it.


def cleanup_recordings() -> None:
    """Free the threads and memory that finished RecordingStreams leave behind."""
    rerun_bindings.flush_and_cleanup_orphaned_recordings()


# -- scalars straight to the native sender ------------------------------------------------------------
# Why: `rec.send_columns(entity, indexes=..., columns=rr.Scalars.columns(scalars=...))` spends ~0.1 ms
# of Python per call, converting the same timelines and component again for every plotted series
# (an episode has one per track and per planner statistic). This sends the very same arrow arrays
# (tests/test_recordings.py reads them back as the Scalars component), with the timelines converted once per
# distinct (steps, times) and the component's descriptor and type asked of rerun once.
# Remove when `send_columns` costs about as little: call it once per series.


def native_timelines(indexes: list[rr.TimeColumn]) -> Any:
    """The timelines `send_columns` would send for these index columns, converted once."""
    return build_column_args(indexes, [])[0]


@functools.cache
def _scalars_component() -> tuple[Any, Any]:
    """The component descriptor and arrow list type `rr.Scalars.columns` sends (asked of rerun once)."""
    ((descriptor, array),) = build_column_args([], rr.Scalars.columns(scalars=np.zeros(1)))[1].items()
    return descriptor, array.type


def send_scalars(rec: rr.RecordingStream, entity: str, timelines: Any, table: np.ndarray) -> None:
    """One chunk of (rows, columns) float64 scalars at `timelines` (from `native_timelines`): what
    `send_columns` with `rr.Scalars.columns(scalars=table)` sends, one list<double> row per step."""
    descriptor, list_type = _scalars_component()
    width = table.shape[1]
    values = pa.array(table.ravel(), pa.float64())
    offsets = pa.array(np.arange(0, len(values) + 1, width, dtype=np.int32))
    bindings.send_arrow_chunk(entity, timelines=timelines,
                              components={descriptor: pa.ListArray.from_arrays(offsets, values, type=list_type)},
                              recording=rec.to_native())


# -- the viewer binary -------------------------------------------------------------------------------
# Why: the `rerun` console script is a Python shim that starts the real viewer as its child, so
# ending the shim's PID leaves the viewer running. The binary's place inside the wheel's
# `rerun_cli` package is undocumented. Remove when the console script is the viewer itself (or
# forwards signals): then `shutil.which("rerun")`.


def viewer_binary_path() -> Path:
    """Where rerun-sdk's wheel keeps the real viewer executable (it may be missing)."""
    import rerun_cli

    return Path(rerun_cli.__file__).parent / "rerun"
