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

from intersect.belief import BeliefTracker, predict_tracks
from intersect.config import EpisodeConfig, to_dict
from intersect.geometry import EgoPath
from intersect.occlusion import Obstacle, episode_obstacles, occlusion_model
from intersect.planner.kinds import KindTracker
from intersect.policies import Decision, Policy, make_policy
from intersect.policies.registry import settle
from intersect.prediction_error import PredictionError, PredictionLedger
from intersect.seeds import EpisodeSeeds
from intersect.sensor import Sensor
from intersect.sight import LineOfSight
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
    obstacles: tuple[Obstacle, ...] = ()  # an occluded junction's static occluders
    occlusion_seeds: tuple[int, int] | None = None  # (obstacles, phantoms) streams, when occluded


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


@dataclass(frozen=True)
class DecisionPoint:
    """A step at which the sensor has measured and the belief updated: a decision is due. `final`:
    the episode ends at this step (the decision is recorded, and has no effect)."""

    truth: WorldState
    observation: Observation
    belief: Belief
    events: tuple[Event, ...]

    @property
    def final(self) -> bool:
        return bool(self.events)


class EpisodeStepper:
    """THE episode loop, advanced one decision at a time: `run_episode` drives it with a policy,
    `intersect.env.IntersectionEnv` with an agent's actions. Per SUMO step: the sensor and belief
    (on decision steps), prediction scoring, the outcome check, one StepRecord to every recorder.

    `start()` returns the first DecisionPoint; `act(decision)` records the pending step with it,
    drives the world under it to the next decision point (returned) or to the episode's end (None;
    then `result` holds the outcome and every recorder has ended). Leaving the `with` block before
    the end aborts the recorders (no partial file stays) and closes the world.
    """

    def __init__(self, config: EpisodeConfig, seed: int, recorders: list[Recorder] | tuple[Recorder, ...] = (),
                 episode_id: str = "episode") -> None:
        self.config = config.validate()
        self.wall0 = time.perf_counter()
        self.episode_id = episode_id
        self.recorders = tuple(recorders)
        self.seeds = EpisodeSeeds.derive(seed)
        self.period = config.decision_period()
        self.every = int(round(self.period / config.world.step_length))
        self.occlusion_seeds: tuple[int, int] | None = None
        self.obstacles: tuple[Obstacle, ...] = ()
        sight, coast = None, 0.0
        model = occlusion_model(config)
        if model is not None:
            self.occlusion_seeds = self.seeds.occlusion()
            self.obstacles = episode_obstacles(config, self.occlusion_seeds[0])
            sight = LineOfSight(config, self.obstacles, np.random.default_rng(self.occlusion_seeds[1]))
            coast = config.occlusion.coast_sigma
        self.world = SumoWorld(config, self.seeds.sumo, self.obstacles)
        self.path = self.world.path
        self.sensor = Sensor(config.sensor, np.random.default_rng(self.seeds.sensor), sight)
        self.tracker = BeliefTracker(config.belief, config.sensor, coast)
        # the belief over each driver's kind, where the world has more than one kind
        self.kinds = KindTracker(config, self.path) if config.world.kinds.mixed else None
        self.ledger = PredictionLedger(config.belief.prediction_dt)
        self.n_decisions = 0
        self.result: EpisodeResult | None = None
        self._pending: tuple[DecisionPoint, dict[str, np.ndarray] | None, tuple[PredictionError, ...]] | None = None
        self._open = True

    def __enter__(self) -> EpisodeStepper:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        if self._open:
            self.abort()

    def start(self) -> DecisionPoint | None:
        """Hand the header to the recorders and run to the first decision point."""
        header = EpisodeHeader(self.episode_id, to_dict(self.config), self.seeds, self.path, software_versions(),
                               time.time(), self.obstacles, self.occlusion_seeds)
        for r in self.recorders:
            r.begin(header)
        return self._advance(self.world.state())

    def act(self, decision: Decision | None) -> DecisionPoint | None:
        """Record the pending decision point with `decision`; run under it to the next one (or the
        end). None: no decision at a final point (an agent is not asked once its episode ended)."""
        if self._pending is None:
            raise RuntimeError("act() without a pending decision point: the episode has ended or not started")
        point, predictions, errors = self._pending
        if decision is None and not point.final:
            raise RuntimeError("act(None) is only for the final step: the world needs an acceleration")
        self._pending = None
        index = None if decision is None else self.n_decisions
        self.n_decisions += decision is not None
        self._record(StepRecord(point.truth, point.observation, point.belief, predictions, decision, index, errors,
                                point.events))
        if point.final or decision is None:
            return self._end(point.truth, point.events)
        return self._advance(self.world.step(decision.accel), decision.accel)

    def _advance(self, truth: WorldState, accel: float = 0.0) -> DecisionPoint | None:
        """From `truth`, SUMO step by SUMO step under `accel`, to the next decision point or the end."""
        while True:
            if truth.step % self.every == 0:
                observation = self.sensor.measure(truth)
                belief = self.tracker.update(observation, self.period)
                if self.kinds is not None:
                    belief = self.kinds.update(belief, observation, self.period)
                predictions = None
                if _on_grid(truth.t, self.config.belief.prediction_dt):
                    predictions = predict_tracks(belief, self.config.belief)
                    self.ledger.add(truth.t, predictions)
                errors = self._errors(truth)
                point = DecisionPoint(truth, observation, belief, _outcome_events(self.config, self.path, truth))
                self._pending = (point, predictions, errors)
                return point
            events = _outcome_events(self.config, self.path, truth)
            self._record(StepRecord(truth, prediction_errors=self._errors(truth), events=events))
            if events:
                return self._end(truth, events)
            truth = self.world.step(accel)

    def _errors(self, truth: WorldState) -> tuple[PredictionError, ...]:
        return tuple(self.ledger.observe(truth.t, {c.id: (c.x, c.y) for c in truth.cars}))

    def _record(self, record: StepRecord) -> None:
        for r in self.recorders:
            r.on_step(record)

    def _end(self, truth: WorldState, events: tuple[Event, ...]) -> DecisionPoint | None:
        final = events[0]
        result = EpisodeResult(
            episode_id=self.episode_id, outcome=final.kind,  # type: ignore[arg-type]
            t_end=truth.t, time_to_cross=truth.t if final.kind == "success" else None,
            collision_with=final.other_id if final.kind == "collision" else None,
            steps=truth.step, decisions=self.n_decisions, wall_time=time.perf_counter() - self.wall0,
            events=events)
        self._open = False
        self.world.close()
        try:
            for r in self.recorders:
                r.end(result)
        except BaseException:  # a full disk, say: no recorder leaves a partial file behind
            for r in self.recorders:
                r.abort()
            raise
        self.result = result
        return None

    def abort(self) -> None:
        """Stop the episode before its end: the recorders abort, the world closes."""
        self._open = False
        self._pending = None
        try:
            for r in self.recorders:
                r.abort()
        finally:
            self.world.close()


def run_episode(config: EpisodeConfig, seed: int, recorders: list[Recorder] | tuple[Recorder, ...] = (),
                episode_id: str = "episode", policy: Policy | None = None) -> EpisodeResult:
    """Run one episode to success, collision or timeout, handing every step to the recorders. The
    policy is the config's (built here, in this process), unless one is given."""
    config = settle(config)
    with EpisodeStepper(config, seed, recorders, episode_id) as stepper:
        if policy is None:
            policy = make_policy(config)
        policy.reset(stepper.path, np.random.default_rng(stepper.seeds.policy))
        point = stepper.start()
        while point is not None:
            point = stepper.act(policy.decide(point.belief, point.observation))
    assert stepper.result is not None
    return stepper.result
