"""Running a recorded episode again, from its config and episode seed (`intersect reproduce`; the
comparison with the recording is `analysis.reproduce`'s)."""

from __future__ import annotations

from pathlib import Path

from intersect.config import EpisodeConfig
from intersect.episode import EpisodeResult, Recorder, StepRecord, run_episode
from recordings.mcap_writer import McapRecorder
from recordings.memory import MemoryRecorder
from recordings.rerun.recorder import RerunRecorder


def rerun_episode(config: EpisodeConfig, episode_seed: int, episode_id: str, out: Path | None = None,
                  rrd: bool = False) -> tuple[EpisodeResult, list[StepRecord], list[Path]]:
    """The episode run again: its result, every step's record and the files written; with `out`, it
    is recorded there too (`<episode id>.mcap`, and `.rrd` with `rrd`)."""
    capture = MemoryRecorder()
    recorders: list[Recorder] = [capture]
    written: list[Path] = []
    if out is not None:
        written = [out / f"{episode_id}.mcap", *([out / f"{episode_id}.rrd"] if rrd else [])]
        recorders += [McapRecorder(written[0]), *([RerunRecorder(written[1])] if rrd else [])]
    result = run_episode(config, episode_seed, recorders, episode_id=episode_id)
    return result, capture.records, written
