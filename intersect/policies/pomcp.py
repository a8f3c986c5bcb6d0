"""The paper's POMCP planner as a policy: a fresh tree from the current belief at every decision."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.interrupts import compiled_decision
from intersect.planner.budget import Budget
from intersect.planner.model import model_of, root_belief_of
from intersect.planner.pomcp_search import SearchTree, run_search
from intersect.policies.base import Decision
from intersect.sight import imagined_belief
from intersect.state import Belief, Observation

SEED_BOUND = 2**32  # numba's generator (pomcpow's) takes a 32-bit seed; pomcp's seeds keep the same range


@compiled_decision
def search_tree(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int,
                queries: int | None = None) -> SearchTree:
    """The whole tree POMCP builds from this belief (for tests and analysis)."""
    p = config.planner
    budget = Budget(p.queries if queries is None else queries, p.depth, p.exploration, p.pw_k, p.pw_alpha, seed)
    return run_search(model_of(belief, path, config), root_belief_of(belief), budget)


def plan(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int) -> Decision:
    """Plan one decision: argmax-Q root action of a tree built from (belief, config, seed) alone.

    Re-planning a recorded decision with its recorded `planner_seed` gives the identical action,
    Q and N (the search is deterministic given its inputs and seed).
    """
    if not 0 <= seed < SEED_BOUND:
        raise ValueError(f"planner seed {seed} must lie in [0, 2**32)")
    start = time.perf_counter()
    tree = search_tree(belief, path, config, seed)
    plan_ms = (time.perf_counter() - start) * 1e3
    best = tree.best_action()
    return Decision(accel=float(config.actions[best]), info={
        "q": [float(q) for q in tree.root_q],
        "n": [int(n) for n in tree.root_n],
        "nodes": tree.nodes,
        "max_depth": tree.max_depth,
        "plan_ms": plan_ms,
        "planner_seed": int(seed),
        "action_index": best,
    })


class TreeSearchPolicy:
    """A planner that builds a fresh tree from the belief every `planner.period` seconds; `plan`
    (belief, path, config, seed) -> Decision is its decision, seeded from the episode's policy
    stream."""

    plan: Callable[[Belief, EgoPath, EpisodeConfig, int], Decision]

    def __init__(self, config: EpisodeConfig) -> None:
        self.config = config
        self.period = config.planner.period
        self.path: EgoPath | None = None
        self.rng: np.random.Generator | None = None

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        self.path = path
        self.rng = rng

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        if self.path is None or self.rng is None:
            raise RuntimeError(f"{type(self).__name__}.reset(path, rng) must be called before decide()")
        seed = int(self.rng.integers(0, SEED_BOUND))
        return type(self).plan(belief, self.path, self.config, seed)


class PomcpPolicy(TreeSearchPolicy):
    """POMCP with progressive widening (Table II) deciding every `planner.period` seconds; on an
    occluded junction it also plans over the cars imagined behind the obstacles: the occlusion
    edges' cars (`occlusion.planner_phantoms = "edge"`) or this decision's draw from the birth
    model, shared by every particle (any other setting but "none"; intersect.sight.imagined_belief)."""

    plan = staticmethod(plan)

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        return super().decide(imagined_belief(belief, observation.visibility, self.config), observation)
