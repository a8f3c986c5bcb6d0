"""intersect.env.IntersectionEnv: a Gymnasium env on the one episode loop, its episodes those of
`intersect run`, recorded into a run directory the analysis tools read (real SUMO, real files)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from typer.testing import CliRunner

from cli.main import app
from intersect.config import EpisodeConfig, with_overrides
from intersect.env import IntersectionEnv, feature_names
from intersect.policies import make_policy
from intersect.policies.registry import settle
from recordings.runner.stream import EpisodeStream
from tests.golden import mcap_content, rrd_content

CREEP = "examples.creep_policy:CreepPolicy"
SHORT = {"world.warmup": 2.0, "world.timeout": 6.0}
runner = CliRunner()


def rollout(env: IntersectionEnv, actions: list[int], seed: int | None) -> list[tuple]:
    """(observation, reward, terminated, truncated) per step of one episode, the actions cycled."""
    obs, _ = env.reset(seed=seed)
    out, k = [(obs, 0.0, False, False)], 0
    while not (out[-1][2] or out[-1][3]):
        obs, reward, terminated, truncated, _ = env.step(actions[k % len(actions)])
        out.append((obs, reward, terminated, truncated))
        k += 1
    return out


def test_check_env_passes() -> None:
    env = IntersectionEnv(with_overrides(EpisodeConfig(), {"policy": "agent", **SHORT}), belief=True)
    try:
        check_env(env, skip_render_check=True)
        assert env.observation_space.shape == (len(feature_names(6, belief=True)),)
        assert env.action_space.n == len(env.config.actions)
    finally:
        env.close()


def test_two_resets_with_one_seed_give_identical_trajectories() -> None:
    config = with_overrides(EpisodeConfig(), {"policy": "agent", "world.timeout": 6.0})  # warmed up: cars in sight
    env = gym.make("intersect/Intersection-v0", config=config)
    try:
        actions = [3, 3, 2, 1, 3, 0, 3]
        first, again = rollout(env, actions, seed=21), rollout(env, actions, seed=21)
        other = rollout(env, actions, seed=22)
    finally:
        env.close()
    assert len(first) == len(again) > 3
    for a, b in zip(first, again, strict=True):
        assert a[0].tobytes() == b[0].tobytes() and a[1:] == b[1:]
    assert b"".join(o[0].tobytes() for o in first) != b"".join(o[0].tobytes() for o in other)  # the seed matters
    assert first[-1][2] or first[-1][3]


def drive_with_policy(env: IntersectionEnv, config: EpisodeConfig, seed: int | None) -> bool:
    """One episode of the env stepped by the config's policy; whether it ended on a decision step."""
    _, info = env.reset(seed=seed)
    policy = make_policy(config)
    policy.reset(env.path, np.random.default_rng(info["seeds"]["policy"]))
    while True:
        _, _, terminated, truncated, info = env.step_decision(policy.decide(env.belief, env.observation))
        if terminated or truncated:
            if info["decision_pending"]:
                env.finish(policy.decide(env.belief, env.observation))
            return info["decision_pending"]


def test_an_env_episode_records_what_intersect_run_records(tmp_path: Path) -> None:
    config = settle(with_overrides(EpisodeConfig(), {"policy": CREEP}))
    env = IntersectionEnv(config, recording=EpisodeStream(tmp_path / "env", config))
    try:
        pending = [drive_with_policy(env, config, 5 if k == 0 else None) for k in range(3)]
    finally:
        env.close()
    assert set(pending) == {True, False}  # both endings: between decisions, and on a decision step
    result = runner.invoke(app, ["run", "--policy", CREEP, "--seed", "5", "--episodes", "3", "--out",
                                 str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 0, result.stderr
    for k in range(3):
        env_ep, run_ep = tmp_path / "env" / "episodes" / f"ep-{k:05d}", tmp_path / "run" / "episodes" / f"ep-{k:05d}"
        assert mcap_content(env_ep.with_suffix(".mcap")) == mcap_content(run_ep.with_suffix(".mcap"))
        assert rrd_content(env_ep.with_suffix(".rrd")) == rrd_content(run_ep.with_suffix(".rrd"))
    metrics = runner.invoke(app, ["metrics", str(tmp_path / "env"), str(tmp_path / "run"), "--format", "json"])
    (row,) = [json.loads(line) for line in metrics.stdout.splitlines()]  # one group: the same episodes twice
    assert row["episodes"] == 6 and row["policy"] == CREEP


def test_an_agents_episodes_are_a_run_that_metrics_failures_and_reproduce_read(tmp_path: Path) -> None:
    root = tmp_path / "agent"
    config = with_overrides(EpisodeConfig(), {"policy": "agent", **SHORT})
    env = IntersectionEnv(config, recording=EpisodeStream(root, config))
    try:
        rollout(env, [3], seed=8)  # always accelerate
        rollout(env, [0], seed=None)  # always brake: a timeout
        env.reset()
        env.step(3)  # left before its end: leaves nothing
    finally:
        env.close()
    manifest = json.loads((root / "manifest.json").read_text())
    assert [e["episode_id"] for e in manifest["episodes"]] == ["ep-00000", "ep-00001"]
    assert sorted(p.name for p in (root / "episodes").iterdir()) == [
        "ep-00000.mcap", "ep-00000.rrd", "ep-00001.mcap", "ep-00001.rrd"]
    metrics = runner.invoke(app, ["metrics", str(root), "--format", "json"])
    (row,) = [json.loads(line) for line in metrics.stdout.splitlines()]
    assert row["policy"] == "agent" and row["episodes"] == 2 and row["timeout_rate"] == 0.5
    failures = runner.invoke(app, ["failures", str(root), "--format", "json"])
    assert failures.exit_code == 0 and "timeout" in failures.stdout
    replayed = runner.invoke(app, ["reproduce", str(root)])  # the agent's recorded decisions, replayed
    assert replayed.exit_code == 0 and "2 of 2 episodes identical" in replayed.stdout, replayed.output


def test_a_second_writer_of_the_env_directory_is_refused(tmp_path: Path) -> None:
    from recordings.format.run import RunError

    env = IntersectionEnv(recording=EpisodeStream(tmp_path / "agent", EpisodeConfig(policy="agent")))
    try:
        assert env.config.policy == "agent" and env.config.decision_period() == 0.25  # the recording's, settled
        with pytest.raises(RunError, match="in use|already holds"):
            EpisodeStream(tmp_path / "agent", EpisodeConfig(policy="agent"))
    finally:
        env.close()


def test_the_env_refuses_a_recording_under_another_config(tmp_path: Path) -> None:
    stream = EpisodeStream(tmp_path / "agent", EpisodeConfig(policy="agent"))
    try:
        with pytest.raises(ValueError, match="recording's config is not the env's"):
            IntersectionEnv(with_overrides(EpisodeConfig(), {"policy": "agent", "world.timeout": 6.0}),
                            recording=stream)
    finally:
        stream.close()
    assert json.loads((tmp_path / "agent" / "manifest.json").read_text())["episodes"] == []


def test_a_policy_that_cannot_be_built_leaves_no_stream_directory(tmp_path: Path) -> None:
    from intersect.policies.registry import PolicyError

    with pytest.raises(PolicyError, match="no module named"):
        EpisodeStream(tmp_path / "nothing", EpisodeConfig(policy="no_such_module:Policy"))
    assert not (tmp_path / "nothing").exists()


def test_the_training_example_learns_and_its_agent_runs_through_intersect_run(tmp_path: Path) -> None:
    from examples.train_agent import POLICY, train, write_agent

    config = settle(with_overrides(EpisodeConfig(), {"policy": POLICY, "scenario": "left", **SHORT}))
    weights = train(config, generations=2, population=3, elite=1, episodes=2, seed=2, screen=3, log=False)
    agent = write_agent(tmp_path / "agent", config, weights)
    result = runner.invoke(app, ["run", "--config", str(agent), "--episodes", "1", "--out", str(tmp_path / "eval"),
                                 "--set", "world.warmup=2", "--set", "world.timeout=6", "--quiet", "--no-rrd"])
    assert result.exit_code == 0, result.stderr
    recorded = json.loads((tmp_path / "eval" / "manifest.json").read_text())["config"]["policy_config"]
    assert recorded["weights"] == pytest.approx(list(weights), abs=1e-6)


def test_the_training_examples_looked_up_outcomes_are_those_of_the_rule_driving_the_env() -> None:
    """train_agent scores a rule from one holding rollout and cached go-at-k rollouts: that must be
    what the rule itself gets, stepping the env (traffic in sight, so that the rules differ)."""
    from examples.train_agent import POLICY, run_rule, training_set

    config = settle(with_overrides(EpisodeConfig(), {"policy": POLICY, "scenario": "left", "world.timeout": 8.0}))
    env = IntersectionEnv(config)
    try:
        episodes, _ = training_set(env, seed=3, screen=2, episodes=2)
        rules = [np.array(w, float) for w in ([1, 0, 0], [-1, 0, 0], [0.2, 0, 1], [-0.5, 1, 1])]
        for episode in episodes:
            looked_up = [episode.outcome(env, w) for w in rules]
            driven = [run_rule(env, w, episode.seed) for w in rules]
            assert looked_up == [(total, kind == "collision") for total, kind in driven]
            assert driven[0][1] != "timeout" and driven[1][1] == "timeout"  # always go, never go
    finally:
        env.close()
