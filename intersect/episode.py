"""The one simulation loop: world -> sensor -> belief -> policy -> world, every step to recorders.

Per SUMO step: the truth is checked for collision and goal. Per decision (every policy period):
the sensor measures, the IMM belief updates, the belief's predictions over the horizon are made,
and the policy decides. Predictions are scored against the truth when their time comes.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from intersect.belief import BeliefTracker, PredictionError, PredictionLedger, predict_tracks
from intersect.config import EpisodeConfig, to_dict
from intersect.geometry import EgoPath
from intersect.policies import Decision, make_policy
from intersect.seeds import EpisodeSeeds
from intersect.sensor import Sensor
from intersect.state import Belief, Observation, WorldState
from intersect.world import SumoWorld, collisions

Outcome = Literal["success", "collision", "timeout"]


@dataclass(frozen=True)
class Event:
    t: float
    step: int
    kind: str  # "collision" | "success" | "timeout"
    other_id: str | None = None
    x: float | None = None
    y: float | None = None
    relative_speed: float | None = None  # m/s, |v_ego - v_other| as vectors
    detail: str = ""


@dataclass(frozen=True)
class EpisodeHeader:
    """Everything needed to re-run the episode: config, seeds, path, software."""

    episode_id: str
    config: dict[str, Any]
    seeds: EpisodeSeeds
    path: EgoPath
    versions: dict[str, str]
    started_at: float  # unix time


@dataclass(frozen=True)
class StepRecord:
    """One SUMO step. The decision-time fields are set only on decision steps."""

    truth: WorldState
    observation: Observation | None = None
    belief: Belief | None = None
    predictions: dict[str, np.ndarray] | None = None  # track id -> (H, 2) predicted x, y
    decision: Decision | None = None
    decision_index: int | None = None
    prediction_errors: tuple[PredictionError, ...] = ()
    events: tuple[Event, ...] = ()


@dataclass(frozen=True)
class EpisodeResult:
    episode_id: str
    outcome: Outcome
    t_end: float  # s
    time_to_cross: float | None  # s, when outcome is success
    collision_with: str | None
    steps: int
    decisions: int
    wall_time: float  # s
    events: tuple[Event, ...] = field(default_factory=tuple)


class Recorder(Protocol):
    def begin(self, header: EpisodeHeader) -> None: ...

    def on_step(self, record: StepRecord) -> None: ...

    def end(self, result: EpisodeResult) -> None: ...

    def abort(self) -> None: ...


def software_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("intersect", "libsumo", "eclipse-sumo", "filterpy", "numpy", "numba", "rerun-sdk",
                 "mcap", "polars"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out


def _outcome_events(config: EpisodeConfig, path: EgoPath, truth: WorldState) -> tuple[Event, ...]:
    hits = collisions(truth)
    ego = truth.ego
    if hits:
        evs = []
        for car in hits:
            dvx = ego.speed * math.cos(ego.heading) - car.speed * math.cos(car.heading)
            dvy = ego.speed * math.sin(ego.heading) - car.speed * math.sin(car.heading)
            evs.append(Event(truth.t, truth.step, "collision", car.id, (ego.x + car.x) / 2,
                             (ego.y + car.y) / 2, math.hypot(dvx, dvy)))
        return tuple(evs)
    if ego.s >= path.s_goal:
        return (Event(truth.t, truth.step, "success", x=ego.x, y=ego.y),)
    if truth.t >= config.world.timeout - 1e-9:
        return (Event(truth.t, truth.step, "timeout", x=ego.x, y=ego.y),)
    return ()


def _on_grid(t: float, period: float) -> bool:
    """Whether t is a whole multiple of period: predictions are made every prediction_dt whatever
    the policy's period, so every policy's error-against-horizon curve is on the same clock."""
    return abs(t / period - round(t / period)) < 1e-6


def run_episode(config: EpisodeConfig, seed: int, recorders: list[Recorder] | tuple[Recorder, ...] = (),
                episode_id: str = "episode") -> EpisodeResult:
    """Run one episode to success, collision or timeout, handing every step to the recorders."""
    config.validate()
    wall0 = time.perf_counter()
    seeds = EpisodeSeeds.derive(seed)
    world = SumoWorld(config, seeds.sumo)
    try:
        sensor = Sensor(config.sensor, np.random.default_rng(seeds.sensor))
        tracker = BeliefTracker(config.belief, config.sensor)
        ledger = PredictionLedger(config.belief.prediction_dt)
        policy = make_policy(config)
        policy.reset(world.path, np.random.default_rng(seeds.policy))
        header = EpisodeHeader(episode_id, to_dict(config), seeds, world.path, software_versions(),
                               time.time())
        for r in recorders:
            r.begin(header)
        period = config.decision_period()
        every = int(round(period / config.world.step_length))
        truth = world.state()
        decision = Decision(0.0)
        n_decisions = 0
        while True:
            observation = belief = predictions = None
            index = None
            if truth.step % every == 0:
                observation = sensor.measure(truth)
                belief = tracker.update(observation, period)
                if _on_grid(truth.t, config.belief.prediction_dt):
                    predictions = predict_tracks(belief, config.belief)
                    ledger.add(truth.t, predictions)
                decision = policy.decide(belief, observation)
                index = n_decisions
                n_decisions += 1
            errors = tuple(ledger.observe(truth.t, {c.id: (c.x, c.y) for c in truth.cars}))
            events = _outcome_events(config, world.path, truth)
            record = StepRecord(truth, observation, belief, predictions,
                                decision if index is not None else None, index, errors, events)
            for r in recorders:
                r.on_step(record)
            if events:
                break
            truth = world.step(decision.accel)
        final = events[0]
        result = EpisodeResult(
            episode_id=episode_id, outcome=final.kind,  # type: ignore[arg-type]
            t_end=truth.t, time_to_cross=truth.t if final.kind == "success" else None,
            collision_with=final.other_id if final.kind == "collision" else None,
            steps=truth.step, decisions=n_decisions, wall_time=time.perf_counter() - wall0,
            events=events)
    except BaseException:
        for r in recorders:
            r.abort()
        raise
    finally:
        world.close()
    try:
        for r in recorders:
            r.end(result)
    except BaseException:  # a full disk, say: no recorder leaves a partial file behind
        for r in recorders:
            r.abort()
        raise
    return result
