"""POMCPOW over the reactive driver model as a policy (beyond the paper): a fresh tree per decision."""

from __future__ import annotations

import time

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.interrupts import compiled_decision
from intersect.planner.budget import Budget
from intersect.planner.hidden import HiddenCars, occluded_belief, with_hidden
from intersect.planner.model.dynamics import step_ego
from intersect.planner.pomcpow_search import RootEstimate, rest_and_cruise, root_estimate, search
from intersect.planner.traffic import (
    ABSENT,
    BLIND,
    BODY_X,
    CAR_SIZE,
    CLEAR,
    COS,
    KIND,
    LENGTH,
    P_BLIND,
    P_DISTRACTED,
    SIN,
    V0,
    A,
    RootBelief,
    Scene,
    U,
    V,
    belief_lane_states,
    drive,
    ego_pose,
    hits,
    move_cars,
    scene_of,
    time_to_path,
)
from intersect.policies.base import Decision
from intersect.policies.pomcp import SEED_BOUND, TreeSearchPolicy
from intersect.sight import imagined_belief
from intersect.state import Belief, Observation, Visibility


def root_of(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int,
            queries: int | None = None, hidden: HiddenCars | None = None) -> RootEstimate:
    """The root estimate POMCPOW builds from this belief (deterministic given the seed)."""
    return search_belief(belief, path, config, seed, queries, hidden)[0]


@compiled_decision
def search_belief(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int,
                  queries: int | None = None,
                  hidden: HiddenCars | None = None) -> tuple[RootEstimate, Scene, np.ndarray, np.ndarray]:
    """The root estimate, the decision's scene, the tracks' along-lane means and their covariances'
    factors; with `hidden`, the particles also hold the cars nobody has seen (intersect.planner.hidden)."""
    p, drivers = config.pomcpow, config.pomcpow.drivers
    tracks = len(belief.tracks)
    if hidden is not None:
        belief = occluded_belief(belief, hidden, config)
    scene = scene_of(belief, path, config)
    means, factors = belief_lane_states(belief)
    if hidden is not None:
        scene = with_hidden(scene, hidden, tracks, means, config.world.lane_width / 2)
    budget = Budget(p.queries if queries is None else queries, p.depth, p.exploration, p.obs_k,
                    p.obs_alpha, seed)
    rest, cruise = rest_and_cruise(scene.actions[:, 0], scene.actions[:, 1])
    desired = np.array([drivers.desired_speed, drivers.desired_speed_dev])
    root = RootBelief(means, factors, desired, float(belief.ego.s), float(belief.ego.speed))
    tree, particles = search(scene, root, budget, rest, cruise)
    return (root_estimate(tree, particles, scene, root.ego_v, rest, cruise), scene, means[:tracks],
            factors[:tracks])


@compiled_decision
def entry_time(scene: Scene, means: np.ndarray, ego_s: float) -> float:
    """The courtesy rule's measure: the least time of a car whose lane the ego's path enters to
    the line through the ego's front, at the belief's mean position and speed (a car already
    across that line and leaving it holds nobody up)."""
    cars = np.zeros((means.shape[0], CAR_SIZE))
    cars[:, :3] = means
    return float(time_to_path(scene, cars, ego_s, False))


MAX_CROSSING_STEPS = 400  # planner steps (100 s): far beyond any crossing at full acceleration
BAND = 2.0  # standard deviations: each doubted driver at its mean and at either end of this band
LOOK = 0.5  # s: a driver who has not seen the ego reacts to it at its next look (SUMO's action step)


def doubted_drivers(scene: Scene) -> np.ndarray:
    """Per car: may its driver not yield (a kind posterior not all on yielding)?"""
    return scene.cars[:, P_BLIND] + scene.cars[:, P_DISTRACTED] > 0.0


@compiled_decision
def crosses_in_one(scene: Scene, means: np.ndarray, factors: np.ndarray, ego_s: float, ego_v: float,
                   desired_speed: float) -> bool:
    """The crossing-in-one rule's test: does the ego, accelerating at its hardest from here, get
    through the junction in the model and clear of every driver who may not yield, with each such
    driver unseeing (`clear_through`) at its belief's mean position and speed and at BAND standard
    deviations of both ahead and behind? Drivers known to yield do as the model says; no noise."""
    quiet = scene._replace(accel_noise=0.0)
    cars = np.zeros((len(scene.cars), CAR_SIZE))
    cars[:, U] = ABSENT  # hidden-car slots: nobody there
    n = len(means)
    cars[:n, :3] = means
    cars[:n, V0] = np.maximum(means[:, 1], desired_speed)
    doubted = doubted_drivers(scene)
    doubted[n:] = False
    cars[doubted, KIND] = BLIND
    sd = np.sqrt((factors[:, :2, :] ** 2).sum(axis=2))  # (n, 2): sd of u and of v
    for sign in (0.0, 1.0, -1.0):
        trial = cars.copy()
        trial[:n][doubted[:n], U] += sign * BAND * sd[doubted[:n], 0]
        trial[:n][doubted[:n], V] = np.maximum(trial[:n][doubted[:n], V] + sign * BAND * sd[doubted[:n], 1], 0.0)
        if not clear_through(quiet, trial, doubted, ego_s, ego_v):
            return False
    return True


def clear_through(scene: Scene, cars: np.ndarray, doubted: np.ndarray, ego_s: float, ego_v: float) -> bool:
    """Does the ego, accelerating at its hardest, cross the junction without touching any car and
    then get clear of the doubted drivers behind it in the lane it merges into, while those drivers
    do not see it at all (neither on the junction nor as a leader once it has merged: SUMO's blind
    drivers brake for a merged ego only once it is on their own lane, late)?"""
    accel = scene.actions[scene.rollout_accelerate, 0]
    h = scene.dt / scene.substeps
    merging = doubted & (scene.cars[:, CLEAR] == np.inf)  # the ego's body stays in their lane
    s, v = ego_s, ego_v
    for _ in range(MAX_CROSSING_STEPS):
        drive(scene, cars, s, v)
        unseeing = cars.copy()
        drive(scene, unseeing, scene.s0, 0.0)  # the ego at its path's start: in nobody's way
        cars[doubted, A] = unseeing[doubted, A]
        for _ in range(scene.substeps):
            s, v = step_ego(s, v, accel, h, scene.v_max)
            move_cars(cars, h)
            if hits(scene, cars if s < scene.s_cross else behind(scene, cars, merging, s), s):
                return False
        if s >= scene.s_cross and ahead_of_their_stopping(scene, cars, merging, s, v):
            return True
    return False


def ego_along(scene: Scene, i: int, ego_s: float) -> float:
    """The along-lane coordinate of the ego's body centre in car i's lane."""
    x, y, _, _ = ego_pose(scene, ego_s, BODY_X)
    return x * scene.cars[i, COS] + y * scene.cars[i, SIN]


def behind(scene: Scene, cars: np.ndarray, merging: np.ndarray, ego_s: float) -> np.ndarray:
    """The cars with every one but the merging lane's doubted drivers behind the ego taken out:
    past the junction's exit what lies ahead of the ego is the search's to handle."""
    out = cars.copy()
    for i in range(len(cars)):
        if not (merging[i] and cars[i, U] < ego_along(scene, i, ego_s)):
            out[i, U] = ABSENT
    return out


def ahead_of_their_stopping(scene: Scene, cars: np.ndarray, merging: np.ndarray, ego_s: float,
                            ego_v: float) -> bool:
    """Is the ego ahead of every doubted driver behind it in its lane by that driver's stopping
    gap: the minimum gap, what the driver closes in before its next look, and what it closes in
    shedding its excess over the ego's speed at the model's `max_decel`? From there a driver who
    sees the ego only once it is its leader still falls in behind it, the ego going on as in the test."""
    for i in np.flatnonzero(merging):
        centre = ego_along(scene, i, ego_s)
        if cars[i, U] >= centre:
            continue  # ahead of the ego
        gap = centre - 0.5 * scene.ego_length - cars[i, U] - 0.5 * scene.cars[i, LENGTH]
        v = cars[i, V]
        closing = max(v - ego_v, 0.0)
        needed = scene.idm_min_gap + closing * LOOK + closing * closing / (2.0 * scene.max_decel)
        if gap < needed:
            return False
    return True


def plan(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int,
         hidden: HiddenCars | None = None) -> Decision:
    """One decision: argmax-Q root action (before the junction, no acceleration while a seen car
    is nearer in time than `pomcpow.entry_gap`); re-planning with the recorded seed reproduces it."""
    if not 0 <= seed < SEED_BOUND:
        raise ValueError(f"planner seed {seed} must lie in [0, 2**32)")
    start = time.perf_counter()
    root, scene, means, factors = search_belief(belief, path, config, seed, hidden=hidden)
    plan_ms = (time.perf_counter() - start) * 1e3
    accelerations = np.asarray(config.actions, float)
    before_junction = belief.ego.s <= path.s_entry
    gap = config.pomcpow.entry_gap
    nearest = np.inf  # s: the courtesy rule's entry_time (inf where the rule is off or does not apply)
    if gap > 0.0 and before_junction:
        nearest = entry_time(scene, means, float(belief.ego.s))
    held = nearest < gap
    # Crossing in one: while some driver may not yield, the ego enters only where the model sees
    # it through the junction and clear of those drivers, and once in, goes on while it does, so
    # that it never waits in a lane whose driver may not stop for it.
    doubted = bool(doubted_drivers(scene)[:len(means)].any())
    on_junction = not before_junction and belief.ego.s < path.s_exit
    clear = doubted and crosses_in_one(scene, means, factors, float(belief.ego.s), float(belief.ego.speed),
                                       config.pomcpow.drivers.desired_speed)
    allowed = None
    if held or doubted and before_junction and not clear:
        allowed = accelerations <= 0.0
    elif doubted and on_junction and clear:
        allowed = accelerations == accelerations.max()
    best = root.best_action(accelerations, config.pomcpow.tie_margin, config.pomcpow.tie_tolerance,
                            before_junction, allowed)
    info = {
        "q": [float(q) for q in root.q],
        "n": [int(n) for n in root.n],
        "q_se": [float(s) if np.isfinite(s) else None for s in root.se],
        "canonical": [int(c) for c in root.canonical],
        "nodes": root.nodes,
        "particles": root.particles,
        "max_depth": root.max_depth,
        "plan_ms": plan_ms,
        "planner_seed": int(seed),
        "action_index": best,
    }
    if gap > 0.0:
        info["entry_time"] = nearest if np.isfinite(nearest) else None
        info["entry_held"] = bool(held)
    if doubted:
        info["crossing_clear"] = clear
    if hidden is not None:
        info["hidden_slots"] = len(scene.cars) - len(means)
    return Decision(accel=float(config.actions[best]), info=info)


class PomcpowPolicy(TreeSearchPolicy):
    """POMCPOW with the reactive driver model, deciding every `planner.period` seconds; on an
    occluded junction it also plans over the cars it imagines behind the obstacles
    (`occlusion.planner_phantoms`, intersect.sight.imagined_belief)."""

    plan = staticmethod(plan)

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        if self.path is None or self.rng is None:
            raise RuntimeError("PomcpowPolicy.reset(path, rng) must be called before decide()")
        seed = int(self.rng.integers(0, SEED_BOUND))
        return plan_seen(belief, observation.visibility, self.path, self.config, seed)


def plan_seen(belief: Belief, visibility: Visibility | None, path: EgoPath, config: EpisodeConfig,
              seed: int) -> Decision:
    """One decision given what the sensor could see (None: an open junction): over the belief
    alone, or with the cars `occlusion.planner_phantoms` imagines behind the obstacles. Re-planning a
    recorded decision from its recorded belief and /visibility (and the header's obstacles) gives
    the recorded action and Q."""
    if visibility is not None and config.occlusion.planner_phantoms == "particles":
        return plan(belief, path, config, seed, HiddenCars.of(visibility, config))
    imagined = imagined_belief(belief, visibility, config)
    decision = plan(imagined, path, config, seed)
    if imagined is not belief:
        decision.info["phantoms"] = len(imagined.tracks) - len(belief.tracks)
    return decision
