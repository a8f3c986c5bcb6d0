"""Train a small agent on intersect's Gymnasium env, on the CPU in a few minutes, then evaluate it
with `intersect run` like any policy.

Method: the cross-entropy method (Rubinstein 1999) over the weights of examples.linear_agent's
gap-acceptance rule. Each generation samples `population` weight vectors from a Gaussian (scaled to
unit length: the rule depends on their direction only), scores each by its mean return (Table III's
rewards, unchanged) on one fixed set of training episodes (common random numbers: the same episodes
for every candidate and every generation), and refits the Gaussian to the best `elite`. It returns
the best candidate it scored. No gradient, no GPU, no dependency beyond numpy and gymnasium.

Two things make that affordable and its scores worth comparing:

- The rule only chooses WHEN to leave the stop line (it never brakes after), and until then the ego
  holds at rest, so every rule sees the same observations there: each training episode is driven
  once holding (the features at every decision), and once per decision some candidate first goes
  at (the return), reset to its seed: the env replays an episode bit for bit. A candidate's score
  is then a lookup, and a generation costs only the rollouts of decisions no candidate chose before.
- The training episodes are stratified. Going blind collides in only a few percent of the paper's
  episodes (density 0.2), so a dozen random episodes often hold none, and then "always go" scores
  best. The script first drives `screen` episodes blind (cheap: they end within 5 s), keeps those
  where going blind collides (up to half of `episodes`) and a random sample of the others, and
  weighs each stratum by its share of the screened episodes: the score is an unbiased estimate of
  the mean return over all screened episodes, with the rare dangerous ones always in it.

    python -m examples.train_agent --out runs/agent                # a few minutes on one core
    intersect run --config runs/agent/agent.toml --episodes 100 --seed 2026 --out runs/agent-eval
    intersect metrics runs/agent-eval

Training episodes are episode 0 of run seeds 10000 * seed + k (k < screen); `intersect run --seed
2026` evaluates on other episodes. `--record N` also records N episodes of the trained agent through
the env (`recording=EpisodeStream(DIR, config)`), a run directory for `intersect metrics`,
`failures` and `view`.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from examples.linear_agent import FEATURES, choose, features
from intersect.config import EpisodeConfig, with_overrides
from intersect.env import IntersectionEnv
from intersect.policies.registry import settle

POLICY = "examples.linear_agent:LinearAgent"
NOISE_FLOOR = 0.15  # added to the elite's spread each generation, so that the search keeps looking around


def drive(env: IntersectionEnv, seed: int, go_at: int | None) -> tuple[float, bool, list[np.ndarray]]:
    """Episode 0 of run seed `seed`, holding at the stop line until decision `go_at` (None: never),
    then going: its return, whether it collided, and the observations at the decisions it held at."""
    actions = np.asarray(env.config.actions)
    go, hold = int(np.argmax(actions)), int(np.argmin(np.abs(actions)))
    obs, _ = env.reset(seed=seed)
    waiting: list[np.ndarray] = []
    total = 0.0
    while True:
        holding = go_at is None or len(waiting) < go_at
        if holding:
            waiting.append(obs)
        obs, reward, terminated, truncated, info = env.step(hold if holding else go)
        total += float(reward)
        if terminated or truncated:
            return total, info["outcome"] == "collision", waiting


@dataclass
class Episode:
    """One training episode as the rule sees it: the same features at every decision until it goes."""

    seed: int  # run seed (episode 0 of it)
    weight: float  # its share of the training objective
    waiting: np.ndarray  # features at each decision while the ego holds at the stop line, to the episode's end
    held: tuple[float, bool]  # (return, collided) if it never goes
    went: dict[int, tuple[float, bool]]  # the same when it goes at decision k, for the k some rule went at

    @staticmethod
    def hold(env: IntersectionEnv, seed: int, weight: float, blind: tuple[float, bool]) -> Episode:
        """Drive it once holding; `blind` is its outcome going at once."""
        total, collided, waiting = drive(env, seed, None)
        return Episode(seed, weight, np.array([features(o) for o in waiting]), (total, collided), {0: blind})

    def outcome(self, env: IntersectionEnv, weights: np.ndarray) -> tuple[float, bool]:
        ready = self.waiting @ weights > 0.0
        if not ready.any():
            return self.held
        k = int(np.argmax(ready))  # the first decision the rule goes at
        if k not in self.went:
            self.went[k] = drive(env, self.seed, k)[:2]
        return self.went[k]


def training_set(env: IntersectionEnv, seed: int, screen: int, episodes: int) -> tuple[list[Episode], int]:
    """The training episodes, stratified by whether going blind collides (see the module's docstring),
    and how many of the screened episodes it collides in."""
    rng = np.random.default_rng(seed)
    blind = {s: drive(env, s, 0)[:2] for s in (10_000 * seed + k for k in range(screen))}
    collide = [s for s, (_, collided) in blind.items() if collided]
    safe = [s for s, (_, collided) in blind.items() if not collided]
    kept = min(len(collide), episodes // 2)
    strata = ((collide, kept), (safe, min(len(safe), episodes - kept)))
    return [Episode.hold(env, int(s), len(members) / screen / n, blind[int(s)])
            for members, n in strata if n for s in rng.choice(members, n, replace=False)], len(collide)


def score(env: IntersectionEnv, weights: np.ndarray, episodes: list[Episode]) -> tuple[float, float]:
    """Weighted mean return and collision rate of the rule `weights` on the training episodes."""
    outcomes = np.array([e.outcome(env, weights) for e in episodes])
    w = np.array([e.weight for e in episodes])
    return float(w @ outcomes[:, 0]), float(w @ outcomes[:, 1])


def train(config: EpisodeConfig, generations: int, population: int, elite: int, episodes: int, seed: int,
          screen: int = 500, log: bool = True) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (len(FEATURES),)
    mean, sd = np.zeros(shape), np.full(shape, 1.0)
    env = IntersectionEnv(config)
    try:
        start = time.perf_counter()
        training, collide = training_set(env, seed, screen, episodes)
        if log:
            print(f"training set: {len(training)} of {screen} screened episodes, going blind collides in "
                  f"{collide} ({time.perf_counter() - start:.1f} s)", flush=True)
        best_weights, best = mean, (-np.inf, 0.0)
        for generation in range(generations):
            start = time.perf_counter()
            candidates = mean + sd * rng.standard_normal((population, *shape))
            candidates /= np.linalg.norm(candidates, axis=1, keepdims=True)
            scored = [score(env, w, training) for w in candidates]
            order = np.argsort([r for r, _ in scored])
            elite_set = candidates[order[-elite:]]
            mean, sd = elite_set.mean(axis=0), elite_set.std(axis=0) + NOISE_FLOOR
            if scored[order[-1]][0] > best[0]:
                best_weights, best = candidates[order[-1]], scored[order[-1]]
            if log:
                elite_mean = np.mean([scored[i][0] for i in order[-elite:]])
                rollouts = sum(len(e.went) for e in training)
                print(f"generation {generation + 1}/{generations}: best {best[0]:7.1f} (collisions "
                      f"{100 * best[1]:.1f}%), elite mean {elite_mean:7.1f}, {rollouts} go-at-k rollouts so far "
                      f"({time.perf_counter() - start:.1f} s)", flush=True)
    finally:
        env.close()
    return best_weights


def write_agent(out: Path, config: EpisodeConfig, weights: np.ndarray) -> Path:
    """A config file `intersect run --config` takes: the policy and its weights."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "agent.toml"
    values = ", ".join(repr(round(float(w), 6)) for w in weights.ravel())
    path.write_text(f'policy = "{POLICY}"\nscenario = "{config.scenario}"\n\n[policy_config]\n'
                    f"period = {config.policy_config['period']}\nweights = [{values}]\n")
    return path


def run_rule(env: IntersectionEnv, weights: np.ndarray, seed: int | None) -> tuple[float, str]:
    """Return and outcome of the next episode (episode 0 of run seed `seed` if given) under the rule."""
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(choose(weights, obs, env.config.actions))
        total += float(reward)
        if terminated or truncated:
            return total, info["outcome"]


def record(path: Path, out: Path, episodes: int, seed: int) -> None:
    """The trained agent's episodes through the env, into a run directory."""
    from examples.linear_agent import LinearAgent  # noqa: F401 - importable, as the recording names it
    from intersect.config import load_toml
    from recordings.runner.stream import EpisodeStream

    config = settle(with_overrides(EpisodeConfig(), load_toml(path)))
    weights = np.asarray(config.policy_config["weights"], float)
    env = IntersectionEnv(config, recording=EpisodeStream(out, config))
    try:
        for k in range(episodes):
            run_rule(env, weights, seed if k == 0 else None)
    finally:
        env.close()


def main() -> None:
    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/agent"))
    parser.add_argument("--scenario", default="left", choices=("right", "left"),
                        help="left: where going blind collides")
    parser.add_argument("--density", type=float, default=0.2, help="training traffic (the paper's, and the "
                        "evaluation's, 0.2)")
    parser.add_argument("--timeout", type=float, default=20.0, help="training episodes' timeout (s): a candidate "
                        "that never goes costs 20 s of simulation, not the paper's 60")
    parser.add_argument("--generations", type=int, default=8)
    parser.add_argument("--population", type=int, default=24)
    parser.add_argument("--elite", type=int, default=6)
    parser.add_argument("--episodes", type=int, default=60, help="training episodes (each candidate is scored on "
                        "all of them)")
    parser.add_argument("--screen", type=int, default=500, help="episodes driven blind to stratify the training set")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--record", type=int, default=0, help="episodes of the trained agent to record via the env")
    args = parser.parse_args()
    train_config = settle(with_overrides(EpisodeConfig(), {"policy": POLICY, "scenario": args.scenario,
                                                           "world.density": args.density,
                                                           "world.timeout": args.timeout}))
    config = settle(with_overrides(EpisodeConfig(), {"policy": POLICY, "scenario": args.scenario}))
    start = time.perf_counter()
    weights = train(train_config, args.generations, args.population, args.elite, args.episodes, args.seed,
                    args.screen)
    path = write_agent(args.out, config, weights)
    print(json.dumps({"agent": str(path), "train_seconds": round(time.perf_counter() - start, 1),
                      "weights": dict(zip(FEATURES, np.round(weights, 3).tolist(), strict=True))}))
    if args.record:
        record(path, args.out / "env", args.record, args.seed + 1)
        print(f"recorded {args.record} episodes: intersect metrics {args.out / 'env'}")
    print(f"evaluate: intersect run --config {path} --episodes 100 --seed 2026 --out {args.out}-eval")


if __name__ == "__main__":
    main()
