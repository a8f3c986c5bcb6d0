"""Read .mcap episode recordings back into polars frames, with clear errors on damaged files."""

from __future__ import annotations

import io
import json
import warnings
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
from mcap.exceptions import McapError
from mcap.reader import make_reader

from recordings.schema import META_HEADER, META_RESULT, TOPICS


class RecordingError(Exception):
    """A recording is missing, truncated or not an intersect episode; the message names the file."""


@dataclass
class EpisodeRecording:
    path: Path
    metadata: dict[str, dict[str, str]]
    messages: dict[str, list[bytes]]

    @property
    def header(self) -> dict[str, Any]:
        h = self.metadata[META_HEADER]
        return {"episode_id": h["episode_id"], "config": json.loads(h["config"]),
                "seeds": json.loads(h["seeds"]), "path": json.loads(h["path"]),
                "versions": json.loads(h["versions"]), "git_commit": h.get("git_commit", "unknown"),
                "started_at": float(h["started_at"])}

    @property
    def config(self) -> dict[str, Any]:
        return json.loads(self.metadata[META_HEADER]["config"])

    def records(self, topic: str) -> list[dict[str, Any]]:
        return [json.loads(m) for m in self.messages.get(topic, [])]

    def frame(self, topic: str) -> pl.DataFrame:
        """All messages of a topic as one frame (nested lists/structs kept as polars types)."""
        raw = self.messages.get(topic, [])
        if not raw:
            return pl.DataFrame()
        return pl.read_ndjson(io.BytesIO(b"\n".join(raw)), infer_schema_length=None)

    @property
    def summary(self) -> dict[str, Any]:
        (episode,) = self.records("/episode")
        return episode


def read_episode(path: str | Path, topics: tuple[str, ...] = TOPICS) -> EpisodeRecording:
    """Load one finished episode's metadata and the messages of `topics` (raw JSON bytes)."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such recording")
    messages: dict[str, list[bytes]] = defaultdict(list)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            for _schema, channel, message in reader.iter_messages(topics=list(topics)):
                messages[channel.topic].append(message.data)
    except (McapError, EOFError, ValueError, OSError, KeyError) as err:
        raise RecordingError(f"{path}: not a complete MCAP recording ({type(err).__name__}: {err}); "
                             "delete it and re-run with --resume") from None
    if META_HEADER not in metadata or META_RESULT not in metadata:
        raise RecordingError(f"{path}: recording has no episode header or result; it was not finished")
    return EpisodeRecording(path, metadata, dict(messages))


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
