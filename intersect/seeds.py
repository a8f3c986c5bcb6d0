"""Every source of randomness comes from the run's seed: run seed -> episode seed -> streams."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

MAX_SEED = 2**63 - 1  # run and experiment seeds: 0 to this


def episode_seed(run_seed: int, index: int) -> int:
    """The seed of episode `index` of a run; independent of workers and completion order."""
    return int(np.random.SeedSequence([run_seed, index]).generate_state(1, np.uint64)[0] >> 1)


@dataclass(frozen=True)
class EpisodeSeeds:
    episode: int
    sumo: int  # SUMO's --seed
    sensor: int  # measurement noise stream
    policy: int  # the policy's stream (random actions, planner seeds)

    @staticmethod
    def derive(seed: int) -> EpisodeSeeds:
        sumo, sensor, policy = np.random.SeedSequence(seed).generate_state(3, np.uint32)
        return EpisodeSeeds(seed, int(sumo) % 2**31, int(sensor), int(policy))

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    def occlusion(self) -> tuple[int, int]:
        """The streams of an occluded junction: its obstacles, and the hidden cars the belief imagines.
        The next words of the episode's own sequence, so the three above are unchanged (and recorded
        with the obstacles, in the episode's header, only when there are obstacles)."""
        words = np.random.SeedSequence(self.episode).generate_state(5, np.uint32)
        return int(words[3]), int(words[4])
