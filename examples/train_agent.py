"""Train a small agent on intersect's Gymnasium env, on the CPU in a few minutes, then evaluate it
with `intersect run` like any policy.

Method: the cross-entropy method (Rubinstein 1999) over the 6 weights of examples.linear_agent's
linear go/wait rule: each generation samples `population` weight vectors from a
Gaussian, scores each by its mean return (Table III's rewards) over the same `episodes` training
episodes (common random numbers: reset(seed=S) then reset(); new episodes every generation), and
refits the Gaussian to the best `elite`. No gradient, no GPU, no dependency beyond numpy and gymnasium.

    python -m examples.train_agent --out runs/agent                # ~3-5 min on one core
    intersect run --config runs/agent/agent.toml --episodes 200 --seed 2026 --out runs/agent-eval
    intersect metrics runs/agent-eval

`--record N` also records N episodes of the trained agent through the env (record_to), a run
directory for `intersect metrics`, `failures` and `view`.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from examples.linear_agent import FEATURES, choose
from intersect.config import EpisodeConfig, with_overrides
from intersect.env import IntersectionEnv

POLICY = "examples.linear_agent:LinearAgent"


def episode_return(env: IntersectionEnv, weights: np.ndarray, seed: int | None) -> float:
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(choose(weights, obs, env.config.actions))
        total += float(reward)
        done = terminated or truncated
    return total


def score(env: IntersectionEnv, weights: np.ndarray, seed: int, episodes: int) -> float:
    """Mean return over the same `episodes` episodes of run seed `seed` for every candidate."""
    return float(np.mean([episode_return(env, weights, seed if k == 0 else None) for k in range(episodes)]))


def train(config: EpisodeConfig, generations: int, population: int, elite: int, episodes: int, seed: int,
          log: bool = True) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (len(FEATURES),)
    mean, sd = np.zeros(shape), np.full(shape, 1.0)
    env = IntersectionEnv(config)
    try:
        for generation in range(generations):
            start = time.perf_counter()
            candidates = mean + sd * rng.standard_normal((population, *shape))
            episodes_seed = seed * 1000 + generation  # new traffic every generation, the same for its candidates
            scores = np.array([score(env, w, episodes_seed, episodes) for w in candidates])
            best = candidates[np.argsort(scores)[-elite:]]
            mean, sd = best.mean(axis=0), best.std(axis=0) + 0.05
            if log:
                print(f"generation {generation + 1}/{generations}: best {scores.max():8.1f}, elite mean "
                      f"{np.sort(scores)[-elite:].mean():8.1f} ({time.perf_counter() - start:.1f} s)", flush=True)
    finally:
        env.close()
    return mean


def write_agent(out: Path, config: EpisodeConfig, weights: np.ndarray) -> Path:
    """A config file `intersect run --config` takes: the policy and its weights."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "agent.toml"
    values = ", ".join(repr(round(float(w), 6)) for w in weights.ravel())
    path.write_text(f'policy = "{POLICY}"\nscenario = "{config.scenario}"\n\n[policy_config]\n'
                    f"period = {config.policy_config['period']}\nweights = [{values}]\n")
    return path


def record(path: Path, out: Path, episodes: int, seed: int) -> None:
    """The trained agent's episodes through the env, into a run directory."""
    from examples.linear_agent import LinearAgent  # noqa: F401 - importable, as the recording names it
    from intersect.config import load_toml

    config = with_overrides(EpisodeConfig(), load_toml(path))
    weights = np.asarray(config.policy_config["weights"], float)
    env = IntersectionEnv(config, record_to=out)
    try:
        for k in range(episodes):
            episode_return(env, weights, seed if k == 0 else None)
    finally:
        env.close()


def main() -> None:
    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/agent"))
    parser.add_argument("--scenario", default="left", choices=("right", "left"),
                        help="left: where going blind collides")
    parser.add_argument("--density", type=float, default=0.5, help="training traffic: denser than the paper's "
                        "0.2, so that a candidate that ignores the gaps collides within a few episodes")
    parser.add_argument("--timeout", type=float, default=20.0, help="training episodes' timeout (s): a candidate "
                        "that never goes costs 20 s of simulation, not the paper's 60")
    parser.add_argument("--generations", type=int, default=6)
    parser.add_argument("--population", type=int, default=12)
    parser.add_argument("--elite", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=12, help="training episodes per candidate")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--record", type=int, default=0, help="episodes of the trained agent to record via the env")
    args = parser.parse_args()
    train_config = with_overrides(EpisodeConfig(), {"policy": POLICY, "scenario": args.scenario,
                                                    "world.density": args.density, "world.timeout": args.timeout})
    config = with_overrides(EpisodeConfig(), {"policy": POLICY, "scenario": args.scenario})
    start = time.perf_counter()
    weights = train(train_config, args.generations, args.population, args.elite, args.episodes, args.seed)
    path = write_agent(args.out, config, weights)
    print(json.dumps({"agent": str(path), "train_seconds": round(time.perf_counter() - start, 1)}))
    if args.record:
        record(path, args.out / "env", args.record, args.seed + 1)
        print(f"recorded {args.record} episodes: intersect metrics {args.out / 'env'}")
    print(f"evaluate: intersect run --config {path} --episodes 200 --seed 2026 --out {args.out}-eval")


if __name__ == "__main__":
    main()
