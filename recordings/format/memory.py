"""A recorder that keeps an episode in memory: for replaying it through the writers, re-running
it against its recording, and tests."""

from __future__ import annotations

from intersect.episode import EpisodeHeader, EpisodeResult, StepRecord


class MemoryRecorder:
    """A recorder that keeps the episode (header, every StepRecord, result) for replaying."""

    def __init__(self) -> None:
        self.header: EpisodeHeader | None = None
        self.records: list[StepRecord] = []
        self.result: EpisodeResult | None = None

    def begin(self, header: EpisodeHeader) -> None:
        self.header = header

    def on_step(self, record: StepRecord) -> None:
        self.records.append(record)

    def end(self, result: EpisodeResult) -> None:
        self.result = result

    def abort(self) -> None:
        self.records = []
