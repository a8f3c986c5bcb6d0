"""Read .mcap episode recordings back into polars frames, with clear errors on damaged files."""

from __future__ import annotations

import io
import struct
import warnings
import zlib
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from recordings.format.codec import HEADER_JSON, decode_header, loads
from recordings.format.schema import META_HEADER, META_RESULT, TOPICS

if TYPE_CHECKING:
    import polars as pl


class RecordingError(Exception):
    """A recording is missing, truncated or not an intersect episode; the message names the file."""


@dataclass
class EpisodeRecording:
    path: Path
    metadata: dict[str, dict[str, str]]
    messages: dict[str, list[bytes]]

    @property
    def header(self) -> dict[str, Any]:
        return decode_header(self.metadata[META_HEADER])

    @property
    def config(self) -> dict[str, Any]:
        return loads(self.metadata[META_HEADER]["config"])

    def records(self, topic: str) -> list[dict[str, Any]]:
        raw = self.messages.get(topic)
        try:
            return loads(b"[" + b",".join(raw) + b"]") if raw else []
        except ValueError:
            raise RecordingError(f"{self.path}: a message of {topic} is not JSON: the file is damaged") from None

    def frame(self, topic: str) -> pl.DataFrame:
        """All messages of a topic as one frame (nested lists/structs kept as polars types)."""
        import polars as pl

        raw = self.messages.get(topic, [])
        if not raw:
            return pl.DataFrame()
        try:
            return pl.read_ndjson(io.BytesIO(b"\n".join(raw)), infer_schema_length=None)
        except pl.exceptions.PolarsError as err:
            raise RecordingError(f"{self.path}: the messages of {topic} do not read as JSON ({type(err).__name__}): "
                                 "the file is damaged") from None

    @property
    def summary(self) -> dict[str, Any]:
        (episode,) = self.records("/episode")
        return episode


def read_episode(path: str | Path, topics: tuple[str, ...] = TOPICS) -> EpisodeRecording:
    """Load one finished episode's metadata and the messages of `topics` (raw JSON bytes, in file
    order, which is log-time order for these files). Indexed files are read by `fast_read`: only
    the chunks holding a wanted topic, each walked once; anything it does not expect goes through
    the `mcap` library, which also names what is wrong with a damaged file."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such recording")
    try:
        metadata, messages = fast_read(path, topics)
    except RecordingError:
        raise
    except Exception:  # noqa: BLE001 - any surprise: the library reads it (or says why it cannot)
        metadata, messages = _library_read(path, topics)
    if META_HEADER not in metadata or META_RESULT not in metadata:
        raise RecordingError(f"{path}: recording has no episode header or result; it was not finished")
    check_header(path, metadata[META_HEADER])
    if "/episode" in topics and len(messages.get("/episode", [])) != 1:
        raise RecordingError(f"{path}: recording has {len(messages.get('/episode', []))} /episode summary messages, "
                             "not one: the file is damaged or was not written by intersect")
    return EpisodeRecording(path, metadata, messages)


def check_header(path: Path, header: dict[str, str]) -> None:
    """The episode header's fields are there and readable (RecordingError naming the field if not)."""
    for key in ("episode_id", "started_at", *HEADER_JSON):
        if key not in header:
            raise RecordingError(f"{path}: its episode header has no {key!r}: the file is damaged")
    for key in HEADER_JSON:
        try:
            value = loads(header[key])
        except ValueError:
            raise RecordingError(f"{path}: its episode header's {key!r} is not JSON: the file is damaged") from None
        if not isinstance(value, dict | list):
            raise RecordingError(f"{path}: its episode header's {key!r} is not a JSON object: the file is damaged")
    try:
        float(header["started_at"])
    except ValueError:
        raise RecordingError(f"{path}: its episode header's 'started_at' is not a number: the file is "
                             "damaged") from None


def _library_read(path: Path, topics: tuple[str, ...]) -> tuple[dict[str, dict[str, str]], dict[str, list[bytes]]]:
    from mcap.reader import make_reader

    messages: dict[str, list[bytes]] = defaultdict(list)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for _schema, channel, message in reader.iter_messages(topics=list(topics)):
                messages[channel.topic].append(message.data)
    except Exception as err:  # noqa: BLE001 - McapError, zstd, struct, EOF...: all mean a damaged file
        raise RecordingError(f"{path}: not a complete MCAP recording ({type(err).__name__}: {err}); "
                             "delete it and re-run with --resume") from None
    return metadata, dict(messages)


MAGIC = b"\x89MCAP0\r\n"
OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_METADATA, OP_METADATA_INDEX = (
    0x04, 0x05, 0x06, 0x07, 0x08, 0x0C, 0x0D)
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_MESSAGE_START = struct.Struct("<BQH")  # a message record's opcode, length and channel id
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, byte length of the pairs
_INDEX_ENTRY = struct.Struct("<HQ")  # a chunk index's channel id -> message index offset


class _Unexpected(Exception):
    """The file is not laid out as this project's writer lays it out: use the library."""


def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _string_map(buf: bytes | memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    end, pos, out = pos + 4 + n, pos + 4, {}
    while pos < end:
        key, pos = _string(buf, pos)
        out[key], pos = _string(buf, pos)
    return out, end


def fast_read(path: Path, topics: tuple[str, ...]) -> tuple[dict[str, dict[str, str]], dict[str, list[bytes]]]:
    """Metadata and the raw messages of `topics` from an indexed, zstd- (or un-) compressed MCAP file,
    with plain struct parsing: the summary section names each chunk's channels, so chunks without a
    wanted topic are never decompressed, and each chunk's MessageIndex records give the offsets of
    the wanted messages, so the others are never touched. Raises on any layout it does not expect
    (the caller then uses the library)."""
    import zstandard

    data = path.read_bytes()
    if data[:8] != MAGIC or data[-8:] != MAGIC:
        raise _Unexpected("no magic")
    footer = len(data) - 8 - 29
    opcode, length = _RECORD.unpack_from(data, footer)
    if opcode != 0x02 or length != 20:
        raise _Unexpected("no footer")
    (summary_start,) = _U64.unpack_from(data, footer + 9)
    if summary_start == 0:
        raise _Unexpected("no summary")
    wanted: dict[int, str] = {}
    # offset, compression, uncompressed size, {channel id: offset of its message index record}
    chunks: list[tuple[int, str, int, dict[int, int]]] = []
    metadata_offsets: list[int] = []
    names = set(topics)
    pos = summary_start
    while pos < footer:
        opcode, length = _RECORD.unpack_from(data, pos)
        body = pos + 9
        if opcode == OP_CHANNEL:
            (channel_id,) = _U16.unpack_from(data, body)
            topic, _ = _string(data, body + 4)
            if topic in names:
                wanted[channel_id] = topic
        elif opcode == OP_CHUNK_INDEX:
            (chunk_start,) = _U64.unpack_from(data, body + 16)
            (map_len,) = _U32.unpack_from(data, body + 32)
            channels = dict(_INDEX_ENTRY.iter_unpack(data[body + 36:body + 36 + map_len]))
            after = body + 36 + map_len + 8
            compression, after = _string(data, after)
            (uncompressed,) = _U64.unpack_from(data, after + 8)
            chunks.append((chunk_start, compression, uncompressed, channels))
        elif opcode == OP_METADATA_INDEX:
            metadata_offsets.append(_U64.unpack_from(data, body)[0])
        pos = body + length
    metadata: dict[str, dict[str, str]] = {}
    for offset in metadata_offsets:
        opcode, _ = _RECORD.unpack_from(data, offset)
        if opcode != OP_METADATA:
            raise _Unexpected("metadata index points elsewhere")
        name, after = _string(data, offset + 9)
        metadata[name], _ = _string_map(data, after)
    messages: dict[str, list[bytes]] = {t: [] for t in wanted.values()}
    decompressor = zstandard.ZstdDecompressor()
    for chunk_start, compression, uncompressed, channels in chunks:
        if not channels.keys() & wanted.keys():
            continue
        opcode, _ = _RECORD.unpack_from(data, chunk_start)
        if opcode != OP_CHUNK:
            raise _Unexpected("chunk index points elsewhere")
        (crc,) = _U32.unpack_from(data, chunk_start + 9 + 24)
        _, after = _string(data, chunk_start + 9 + 28)
        (records_len,) = _U64.unpack_from(data, after)
        raw = data[after + 8:after + 8 + records_len]
        if compression == "zstd":
            try:
                records = decompressor.decompress(raw, max_output_size=uncompressed)
            except zstandard.ZstdError as err:
                raise RecordingError(f"{path}: the chunk at byte {chunk_start} does not decompress ({err}): "
                                     "the file is damaged") from None
        elif compression == "":
            records = raw
        else:
            raise _Unexpected(f"compression {compression!r}")
        if len(records) != uncompressed:
            raise _Unexpected("chunk size")
        if crc and zlib.crc32(records) != crc:
            raise RecordingError(f"{path}: the chunk at byte {chunk_start} fails its CRC check: the file is damaged")
        for channel_id in channels.keys() & wanted.keys():
            messages[wanted[channel_id]].extend(_indexed(data, channels[channel_id], channel_id, records))
    return metadata, {t: m for t, m in messages.items() if m}


def _indexed(data: bytes, index_offset: int, channel_id: int, records: bytes) -> list[bytes]:
    """The messages of one channel in one decompressed chunk, found by the chunk's MessageIndex record
    for that channel (offsets into the chunk), in file order: only the wanted records are touched."""
    opcode, length, index_channel, pairs_len = _MESSAGE_INDEX_HEAD.unpack_from(data, index_offset)
    if opcode != OP_MESSAGE_INDEX or index_channel != channel_id or pairs_len % 16 or pairs_len + 6 != length:
        raise _Unexpected("message index")
    offsets = np.frombuffer(data, "<u8", pairs_len // 8, index_offset + _MESSAGE_INDEX_HEAD.size)[1::2]
    out = []
    head, size = _MESSAGE_START, _MESSAGE_START.size + _MESSAGE_HEAD.size - 2
    for pos in np.sort(offsets).tolist():
        opcode, length, channel = head.unpack_from(records, pos)
        if opcode != OP_MESSAGE or channel != channel_id:
            raise _Unexpected("message index points elsewhere")
        out.append(records[pos + size:pos + 9 + length])
    return out


def iter_episodes(paths: Iterable[str | Path], topics: tuple[str, ...] = TOPICS,
                  skip_corrupt: bool = False) -> Iterator[EpisodeRecording]:
    """One recording at a time (never all in memory). A damaged file raises RecordingError naming
    it, or with `skip_corrupt=True` is skipped with a warning naming it."""
    for path in paths:
        try:
            yield read_episode(path, topics)
        except RecordingError as err:
            if not skip_corrupt:
                raise
            warnings.warn(f"skipping {err}", RuntimeWarning, stacklevel=2)
