"""The policy `agent`: decisions that come from outside, through `intersect.env.IntersectionEnv.step`
(a Gymnasium agent's). Its recordings say so; `intersect run` cannot run it, and `intersect
reproduce` replays its recorded decisions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.limits import positive
from intersect.policies.base import Decision
from intersect.policies.registry import PolicyError
from intersect.state import Belief, Observation

NOT_RUNNABLE = ("policy 'agent' stands for a Gymnasium agent acting through intersect.env.IntersectionEnv: "
                "`intersect run` cannot run it; give your agent as a policy (package.module:Name, docs/policies.md)")


class AgentPolicy:
    """Stands for the agent stepping the env; asked to decide by itself, it refuses."""

    @dataclass(frozen=True)
    class Config:
        period: float = 0.25  # s between the agent's decisions: the paper's planning step

    limits = {"period": positive(10.0, "s")}

    def __init__(self, config: EpisodeConfig) -> None:
        self.period = float(config.policy_config["period"])

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None:
        pass

    def decide(self, belief: Belief, observation: Observation) -> Decision:
        raise PolicyError(NOT_RUNNABLE)
