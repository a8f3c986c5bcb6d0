"""The belief over each driver's kind (beyond the paper; docs/drivers.md).

Which driver yields to the ego is an internal state the sensor does not see (the paper's premise,
Section III). Each track carries Pr(kind) over config.KINDS, its prior the world's configured mix
(`world.kinds`), updated at every decision by Bayes on the car's measured acceleration,

    Pr(k | a) ∝ Pr(k) N(a; a_k, s^2),    a = (v_now - v_before) / dt,

against what each kind would have done over that step given where the ego was (a_k, from the
`pomcpow` planner's own driver model, intersect.planner.traffic, without its noise): a yielding
driver follows its leader and brakes for the ego on the junction; a blind one only follows its
leader (and the ego where it drives ahead of it in its lane); a distracted one is, at each look,
blind with probability `world.kinds.distracted_ignore`, so its density is the mixture of the two.
s^2 = belief.kind_sigma_a^2 (the driver model's miss) + 2 sigma_v^2 / dt^2 (the two speed
measurements' noise). A step counts only while the kinds can differ: the ego on the junction and
still in the car's lane when the car, going on, would reach its path, the car able to stop short
of it and not yet creeping (traffic.kind_accelerations), and only once that has held for
`world.idm.reaction_time` seconds (a driver reacts on its next look); at other times the posterior
does not move. The likelihood has a share of wide tails (OUTLIER), so that no one step decides,
and after each update a share `belief.kind_forgetting` of the posterior returns to the prior, so
that no run of the model's misses makes a kind certain for good.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from intersect.config import KINDS, EpisodeConfig
from intersect.geometry import EgoPath
from intersect.planner.traffic import CAR_SIZE, V0, belief_lane_states, kind_accelerations, scene_of
from intersect.state import Belief, Observation

YIELDING, BLIND, DISTRACTED = (KINDS.index(k) for k in ("yielding", "blind", "distracted"))
OUTLIER = 0.1  # the likelihood's share of surprises
CRUISING = 0.3  # m/s^2: a car whose estimated acceleration is below this cruises at its own speed


def kind_likelihoods(accel: float, expected: np.ndarray, sd: float, distracted_ignore: float) -> np.ndarray:
    """N(accel; a_k, sd^2) per kind of KINDS, from expected = (a_yielding, a_blind, ...), each with an
    OUTLIER share of a density three times as wide (what the driver model does not foresee: a
    reaction a SUMO action step late, a release as the ego clears), so that no one step decides."""
    z = (accel - np.asarray(expected[:2], float)) / sd
    dens = ((1.0 - OUTLIER) * np.exp(-0.5 * z**2) + OUTLIER / 3.0 * np.exp(-0.5 * (z / 3.0) ** 2)) / sd
    out = np.empty(len(KINDS))
    out[YIELDING], out[BLIND] = dens[0], dens[1]
    out[DISTRACTED] = (1.0 - distracted_ignore) * dens[0] + distracted_ignore * dens[1]
    return out


def bayes_step(posterior: np.ndarray, likelihoods: np.ndarray, prior: np.ndarray, forgetting: float) -> np.ndarray:
    """One update: posterior times likelihoods, normalised, then `forgetting` of it back to the prior."""
    joint = posterior * likelihoods
    total = float(joint.sum())
    updated = joint / total if total > 0.0 and math.isfinite(total) else posterior
    return (1.0 - forgetting) * updated + forgetting * prior


def expected_accelerations(belief: Belief, path: EgoPath, config: EpisodeConfig) -> np.ndarray:
    """(tracks, 3): each driver's acceleration over the coming step as a yielding and as a blind
    driver of the planner's model, at the belief's mean state, the ego where it is now, and whether
    that step tells the kinds apart (traffic.kind_accelerations)."""
    if not belief.tracks:
        return np.zeros((0, 3))
    scene = scene_of(belief, path, config)
    scene = scene._replace(accel_noise=0.0)
    means, _ = belief_lane_states(belief)
    cars = np.zeros((len(belief.tracks), CAR_SIZE))
    cars[:, :3] = means
    cars[:, 1] = np.maximum(cars[:, 1], 0.0)
    desired = config.pomcpow.drivers.desired_speed
    cruising = np.abs(means[:, 2]) < CRUISING  # [u, v, a] along the lane
    cars[:, V0] = np.where(cruising, np.maximum(cars[:, 1], 0.5), np.maximum(desired, cars[:, 1]))
    return kind_accelerations(scene, cars, float(belief.ego.s), float(belief.ego.speed))


class KindTracker:
    """The kind posterior of every track, updated at each decision after the IMM's update."""

    def __init__(self, config: EpisodeConfig, path: EgoPath) -> None:
        self.config = config
        self.path = path
        self.prior = np.asarray(config.world.kinds.shares(), float)
        self._posterior: dict[str, np.ndarray] = {}
        self._expected: dict[str, tuple[float, np.ndarray]] = {}  # id -> (speed measured, (a_y, a_b, told)) last time
        self._apart_since: dict[str, float] = {}  # id -> since when the kinds have differed for its car

    def update(self, belief: Belief, observation: Observation, dt: float) -> Belief:
        """The belief with each track's kind posterior, updated on what its car did since the last call."""
        speeds = {m.id: m.speed for m in observation.measurements}
        b, kinds = self.config.belief, self.config.world.kinds
        sd = math.hypot(b.kind_sigma_a, math.sqrt(2.0) * self.config.sensor.sigma_v / dt) if dt > 0 else math.inf
        posterior: dict[str, np.ndarray] = {}
        for track in belief.tracks:
            p = self._posterior.get(track.id, self.prior)
            before = self._expected.get(track.id)
            since = self._apart_since.get(track.id, math.inf)
            told = belief.t - dt - since >= self.config.world.idm.reaction_time - 1e-9
            if before is not None and track.id in speeds and math.isfinite(sd) and told:
                accel = (speeds[track.id] - before[0]) / dt
                p = bayes_step(p, kind_likelihoods(accel, before[1], sd, kinds.distracted_ignore), self.prior,
                               b.kind_forgetting)
            posterior[track.id] = p
        self._posterior = posterior
        expected = expected_accelerations(belief, self.path, self.config)
        self._expected = {t.id: (speeds[t.id], expected[i]) for i, t in enumerate(belief.tracks) if t.id in speeds}
        self._apart_since = {t.id: self._apart_since.get(t.id, belief.t) for i, t in enumerate(belief.tracks)
                             if expected[i, 2] > 0.0}
        return replace(belief, tracks=tuple(replace(t, kinds=posterior[t.id].copy()) for t in belief.tracks))
