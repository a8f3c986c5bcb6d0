"""Planner latency bench: POMCP at the paper's settings against bare compiled rollouts of the same model."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from typing import Any

import numpy as np

from intersect import interrupts
from intersect.config import EpisodeConfig
from intersect.planner import model as pomcp_model
from intersect.planner import pomcp_search
from intersect.planner.budget import Budget
from intersect.planner.model import model_of, root_belief_of
from intersect.planner.synthetic import six_track_belief, turn_path

# The bench calls the compiled searches and rollouts itself: as in a policy's decision, Ctrl-C or
# SIGTERM waits until each call returns (intersect.interrupts).
run_search = interrupts.compiled_decision(pomcp_search.run_search)
bare_rollouts = interrupts.compiled_decision(pomcp_model.bare_rollouts)

_COLD_SNIPPET = """
import time
start = time.perf_counter()
from intersect.config import EpisodeConfig
from intersect.planner.synthetic import six_track_belief, turn_path
from intersect.policies.pomcp import plan
config = EpisodeConfig(policy="pomcp")
path = turn_path("right")
plan(six_track_belief(path, config), path, config, seed=1)
print(time.perf_counter() - start)
"""


def first_decision_seconds(cache_dir: str | None = None) -> float:
    """Seconds from a fresh interpreter's start of imports to its first planned decision.

    With cache_dir=None numba's on-disk cache is used (the normal case); with a fresh empty
    directory everything is compiled from scratch.
    """
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", _COLD_SNIPPET], env=env, check=True,
                         capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def bench_planner(queries: int = 2000, repeats: int = 30, scenario: str = "right",
                  measure_cold: bool = True, measure_compile: bool = False) -> dict[str, Any]:
    """Plan `repeats` times from a fixed 6-track belief and time each decision (after compilation).

    Alternates each planned decision with a run of `queries` bare rollouts of the full depth from
    the same belief (same compiled model, no tree), so both see the same machine state.
    """
    config = EpisodeConfig(policy="pomcp")
    config = replace(config, planner=replace(config.planner, queries=queries))
    p = config.planner
    path = turn_path(scenario)
    belief = six_track_belief(path, config)
    model, root = model_of(belief, path, config), root_belief_of(belief)
    run_search(model, root, Budget(10, p.depth, p.exploration, p.pw_k, p.pw_alpha, 0))  # compile or load
    bare_rollouts(model, root, 10, p.depth, 0)
    plan_ms, bare_ms, nodes, depths = [], [], [], []
    for i in range(repeats):
        t0 = time.perf_counter()
        tree = run_search(model, root, Budget(queries, p.depth, p.exploration, p.pw_k, p.pw_alpha, i))
        t1 = time.perf_counter()
        bare_rollouts(model, root, queries, p.depth, i)
        t2 = time.perf_counter()
        plan_ms.append((t1 - t0) * 1e3)
        bare_ms.append((t2 - t1) * 1e3)
        nodes.append(tree.nodes)
        depths.append(tree.max_depth)
    median = float(np.median(plan_ms))
    bare = float(np.median(bare_ms))
    result: dict[str, Any] = {
        "median_ms": round(median, 3),
        "p95_ms": round(float(np.percentile(plan_ms, 95)), 3),
        "queries": queries,
        "tracks": len(belief.tracks),
        "depth": p.depth,
        "repeats": repeats,
        "bare_rollouts_ms": round(bare, 3),
        "ratio": round(median / bare, 3),
        "mean_nodes": float(np.mean(nodes)),
        "mean_max_depth": float(np.mean(depths)),
        "scenario": scenario,
    }
    if measure_cold:
        result["cold_first_decision_s"] = round(first_decision_seconds(), 3)
    if measure_compile:
        with tempfile.TemporaryDirectory() as empty:
            result["compile_first_decision_s"] = round(first_decision_seconds(empty), 3)
    return result


_COLD_POMCPOW = _COLD_SNIPPET.replace("intersect.policies.pomcp import", "intersect.policies.pomcpow import").replace(
    'policy="pomcp"', 'policy="pomcpow"')


def bench_pomcpow(queries: int = 2000, repeats: int = 30, scenario: str = "right",
                  measure_cold: bool = True, blind: float = 0.0) -> dict[str, Any]:
    """bench_planner for `--policy pomcpow`: the same keys, the same 6-track belief, its own bare
    rollouts (the reactive driver model, `queries` rollouts of the full depth, no tree). `blind` > 0:
    every track carries the kind posterior (1 - blind, blind, 0), so each particle draws its drivers'
    kinds (docs/drivers.md)."""
    from intersect.planner import pomcpow_search, traffic
    from intersect.planner.pomcpow_search import rest_and_cruise
    from intersect.planner.traffic import RootBelief, belief_lane_states, scene_of
    from intersect.policies.pomcpow import root_of

    search = interrupts.compiled_decision(pomcpow_search.search)
    bare_rollouts = interrupts.compiled_decision(traffic.bare_rollouts)

    config = EpisodeConfig(policy="pomcpow")
    config = replace(config, pomcpow=replace(config.pomcpow, queries=queries))
    p, drivers = config.pomcpow, config.pomcpow.drivers
    path = turn_path(scenario)
    belief = six_track_belief(path, config)
    if blind > 0.0:
        kinds = np.array([1.0 - blind, blind, 0.0])
        belief = replace(belief, tracks=tuple(replace(t, kinds=kinds) for t in belief.tracks))
    scene = scene_of(belief, path, config)
    means, factors = belief_lane_states(belief)
    desired = np.array([drivers.desired_speed, drivers.desired_speed_dev])
    rest, cruise = rest_and_cruise(scene.actions[:, 0], scene.actions[:, 1])
    ego = np.array([belief.ego.s, belief.ego.speed])
    search(scene, RootBelief(means, factors, desired, ego[0], ego[1]),
           Budget(10, p.depth, p.exploration, p.obs_k, p.obs_alpha, 0), rest, cruise)
    bare_rollouts(scene, means, factors, desired, ego[0], ego[1], 10, p.depth, 0)
    plan_ms, bare_ms, nodes, depths = [], [], [], []
    for i in range(repeats):
        t0 = time.perf_counter()
        root = root_of(belief, path, config, i)  # the whole decision: scene, search and root, as the policy
        t1 = time.perf_counter()
        bare_rollouts(scene, means, factors, desired, ego[0], ego[1], queries, p.depth, i)
        t2 = time.perf_counter()
        plan_ms.append((t1 - t0) * 1e3)
        bare_ms.append((t2 - t1) * 1e3)
        nodes.append(root.nodes)
        depths.append(root.max_depth)
    median, bare = float(np.median(plan_ms)), float(np.median(bare_ms))
    result: dict[str, Any] = {
        "policy": "pomcpow", "median_ms": round(median, 3),
        "p95_ms": round(float(np.percentile(plan_ms, 95)), 3), "queries": queries,
        "tracks": len(belief.tracks), "depth": p.depth, "repeats": repeats,
        "bare_rollouts_ms": round(bare, 3), "ratio": round(median / bare, 3),
        "mean_nodes": float(np.mean(nodes)), "mean_max_depth": float(np.mean(depths)), "scenario": scenario,
    }
    if blind > 0.0:
        result["blind"] = blind
    if measure_cold:
        out = subprocess.run([sys.executable, "-c", _COLD_POMCPOW], check=True, capture_output=True, text=True)
        result["cold_first_decision_s"] = round(float(out.stdout.strip().splitlines()[-1]), 3)
    return result


def format_result(result: dict[str, Any], as_json: bool) -> str:
    if as_json:
        return json.dumps(result)
    return "\n".join(f"{key:>26}: {value}" for key, value in result.items())
