"""POMCPOW over the reactive driver model as a policy (beyond the paper): a fresh tree per decision."""

from __future__ import annotations

import time

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.interrupts import compiled_decision
from intersect.planner.budget import Budget
from intersect.planner.hidden import HiddenCars, occluded_belief, with_hidden
from intersect.planner.pomcpow_search import RootEstimate, rest_and_cruise, root_estimate, search
from intersect.planner.traffic import CAR_SIZE, RootBelief, Scene, belief_lane_states, scene_of, time_to_path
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
                  hidden: HiddenCars | None = None) -> tuple[RootEstimate, Scene, np.ndarray]:
    """The root estimate, the decision's scene and the tracks' along-lane means; with `hidden`,
    the particles also hold the cars nobody has seen (intersect.planner.hidden)."""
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
    return root_estimate(tree, particles, scene, root.ego_v, rest, cruise), scene, means[:tracks]


@compiled_decision
def entry_time(scene: Scene, means: np.ndarray, ego_s: float) -> float:
    """The courtesy rule's measure: the least time of a car whose lane the ego's path enters to
    the line through the ego's front, at the belief's mean position and speed (a car already
    across that line and leaving it holds nobody up)."""
    cars = np.zeros((means.shape[0], CAR_SIZE))
    cars[:, :3] = means
    return float(time_to_path(scene, cars, ego_s, False))


def plan(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int,
         hidden: HiddenCars | None = None) -> Decision:
    """One decision: argmax-Q root action (before the junction, no acceleration while a seen car
    is nearer in time than `pomcpow.entry_gap`); re-planning with the recorded seed reproduces it."""
    if not 0 <= seed < SEED_BOUND:
        raise ValueError(f"planner seed {seed} must lie in [0, 2**32)")
    start = time.perf_counter()
    root, scene, means = search_belief(belief, path, config, seed, hidden=hidden)
    plan_ms = (time.perf_counter() - start) * 1e3
    accelerations = np.asarray(config.actions, float)
    before_junction = belief.ego.s <= path.s_entry
    gap = config.pomcpow.entry_gap
    nearest = np.inf  # s: the courtesy rule's entry_time (inf where the rule is off or does not apply)
    if gap > 0.0 and before_junction:
        nearest = entry_time(scene, means, float(belief.ego.s))
    allowed = accelerations <= 0.0 if nearest < gap else None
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
        info["entry_held"] = allowed is not None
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
