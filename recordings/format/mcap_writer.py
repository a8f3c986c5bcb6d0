"""Episode -> .mcap with typed JSON channels; the file appears under its final name only when done."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from intersect.episode import EpisodeHeader, EpisodeResult, StepRecord
from recordings.format.codec import EpisodeEncoder, encode, episode_message
from recordings.format.mcap_reader import EpisodeRecording
from recordings.format.schema import META_HEADER, META_RESULT, SCHEMAS, part_path


class McapRecorder:
    """Writes one episode to `path` (via `path.part`, renamed on success; deleted on abort). With
    `keep` (topics), it also keeps what it wrote of them: `recording`, once the file is final."""

    def __init__(self, path: Path, chunk_size: int = 256 * 1024, keep: tuple[str, ...] = ()) -> None:
        self.path = Path(path)
        self.part = part_path(self.path)
        self.chunk_size = chunk_size
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._encoder: EpisodeEncoder | None = None
        self._kept: dict[str, list[bytes]] = {topic: [] for topic in keep}
        self._metadata: dict[str, dict[str, str]] = {}
        self.recording: EpisodeRecording | None = None

    def begin(self, header: EpisodeHeader) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.part, "wb")  # noqa: SIM115 - closed in end()/abort()
        with naming(self.path):
            self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
            self._writer.start(profile="", library="intersect")
            for topic, name, data in _schema_records():
                sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
                self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                      schema_id=sid)
            self._encoder = EpisodeEncoder(header)
            self._add_metadata(META_HEADER, self._encoder.header_metadata())

    def _add_metadata(self, name: str, fields: dict[str, str]) -> None:
        assert self._writer is not None
        self._writer.add_metadata(name, fields)
        self._metadata[name] = fields

    def _write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        assert self._writer is not None
        stamp = int(round(t * 1e9))
        data = encode(message)
        self._writer.add_message(self._channels[topic], log_time=stamp, data=data, publish_time=stamp)
        if topic in self._kept:
            self._kept[topic].append(data)

    def on_step(self, record: StepRecord) -> None:
        assert self._encoder is not None
        with naming(self.path):
            for topic, message in self._encoder.step(record):
                self._write(topic, record.truth.t, message)

    def end(self, result: EpisodeResult) -> None:
        assert self._writer is not None and self._file is not None
        with naming(self.path):
            self._write("/episode", result.t_end, episode_message(result))
            self._add_metadata(META_RESULT, EpisodeEncoder.result_metadata(result, time.time()))
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        os.replace(self.part, self.path)
        if self._kept:
            self.recording = EpisodeRecording(self.path, self._metadata,
                                              {topic: data for topic, data in self._kept.items() if data})

    def abort(self) -> None:
        if self._file is not None and not self._file.closed:
            with contextlib.suppress(OSError):  # its buffer may not fit on a full disk either
                self._file.close()
        self.part.unlink(missing_ok=True)


@contextlib.contextmanager
def naming(path: Path) -> Iterator[None]:
    """An OSError of a write to the episode's file (a full disk) names the file: a file object's
    write errors name none."""
    try:
        yield
    except OSError as err:
        if err.filename is not None:
            raise
        raise OSError(err.errno, err.strerror or str(err), str(path)) from err


@functools.cache
def _schema_records() -> tuple[tuple[str, str, bytes], ...]:
    """(topic, schema name, schema JSON) of every channel, encoded once per process."""
    return tuple((topic, f"intersect{topic.replace('/', '.')}", json.dumps(schema).encode())
                 for topic, schema in SCHEMAS.items())
