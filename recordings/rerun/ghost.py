"""Two egos in one scene: episode A's recording with the ego of episode B, of the same seed (so the
same arrivals), drawn as a ghost on the shared sim_time, with B's speed and action beside A's in the
plots. Where the two boxes part is where the two policies first acted differently.

The .rrd is written once into the user's cache (keyed by both files' names, sizes and mtimes): A's
chunks copied as they are, B's ego added from B's .mcap.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from intersect.network import cache_dir
from intersect.state import WorldState
from recordings.format.codec import RecordedDecision
from recordings.format.history import EpisodeHistory, read_history
from recordings.format.mcap_reader import RecordingError
from recordings.rerun import private_api
from recordings.rerun.blueprint import PLOTS, WORLD
from recordings.rerun.buffer import time_columns
from recordings.rerun.properties import APP_ID, send_property
from recordings.rerun.recorder import save_with_blueprint
from recordings.rerun.rrd_reader import verify_rrd
from recordings.rerun.shapes import box_filled, box_strips

GHOST_COLOUR = (255, 150, 30)
GHOST = f"{WORLD}/ghost"


def mcap_of(episode: str | Path) -> Path:
    """The .mcap of an episode given as its .mcap, its .rrd or its path without suffix."""
    path = Path(episode)
    for candidate in (path.with_suffix(".mcap"), Path(f"{path}.mcap")):
        if candidate.is_file():
            return candidate
    raise RecordingError(f"{path}: no .mcap beside it: two egos in one view need both episodes' .mcap files")


def _key(path: Path) -> str:
    st = path.stat()
    return f"{path.stem}-{st.st_size}-{st.st_mtime_ns}"


def ghost_rrd(rrd_a: Path, episode_b: str | Path, mcap_a: Path | None = None) -> Path:
    """The .rrd of A (`rrd_a`, beside its .mcap unless `mcap_a` is given) with B's ego as a ghost;
    refused when the two episodes do not share their seed."""
    mcap_a, mcap_b = mcap_of(rrd_a) if mcap_a is None else mcap_a, mcap_of(episode_b)
    target = cache_dir() / "ghost" / f"{_key(mcap_a)}+{_key(mcap_b)}-{_key(Path(rrd_a))}.rrd"
    if target.is_file():
        return target
    a = read_history(mcap_a, topics=("/decision", "/episode"))
    b = read_history(mcap_b, topics=("/truth", "/decision", "/episode"))
    seed_a, seed_b = a.seeds.episode, b.seeds.episode
    if seed_a != seed_b:
        raise RecordingError(f"{mcap_a} and {mcap_b} are episodes of different seeds ({seed_a}, {seed_b}): "
                             "two egos share a scene only in the same traffic")
    target.parent.mkdir(parents=True, exist_ok=True)
    part = target.with_name(target.name + ".part")
    has_q = any("q" in d.info for d in (*a.decisions, *b.decisions))  # the Q plot only where a policy has one
    write_ghost(Path(rrd_a), b.truth, b.decisions, label_of(b), part, has_q, bool(a.obstacles))
    os.replace(part, target)
    return target


def label_of(b: EpisodeHistory) -> str:
    return f"B: {b.config.policy} ({b.outcome} at {b.result.t_end:.2f} s)"


def write_ghost(rrd_a: Path, truth_b: Sequence[WorldState], decisions_b: Sequence[RecordedDecision], label: str,
                path: Path, has_q: bool = True, occluded: bool = False) -> None:
    verify_rrd(rrd_a)  # in a child process: rerun's decoder aborts on some damaged files (rrd_reader.read_rrd)
    reader = rr.chunk.RrdReader(rrd_a)
    (entry,) = reader.recordings()
    rec = rr.RecordingStream(APP_ID, recording_id=f"{entry.recording_id}+ghost", send_properties=False)
    try:
        save_with_blueprint(rec, path, has_q, occluded)
        rec.send_chunks(list(reader.stream(store=entry).to_chunks()))
        send_ghost(rec, truth_b, decisions_b, label)
        send_property(rec, "ghost", {"label": label})
        rec.flush()
        rec.disconnect()
    finally:
        del rec
        private_api.cleanup_recordings()


def send_ghost(rec: rr.RecordingStream, truth: Sequence[WorldState], decisions: Sequence[RecordedDecision],
               label: str) -> None:
    """B's ego box (filled, translucent), its speed and its commanded acceleration."""
    steps = [w.step for w in truth]
    times = [float(w.t) for w in truth]
    boxes = np.array([(w.ego.x, w.ego.y, w.ego.heading, w.ego.length, w.ego.width) for w in truth],
                     float).reshape(-1, 5)
    n = len(truth)
    ones = [1] * n
    colour = np.tile(np.array(GHOST_COLOUR, np.uint8), (n, 1))
    outline = rr.LineStrips2D.columns(strips=box_strips(boxes), colors=colour, radii=np.full(n, 0.15, np.float32),
                                      labels=[label] * n,
                                      draw_order=np.full(n, 10.5, np.float32))
    rec.send_columns(f"{GHOST}/ego", indexes=time_columns(steps, times), columns=outline.partition(ones))
    fill, radius = box_filled(boxes)
    body = rr.LineStrips2D.columns(strips=fill, colors=np.tile(np.array((*GHOST_COLOUR, 110), np.uint8), (n, 1)),
                                   radii=radius.astype(np.float32), draw_order=np.full(n, 10.4, np.float32))
    rec.send_columns(f"{GHOST}/ego_fill", indexes=time_columns(steps, times), columns=body.partition(ones))
    rec.log(f"{PLOTS}/ego/ghost_speed", rr.SeriesLines(names=["B speed (m/s)"], colors=[GHOST_COLOUR]), static=True)
    rec.send_columns(f"{PLOTS}/ego/ghost_speed", indexes=time_columns(steps, times),
                     columns=rr.Scalars.columns(scalars=np.array([w.ego.speed for w in truth], float)))
    if decisions:
        rec.log(f"{PLOTS}/decision/ghost_action", rr.SeriesLines(names=["B action"], colors=[GHOST_COLOUR]),
                static=True)
        rec.send_columns(f"{PLOTS}/decision/ghost_action",
                         indexes=time_columns([d.step for d in decisions], [float(d.t) for d in decisions]),
                         columns=rr.Scalars.columns(scalars=np.array([d.accel for d in decisions], float)))
