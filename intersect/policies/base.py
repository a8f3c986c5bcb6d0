"""The one policy interface: a belief (and the raw observation) in, an acceleration and its reasons out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from intersect.geometry import EgoPath
from intersect.state import Belief, Observation


@dataclass(frozen=True)
class Decision:
    accel: float  # m/s^2 commanded along the path
    info: dict[str, Any] = field(default_factory=dict)  # JSON-able: what the policy considered


class Policy(Protocol):
    period: float  # seconds between decisions

    def reset(self, path: EgoPath, rng: np.random.Generator) -> None: ...

    def decide(self, belief: Belief, observation: Observation) -> Decision: ...
