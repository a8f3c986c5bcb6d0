"""The side row: an episode's analysis row, written beside its .mcap when the episode finishes, so
that a cold analysis reads one small file per episode instead of decoding the recording.

The .mcap stays the source of truth. A side row is a msgpack map {"format", "crc", "row"}: `row` is
the msgpack encoding of a map of plain values (float, int, bool, None, str: msgpack keeps each
exactly, NaN and inf included, and the keys' order), `crc` its CRC-32. The row holds its own key:
the name, size and mtime of the .mcap it was made from and the version of the code that made it.
The reader (analysis.cache) trusts a row only while that key matches the .mcap beside it now;
anything else (a missing, damaged, older or stale file) is rebuilt from the .mcap.

What goes in the row is the business of the layer that reads it: the runner is handed a `RowMaker`
(the topics the row reads and the function that makes it) and writes what it returns.
"""

from __future__ import annotations

import contextlib
import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from recordings.format.mcap_reader import EpisodeRecording

SIDE_FORMAT = 1  # bump when the file's layout changes
SIDE_SUFFIX = ".row.msgpack"

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder()


@dataclass(frozen=True)
class RowMaker:
    """The row written beside each .mcap: `row(mcap_path, recording)`, the recording holding (at
    least) the messages of `topics`. Top-level functions only: it travels to worker processes."""

    topics: tuple[str, ...]
    row: Callable[[Path, EpisodeRecording], dict[str, Any]]


def side_path(mcap: Path) -> Path:
    """The side row beside an episode's .mcap (same name, other suffix)."""
    return Path(mcap).with_name(Path(mcap).name.removesuffix(".mcap") + SIDE_SUFFIX)


def write_side_row(mcap: Path, row: dict[str, Any]) -> None:
    """Write the row atomically (a temporary file renamed): whole or absent. A directory that takes
    no file (read-only, full) just goes without: the row is rebuilt from the .mcap when needed."""
    target = side_path(mcap)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        data = _encoder.encode(row)
        tmp.write_bytes(_encoder.encode({"format": SIDE_FORMAT, "crc": zlib.crc32(data), "row": data}))
        os.replace(tmp, target)
    except BaseException as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)  # interrupted or refused: no temporary file stays behind
        if not isinstance(err, OSError):
            raise


def read_side_row(mcap: Path) -> dict[str, Any] | None:
    """The row beside `mcap` as written, or None when there is none or it is not one of this format
    (damaged, truncated, older). Whether it is still the .mcap's row is the caller's check."""
    try:
        data = _decoder.decode(side_path(mcap).read_bytes())
        if not isinstance(data, dict) or data.get("format") != SIDE_FORMAT or not isinstance(data.get("row"), bytes):
            return None
        if zlib.crc32(data["row"]) != data.get("crc"):
            return None
        row = _decoder.decode(data["row"])
    except (OSError, msgspec.DecodeError):
        return None
    return row if isinstance(row, dict) else None
