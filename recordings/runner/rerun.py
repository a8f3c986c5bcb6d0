"""Running a recorded episode again, from its config and episode seed (`intersect reproduce`; the
comparison with the recording is `recordings.runner.reproduce`'s)."""

from __future__ import annotations

from pathlib import Path

from intersect.config import EpisodeConfig
from intersect.episode import EpisodeResult, EpisodeStepper, Recorder, StepRecord, run_episode
from intersect.policies import Decision
from recordings.format.mcap_writer import McapRecorder
from recordings.format.memory import MemoryRecorder
from recordings.rerun.recorder import RerunRecorder


def rerun_episode(config: EpisodeConfig, episode_seed: int, episode_id: str, out: Path | None = None,
                  rrd: bool = False, replayed: dict[int, Decision] | None = None,
                  ) -> tuple[EpisodeResult, list[StepRecord], list[Path]]:
    """The episode run again: its result, every step's record and the files written; with `out`, it
    is recorded there too (`<episode id>.mcap`, and `.rrd` with `rrd`). With `replayed` (step ->
    decision), those recorded decisions stand in for the policy (an agent's episode)."""
    capture = MemoryRecorder()
    recorders: list[Recorder] = [capture]
    written: list[Path] = []
    if out is not None:
        written = [out / f"{episode_id}.mcap", *([out / f"{episode_id}.rrd"] if rrd else [])]
        recorders += [McapRecorder(written[0]), *([RerunRecorder(written[1])] if rrd else [])]
    if replayed is not None:
        result = replay_episode(config, episode_seed, recorders, episode_id, replayed)
    else:
        result = run_episode(config, episode_seed, recorders, episode_id=episode_id)
    return result, capture.records, written


def replay_episode(config: EpisodeConfig, seed: int, recorders: list[Recorder], episode_id: str,
                   recorded: dict[int, Decision]) -> EpisodeResult:
    """An agent's episode (policy `agent`, recorded through intersect.env) with its recorded
    decisions in place of the agent, which the recording does not hold: open loop, so with
    overrides that move the world this is the same actions in other traffic, not the agent's
    answer to it (past the recorded decisions, the last acceleration is held)."""
    last = Decision(0.0, {})
    with EpisodeStepper(config, seed, recorders, episode_id) as stepper:
        point = stepper.start()
        while point is not None:
            decision = recorded.get(point.truth.step)
            if decision is None and not point.final:
                decision = Decision(last.accel, {"replayed": False})
            last = decision or last
            point = stepper.act(decision)
    assert stepper.result is not None
    return stepper.result
