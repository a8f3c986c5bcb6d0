"""Failure classes on real failing episodes (real SUMO), --explain, and re-planning a recorded POMCP
decision with its recorded seed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from analysis.explain import explain_text
from analysis.failures import KINDS, STOP_LINE_TOL, classify, timeout_class
from analysis.replan import ReplanError, replan
from intersect.config import EpisodeConfig, with_overrides
from intersect.episode import run_episode
from intersect.geometry import EgoPath
from intersect.state import EgoState
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder

# episode seeds of the always-go policy on the left turn that collide (found in a 20-episode run, seed 23):
# it accepts whatever gap there is, so both are short gaps (and never belief_wrong: go never reads the belief)
GO_COLLISIONS = {9078745306458131784: "short_gap_accepted", 2868855918316572770: "short_gap_accepted"}


def _record(tmp: Path, config: EpisodeConfig, seed: int, name: str) -> Path:
    path = tmp / f"{name}.mcap"
    run_episode(config, seed, [McapRecorder(path)], episode_id=name)
    return path


@pytest.fixture(scope="module")
def go_collisions(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    tmp = tmp_path_factory.mktemp("go")
    config = EpisodeConfig(scenario="left", policy="go").validate()
    return {seed: _record(tmp, config, seed, f"go-{i}") for i, seed in enumerate(GO_COLLISIONS)}


def test_collision_classes_on_real_crashes(go_collisions: dict[int, Path]) -> None:
    for seed, path in go_collisions.items():
        failure = classify(read_history(path))
        assert failure is not None and failure.kind == "collision"
        assert failure.failure_class == GO_COLLISIONS[seed], failure.detail
        assert failure.car is not None and failure.ego_speed > 0


def test_explain_ends_with_the_viewer_command(go_collisions: dict[int, Path]) -> None:
    path = next(iter(go_collisions.values()))
    text = explain_text(read_history(path), seconds=1.0)
    assert "class short_gap_accepted" in text and "bel x" in text
    assert all(len(line) <= 100 for line in text.splitlines()[:-1]), max(text.splitlines(), key=len)
    assert text.splitlines()[-2] == "open the viewer at that moment:"
    assert text.splitlines()[-1].startswith("intersect view ")
    assert text.splitlines()[-1].split()[-3] == str(path)  # no .rrd beside it: the .mcap, rebuilt by view
    path.with_suffix(".rrd").write_bytes(b"")  # with one, the .rrd itself
    try:
        assert explain_text(read_history(path), seconds=1.0).splitlines()[-1].split()[-3] == str(
            path.with_suffix(".rrd"))
    finally:
        path.with_suffix(".rrd").unlink()


def test_random_policy_times_out_waiting_or_blocked(tmp_path: Path) -> None:
    config = with_overrides(EpisodeConfig(), {"policy": "random", "scenario": "left", "world.timeout": 8.0})
    path = _record(tmp_path, config, 5, "random")
    history = read_history(path)
    failure = classify(history)
    assert failure is not None and failure.kind in KINDS and failure.kind == "timeout"
    waiting = failure.ego_s <= history.ego_path.s_entry + STOP_LINE_TOL
    assert failure.failure_class == "never_found_gap" if waiting else failure.failure_class in (
        "deadlock", "stopped_in_lane", "late_start", "unknown")


def test_a_late_start_cut_off_by_the_timeout_is_not_a_deadlock() -> None:
    path = EgoPath(np.linspace(0, 30, 61), np.zeros(61), np.linspace(0, 30, 61), np.full(61, math.pi / 2),
                   0.0, 14.2, 23.7)
    inside = EgoState(5.1, 0.0, 5.1, math.pi / 2, 4.5, 2.0, 4.0, 1.8)
    assert timeout_class(inside, path, left_stop_line=58.0, t_end=60.0)[0] == "late_start"
    assert timeout_class(inside, path, left_stop_line=40.0, t_end=60.0)[0] == "unknown"  # still moving
    stuck = EgoState(5.1, 0.0, 5.1, math.pi / 2, 0.0, 0.0, 4.0, 1.8)
    assert timeout_class(stuck, path, 40.0, 60.0, stood=41.0, waiting="eastbound.3")[0] == "deadlock"
    assert timeout_class(stuck, path, 40.0, 60.0, stood=41.0, waiting=None)[0] == "stopped_in_lane"
    assert timeout_class(stuck, path, 40.0, 60.0, stood=57.0, waiting="eastbound.3")[0] == "unknown"  # 3 s only
    waiting = EgoState(0.2, 0.0, 0.2, math.pi / 2, 0.0, 0.0, 4.0, 1.8)
    assert timeout_class(waiting, path, left_stop_line=None, t_end=60.0)[0] == "never_found_gap"


@pytest.mark.parametrize("policy", ["pomcp", "pomcpow"])
def test_replan_with_the_recorded_seed_reproduces_the_recorded_action(tmp_path: Path, policy: str) -> None:
    config = with_overrides(EpisodeConfig(), {"policy": policy, "scenario": "left", "world.density": 0.3,
                                              "world.timeout": 2.0, f"{'planner' if policy == 'pomcp' else policy}"
                                              ".queries": 300})
    path = _record(tmp_path, config, 11, policy)
    decisions = read_history(path).decisions
    for d in decisions[:: max(1, len(decisions) // 3)]:
        result = replan(path, d.t, repeats=2)
        assert result.policy == policy
        assert result.plans[0].action_index == result.recorded.action_index
        assert result.plans[0].q == pytest.approx(result.recorded.q, rel=1e-9)
        assert result.plans[0].n == result.recorded.n
        assert len(result.plans) == 2


def test_replan_refuses_a_policy_without_a_planner_naming_it(tmp_path: Path) -> None:
    config = with_overrides(EpisodeConfig(), {"policy": "ttc", "world.timeout": 1.0})
    path = _record(tmp_path, config, 11, "ttc")
    with pytest.raises(ReplanError, match="policy 'ttc' cannot be re-planned"):
        replan(path, 0.5)
