"""The T-junction as a Gymnasium environment, stepped by the one episode loop (EpisodeStepper) that
`run_episode` drives: an agent's episodes are the same episodes, and can be recorded like any run.

- observation: a fixed-size float32 vector (`feature_names`): the ego's progress and speed, then
  the `cars` nearest measured cars (present flag, position relative to the ego, velocity), and,
  with `belief=True`, each such car's IMM track (mean position and velocity, position spread,
  probability of the CA model). `encode` is the same function for a policy (examples/train_agent.py).
- action: `Discrete(len(config.actions))`, one acceleration each, held for the decision period
  (the config's policy's: `agent`'s `policy_config.period`, 0.25 s, by default).
- reward (Table III): the action's cost every step, plus the collision penalty or the crossing
  reward when the episode ends so; `terminated` on collision or success, `truncated` on timeout.
- `reset(seed=S)` starts episode 0 of run seed S, and each `reset()` without a seed the next one:
  the episodes of `intersect run --seed S` (bit for bit, the same SUMO, sensor and policy seeds).
- `recording=` takes where the episodes are written: each episode's recorders come from it, and it
  is told when one finishes. `recordings.runner.stream.EpisodeStream(DIR, config)` writes a run
  directory (.mcap, .rrd, manifest) for `intersect metrics`, `failures`, `view`; the env itself
  imports nothing of the recording layer.
"""

from __future__ import annotations

import numbers
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from intersect.config import EpisodeConfig
from intersect.episode import DecisionPoint, EpisodeStepper, Event, Recorder
from intersect.geometry import EgoPath
from intersect.planner.model import action_costs
from intersect.policies import Decision
from intersect.policies.registry import PolicyError, checked_decision, settle
from intersect.seeds import MAX_SEED, episode_seed
from intersect.state import Belief, Observation

OBS_BOUND = 1e4  # every feature is clipped to [-OBS_BOUND, OBS_BOUND]
MAX_CARS = 100  # nearest cars an observation may hold
EGO_FEATURES = ("s", "speed", "to_exit")  # m along the path past the stop line, m/s, m to the junction's exit
CAR_FEATURES = ("present", "dx", "dy", "vx", "vy")  # relative to the ego, world frame (x east, y north)
TRACK_FEATURES = ("mean_dx", "mean_dy", "mean_vx", "mean_vy", "sigma_p", "mu_ca")


def feature_names(cars: int = 6, belief: bool = False) -> list[str]:
    per_car = CAR_FEATURES + (TRACK_FEATURES if belief else ())
    return [*EGO_FEATURES, *(f"car{i}.{name}" for i in range(cars) for name in per_car)]


def encode(belief: Belief, observation: Observation, path: EgoPath, cars: int = 6,
           with_belief: bool = False) -> np.ndarray:
    """The observation vector of one decision (the env's, and a policy's that learnt on it)."""
    ego = observation.ego
    nearest = sorted(observation.measurements, key=lambda m: (m.x - ego.x) ** 2 + (m.y - ego.y) ** 2)[:cars]
    tracks = {t.id: t for t in belief.tracks}
    width = len(CAR_FEATURES) + (len(TRACK_FEATURES) if with_belief else 0)
    out = np.zeros(len(EGO_FEATURES) + cars * width)
    out[:3] = (ego.s, ego.speed, path.s_exit - ego.s)
    for i, m in enumerate(nearest):
        at = len(EGO_FEATURES) + i * width
        out[at:at + 5] = (1.0, m.x - ego.x, m.y - ego.y, m.speed * np.cos(m.heading), m.speed * np.sin(m.heading))
        track = tracks.get(m.id)
        if with_belief and track is not None:
            x, vx, _, y, vy, _ = track.mean
            spread = float(np.sqrt(max(track.cov[0, 0] + track.cov[3, 3], 0.0)))
            out[at + 5:at + 11] = (x - ego.x, y - ego.y, vx, vy, spread, track.mu[1])
    return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)


class EpisodeSink(Protocol):
    """Where an env's episodes are recorded (recordings.runner.stream.EpisodeStream is one)."""

    config: EpisodeConfig  # the (settled) config its episodes are recorded under

    def recorders(self, run_seed: int, seed: int) -> tuple[str, list[Recorder]]:
        """The next episode's id and recorders (its seed `seed`, of the run seed `run_seed`)."""
        ...

    def finished(self) -> object:
        """The current episode ended: its recorders have written it."""
        ...

    def close(self) -> None: ...


class IntersectionEnv(gym.Env):
    """The paper's POMDP as a Gymnasium env (see the module's docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, config: EpisodeConfig | None = None, *, cars: int = 6, belief: bool = False,
                 recording: EpisodeSink | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: IntersectionEnv renders nothing itself; record with "
                             "recording=EpisodeStream(DIR, config) and look with `intersect view`")
        if isinstance(cars, bool) or not isinstance(cars, numbers.Integral) or not 0 <= cars <= MAX_CARS:
            raise ValueError(f"cars={cars!r}: the nearest cars observed: an integer from 0 to {MAX_CARS}")
        if config is None:
            config = recording.config if recording is not None else EpisodeConfig(policy="agent")
        self.config = settle(config)
        if recording is not None and settle(recording.config) != self.config:
            raise ValueError("the recording's config is not the env's: give both the same config")
        self.cars, self.with_belief = int(cars), belief
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(self.config.actions))
        size = len(feature_names(cars, belief))
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (size,), np.float32)
        self.costs = action_costs(self.config)
        self.stream = recording
        self.run_seed: int | None = None
        self.index = -1
        self.stepper: EpisodeStepper | None = None
        self.point: DecisionPoint | None = None  # the decision point the agent is to act at
        self.last: tuple[Belief, Observation] | None = None
        self.path: EgoPath | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral)
                                 or not 0 <= seed <= MAX_SEED):
            raise ValueError(f"seed={seed!r}: give an integer from 0 to {MAX_SEED} (2^63 - 1), as `run` takes")
        super().reset(seed=seed)
        self._close_episode()
        if seed is not None:
            self.run_seed, self.index = int(seed), 0
        else:
            if self.run_seed is None:
                self.run_seed = int(self.np_random.integers(0, 2**63 - 1))
            self.index += 1
        seed_here = episode_seed(self.run_seed, self.index)
        episode_id, recorders = (f"ep-{self.index:05d}", []) if self.stream is None \
            else self.stream.recorders(self.run_seed, seed_here)
        self.stepper = EpisodeStepper(self.config, seed_here, recorders, episode_id)
        self.path = self.stepper.path
        self.point = self.stepper.start()
        assert self.point is not None  # step 0 is a decision step
        info = {**self._info(self.point), "seeds": self.stepper.seeds.to_dict(), "episode_id": episode_id}
        return self._observe(self.point.belief, self.point.observation), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        index = int(action)
        return self._act(Decision(float(self.config.actions[index]), {"action_index": index}), self.costs[index])

    def step_decision(self, decision: Decision) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """`step` with a whole Decision (any acceleration, the policy's own info), as a policy
        stepping the env gives it; its cost is the nearest action's. ValueError for a decision a
        recording cannot hold (a NaN or non-numeric acceleration, info not a dict)."""
        try:
            decision = checked_decision("step_decision", decision)
        except PolicyError as err:
            raise ValueError(str(err)) from None
        nearest = int(np.argmin(np.abs(np.asarray(self.config.actions) - decision.accel)))
        return self._act(decision, self.costs[nearest])

    def _act(self, decision: Decision, cost: float) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.stepper is None or self.point is None or self.point.final:
            raise RuntimeError("step() needs an episode in progress: call reset()")
        point = self.stepper.act(decision)
        if point is not None and not point.final:
            self.point = point
            return self._observe(point.belief, point.observation), float(cost), False, False, self._info(point)
        if point is not None:  # ends on a decision step: its decision is `finish`'s to record
            self.point, events, belief, observation = point, point.events, point.belief, point.observation
        else:
            assert self.stepper.result is not None and self.last is not None
            events, (belief, observation) = self.stepper.result.events, self.last
            self._done()
        reward, terminated, truncated = self._outcome(events, cost)
        info = {"outcome": events[0].kind, "decision_pending": point is not None}
        return self._observe(belief, observation), reward, terminated, truncated, info

    def _outcome(self, events: tuple[Event, ...], cost: float) -> tuple[float, bool, bool]:
        kind = events[0].kind
        bonus = {"collision": self.config.reward.collision, "success": self.config.reward.crossing}.get(kind, 0.0)
        return float(cost + bonus), kind != "timeout", kind == "timeout"

    def finish(self, decision: Decision | None = None) -> None:
        """End an episode that ended on a decision step: its last step is recorded with `decision`
        (what a policy decided there: `run_episode` asks its policy at every decision step, the
        last included) or without one (what reset() and close() do)."""
        if self.stepper is not None and self.point is not None and self.point.final:
            self.stepper.act(decision)
            self._done()

    def _done(self) -> None:
        if self.stream is not None:
            self.stream.finished()
        self.stepper, self.point = None, None

    def _close_episode(self) -> None:
        self.finish()
        if self.stepper is not None:  # left before its end: nothing of it is kept
            self.stepper.abort()
            self.stepper, self.point = None, None

    def _observe(self, belief: Belief, observation: Observation) -> np.ndarray:
        self.last = (belief, observation)
        assert self.path is not None
        return encode(belief, observation, self.path, self.cars, self.with_belief)

    def _info(self, point: DecisionPoint) -> dict[str, Any]:
        return {"t": point.truth.t}

    @property
    def belief(self) -> Belief | None:
        """The IMM belief behind the latest observation (what a policy stepping the env decides on)."""
        return None if self.last is None else self.last[0]

    @property
    def observation(self) -> Observation | None:
        """The latest measurements, as a policy receives them."""
        return None if self.last is None else self.last[1]

    def close(self) -> None:
        self._close_episode()
        if self.stream is not None:
            self.stream.close()
            self.stream = None
        super().close()


gym.register(id="intersect/Intersection-v0", entry_point="intersect.env:IntersectionEnv")
