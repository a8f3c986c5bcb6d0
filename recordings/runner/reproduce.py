"""Re-run a recorded episode from its recording alone, and say whether (or where) it comes out the same.

The recording holds the whole config and the episode seed, from which SUMO's, the sensor's and
the policy's seeds derive. Re-run as recorded, the episode must match step for step: that checks
determinism on this machine and software. Re-run with overrides (`planner.queries=20000`), it is a
counterfactual in the same traffic: SUMO's drivers, arrivals and sensor noise are drawn alike, so
the first divergence from the recording is where the change first mattered.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from intersect.config import retired_variants, with_overrides
from intersect.episode import StepRecord, software_versions
from intersect.policies.registry import PolicyError, settle
from intersect.seeds import EpisodeSeeds
from intersect.state import WorldState
from recordings.format.codec import RecordedDecision
from recordings.format.history import EpisodeHistory, read_history
from recordings.format.mcap_reader import RecordingError
from recordings.runner.rerun import rerun_episode

TOPICS = ("/truth", "/decision", "/episode")
POSITION_TOL = 2e-4  # m: the .mcap's truth is rounded to 0.1 mm
SUMMARY_KEYS = ("outcome", "t_end", "time_to_cross", "collision_with", "steps", "decisions")


@dataclass(frozen=True)
class Divergence:
    t: float
    step: int
    what: str


@dataclass
class Reproduction:
    path: str
    episode_id: str
    overrides: dict[str, Any]
    recorded: dict[str, Any]  # the recording's outcome, t_end, time_to_cross, collision_with, steps, decisions
    now: dict[str, Any]  # the same of the re-run
    steps_compared: int
    decisions_compared: int
    divergence: Divergence | None
    version_changes: dict[str, list[str]] = field(default_factory=dict)  # package -> [recorded, now]
    written: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return self.divergence is None and self.recorded == self.now


def reproduce(path: str | Path, overrides: dict[str, Any] | None = None, out: Path | None = None,
              rrd: bool = False) -> Reproduction:
    """Re-run the episode recorded at `path` (with `overrides`), comparing it with the recording;
    with `out`, the re-run is recorded there too (`<episode id>.mcap`, and `.rrd` with `rrd`)."""
    history = read_history(path, topics=TOPICS)
    header = history.recording.header
    retired = retired_variants(history.config_dict)
    if retired:
        raise RecordingError(f"{path} cannot be re-run: it used {', '.join(retired)}, a variant that is retired "
                             "(its code is gone; its recordings still read in metrics, failures and episodes)")
    try:
        config = settle(with_overrides(history.config, overrides or {}))
    except PolicyError as err:
        raise RecordingError(f"{path} cannot be re-run here: {err}") from None
    seeds = header["seeds"]
    if EpisodeSeeds.derive(seeds["episode"]).to_dict() != seeds:
        raise RecordingError(f"{path}: its seeds do not derive from its episode seed {seeds['episode']} as this "
                             "version derives them; it cannot be re-run here")
    replayed = {d.step: d.decision for d in history.decisions} if config.policy == "agent" else None
    try:
        result, records, written = rerun_episode(config, seeds["episode"], header["episode_id"], out, rrd, replayed)
    except PolicyError as err:
        raise RecordingError(f"{path} cannot be re-run here: {err}") from None
    now = {k: getattr(result, k) for k in SUMMARY_KEYS}
    recorded = {k: getattr(history.result, k) for k in SUMMARY_KEYS}
    divergence = first_divergence(history, records)
    current = software_versions()
    versions = {name: [was, current.get(name, "")] for name, was in header["versions"].items()
                if current.get(name) != was}
    steps = min(len(records), len(history.truth))
    decisions = sum(r.decision is not None for r in records[:steps])
    return Reproduction(str(path), header["episode_id"], dict(overrides or {}), recorded, now, steps, decisions,
                        divergence, versions, [str(p) for p in written])


def first_divergence(history: EpisodeHistory, records: list[StepRecord]) -> Divergence | None:
    """The first step where the re-run's truth or decision differs from the recording's."""
    decisions = {d.step: d for d in history.decisions}
    truths = history.truth
    for was, record in zip(truths, records, strict=False):
        what = _truth_difference(was, record) or _decision_difference(decisions.get(was.step), record)
        if what:
            return Divergence(record.truth.t, record.truth.step, what)
    if len(truths) != len(records):
        step = min(len(truths), len(records))
        ended = "the re-run" if len(records) < len(truths) else "the recording"
        return Divergence(step * history.config.world.step_length, step, f"{ended} ended first")
    return None


def _truth_difference(was: WorldState, record: StepRecord) -> str:
    ego = record.truth.ego
    gap = max(abs(was.ego.s - ego.s), abs(was.ego.x - ego.x), abs(was.ego.y - ego.y))
    if gap > POSITION_TOL:
        return f"the ego is {gap:.3f} m from where it was recorded"
    recorded = {c.id: c for c in was.cars}
    now = {c.id: c for c in record.truth.cars}
    if recorded.keys() != now.keys():
        extra, missing = sorted(now.keys() - recorded.keys()), sorted(recorded.keys() - now.keys())
        return f"other cars differ (now also {extra or 'none'}, no longer {missing or 'none'})"
    for car_id, car in now.items():
        gap = max(abs(recorded[car_id].x - car.x), abs(recorded[car_id].y - car.y))
        if gap > POSITION_TOL:
            return f"{car_id} is {gap:.3f} m from where it was recorded"
    return ""


def _decision_difference(recorded: RecordedDecision | None, record: StepRecord) -> str:
    if (recorded is None) != (record.decision is None):
        return "a decision is made at a different step"
    if record.decision is None or recorded is None:
        return ""
    if recorded.accel != record.decision.accel:
        return (f"decision {recorded.index}: recorded {recorded.accel:+.2f} m/s^2, now "
                f"{record.decision.accel:+.2f} m/s^2")
    return ""


def sample_episodes(paths: list[Path], count: int) -> list[Path]:
    """`count` of the episodes, evenly spaced over the run (first and last among them)."""
    if count >= len(paths):
        return list(paths)
    if count == 1:
        return [paths[0]]
    step = (len(paths) - 1) / (count - 1)
    return [paths[round(i * step)] for i in range(count)]


def audit_line(r: Reproduction) -> str:
    """One line per re-run episode of an audit."""
    if r.identical:
        s = r.recorded
        return f"{r.episode_id}  identical  ({s['outcome']} at {s['t_end']:.2f} s, {r.steps_compared} steps)"
    where = f"t={r.divergence.t:.2f} s: {r.divergence.what}" if r.divergence else "summaries differ"
    return f"{r.episode_id}  DIFFERS    first at {where}"


def reproduction_text(r: Reproduction) -> str:
    def summary(s: dict[str, Any]) -> str:
        crossed = f", crossed at {s['time_to_cross']:.2f} s" if s["time_to_cross"] is not None else ""
        hit = f" with {s['collision_with']}" if s["collision_with"] else ""
        return f"{s['outcome']}{hit} at {s['t_end']:.2f} s{crossed} ({s['steps']} steps, {s['decisions']} decisions)"

    label = ", ".join(f"{k}={v}" for k, v in r.overrides.items()) or "as recorded"
    lines = [f"{r.episode_id} ({r.path})", f"  recorded: {summary(r.recorded)}",
             f"  re-run ({label}): {summary(r.now)}"]
    if r.identical:
        lines.append(f"  identical: all {r.steps_compared} steps' truth and {r.decisions_compared} decisions match")
    elif r.divergence is not None:
        d = r.divergence
        lines.append(f"  first divergence at t={d.t:.2f} s (step {d.step}): {d.what}")
    else:
        lines.append("  the steps match but the summaries differ")
    for name, (was, now) in r.version_changes.items():
        lines.append(f"  note: {name} was {was or '?'} when recorded, is {now or '?'} now")
    lines += [f"  written: {p}" for p in r.written]
    return "\n".join(lines)
