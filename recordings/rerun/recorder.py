"""Episode -> .rrd for the Rerun viewer: buffered per episode, logged columnwise when it ends.

Nothing touches the disk until `end()`: the episode is then written to `<name>.part` in one go
(static map, per-step columns, properties, default blueprint), closed, checked whole (its footer)
and renamed. An aborted or killed episode, or one that did not fit on the disk, leaves at most a
`.part` file, never a final-named one.
"""

from __future__ import annotations

import errno
import functools
import os
import shutil
from pathlib import Path
from typing import Any

import rerun as rr

from intersect.episode import EpisodeHeader, EpisodeResult, StepRecord
from recordings.format.interactions import InteractionTracker
from recordings.format.schema import part_path
from recordings.rerun import private_api
from recordings.rerun.blueprint import default_blueprint
from recordings.rerun.buffer import send_buffer
from recordings.rerun.entities import KeptSteps, build_buffer
from recordings.rerun.occlusion import log_obstacles, send_visibility
from recordings.rerun.properties import APP_ID, recording_id, send_metadata
from recordings.rerun.scene import log_static_map


class RerunRecorder:
    """Writes one episode to `path` (.rrd) with the default blueprint, via `path.part`.

    During the episode each step costs one list append (the StepRecord and that step's interactions);
    `end()` builds every entity's columns in one vectorised pass over the kept records."""

    def __init__(self, path: Path, ended_at: float | None = None) -> None:
        self.path = Path(path)
        self.part = part_path(self.path)
        self.ended_at = ended_at  # wall clock of the episode's end; None: when end() is called
        self._header: EpisodeHeader | None = None
        self._steps: KeptSteps = []
        self._interactions = InteractionTracker(3.2)

    def begin(self, header: EpisodeHeader) -> None:
        self._header = header
        self._steps = []
        self._interactions = InteractionTracker(header.config["world"]["lane_width"])

    def on_step(self, record: StepRecord) -> None:
        current, onsets = self._interactions.update(record.truth)  # stateful: must run every step
        self._steps.append((record, current, onsets))

    def end(self, result: EpisodeResult) -> None:
        assert self._header is not None
        header = self._header
        belief = header.config["belief"]
        buffer = build_buffer(self._steps, tuple(header.config["actions"]), belief["horizons"],
                              belief["prediction_dt"])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id(header.episode_id, header.seeds.episode),
                                 send_properties=False)
        try:
            save_with_blueprint(rec, self.part, has_q=any(
                r.decision is not None and "q" in r.decision.info for r, _, _ in self._steps),
                occluded=bool(header.obstacles))
            rec.send_recording_name(header.episode_id)
            log_static_map(rec, header.path, header.config)
            log_obstacles(rec, header.obstacles)
            send_buffer(rec, buffer)
            send_visibility(rec, [r for r, _, _ in self._steps])
            send_metadata(rec, header, result, self.ended_at)
            rec.flush()
            rec.disconnect()
        finally:
            del rec
            private_api.cleanup_recordings()
        if not private_api.rrd_is_whole(self.part):
            raise cut_short(self.path)
        _fsync(self.part)
        os.replace(self.part, self.path)
        self._steps = []

    def abort(self) -> None:
        self._steps = []
        self.part.unlink(missing_ok=True)


def save_with_blueprint(rec: rr.RecordingStream, path: Path, has_q: bool = True, occluded: bool = False) -> None:
    """`rec.save(path, default_blueprint=default_blueprint(has_q, occluded))`, without its leak and most
    of its cost (see `private_api.save_with_blueprint`)."""
    private_api.save_with_blueprint(rec, path, blueprint_chunks(has_q, occluded), APP_ID)


@functools.cache
def blueprint_chunks(has_q: bool = True, occluded: bool = False) -> list[Any]:
    """The default blueprint as rerun chunks, built once per process (per kind of policy and junction)."""
    return private_api.blueprint_chunks(default_blueprint(has_q, occluded), APP_ID)


def cut_short(path: Path) -> OSError:
    """The error of a .rrd the file sink could not write whole, naming the episode's file: a full
    disk (the sink only logs its write errors), or a failure it did not say."""
    if shutil.disk_usage(path.parent).free < 1 << 20:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    return OSError(errno.EIO, "the Rerun file sink did not write the whole recording", str(path))


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
