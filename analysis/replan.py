"""Re-plan a recorded decision from the recording alone: its config (metadata), the belief at that
decision (/belief, full precision, the ego's state included), the path (metadata) and the planner
seed (/decision info), with the planner that made it: POMCP (`pomcp`), POMCPOW (`pomcpow`), or an
external policy that plans the same way, through its own `plan(belief, path, config, seed)`. With the
recorded seed the search reproduces the recorded action; with other seeds (and `--set` overrides,
e.g. more queries) it shows how robust it was. Any other policy is refused, naming it."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from intersect.config import POLICIES, EpisodeConfig, with_overrides
from intersect.geometry import EgoPath
from intersect.occlusion import edges
from intersect.policies.base import Decision
from intersect.policies.registry import settle
from intersect.state import Belief, Visibility
from recordings.format.codec import RecordedDecision
from recordings.format.history import EpisodeHistory, read_history

REPLAN_TOPICS = ("/truth", "/belief", "/decision", "/episode", "/visibility")


class ReplanError(ValueError):
    """The recording has no decision this toolkit can re-plan at that time."""


Planner = Callable[[Belief, EgoPath, EpisodeConfig, int], Decision]


def planner_of(policy: str) -> Planner | None:
    """The function that makes `policy`'s decisions from (belief, path, config, seed) alone, or None
    when the policy has none (its decisions depend on more than the belief and a seed)."""
    if policy == "pomcp":
        from intersect.policies.pomcp import plan
        return plan
    if policy == "pomcpow":
        from intersect.policies.pomcpow import plan as plan_pomcpow
        return plan_pomcpow
    if policy in POLICIES:
        return None
    from intersect.policies.registry import PolicyError, policy_class

    try:
        plan_external = getattr(policy_class(policy), "plan", None)
    except PolicyError as err:
        raise ReplanError(f"cannot re-plan: {err}") from None
    return plan_external if callable(plan_external) else None


@dataclass(frozen=True)
class Plan:
    seed: int
    action_index: int
    accel: float
    q: list[float]
    n: list[int]


@dataclass(frozen=True)
class Replan:
    t: float
    decision: int
    policy: str
    recorded: Plan
    plans: list[Plan]  # plans[0] uses the recorded seed
    actions: tuple[float, ...]
    overrides: dict[str, Any]


def decision_at(history: EpisodeHistory, at: float) -> RecordedDecision:
    """The last decision at or before `at` seconds (the one in force at that moment)."""
    end = float(history.result.t_end)
    if at > end + 1e-9:
        raise ReplanError(f"{history.path}: --at {at} is past the episode's end (t={end:g} s): give 0 to {end:g}")
    decisions = [d for d in history.decisions if d.t <= at + 1e-9]
    if not decisions:
        raise ReplanError(f"{history.path}: no decision at or before t={at} s")
    d = decisions[-1]
    if planner_of(d.policy) is None:
        raise ReplanError(f"{history.path}: policy {d.policy!r} cannot be re-planned: its decisions are not made "
                          "from the belief and a seed alone (pomcp, pomcpow, or an external policy with "
                          "plan(belief, path, config, seed)); `intersect reproduce` re-runs the episode")
    missing = [k for k in ("planner_seed", "action_index", "q", "n") if k not in d.info]
    if missing:
        raise ReplanError(f"{history.path}: the decision at t={d.t} s of policy {d.policy!r} records no "
                          f"{missing[0]}: only decisions that record planner_seed, action_index, q and n can be "
                          "re-planned")
    return d


def belief_at(history: EpisodeHistory, step: int) -> Belief:
    """The belief the planner saw at `step`: its tracks and the ego's state, both from /belief at full
    precision (recordings made before /belief carried `ego`: the ego from /truth, rounded to 0.1 mm)."""
    if step not in history.beliefs:
        raise ReplanError(f"{history.path}: no /belief or /truth at step {step}")
    return history.beliefs[step]


def seen_at(history: EpisodeHistory, step: int) -> Visibility | None:
    """What the sensor could see at `step` on an occluded junction (its /visibility, cut by the
    header's obstacles), or None on an open one."""
    visibility = history.visibility.get(step) if "/visibility" in history.topics else None
    if visibility is None:
        return None
    return dataclasses.replace(visibility, occluders=edges(history.obstacles))


def occluded_planner(policy: str, visibility: Visibility) -> Planner | None:
    """A planner that plans with what the sensor could see (the phantoms of pomcpow and pomcp), or None."""
    if policy == "pomcpow":
        from intersect.policies.pomcpow import plan_seen

        def plan(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int) -> Decision:
            return plan_seen(belief, visibility, path, config, seed)
        return plan
    if policy == "pomcp":
        from intersect.policies.pomcp import plan as plan_pomcp
        from intersect.sight import imagined_belief

        def plan_imagined(belief: Belief, path: EgoPath, config: EpisodeConfig, seed: int) -> Decision:
            return plan_pomcp(imagined_belief(belief, visibility, config), path, config, seed)
        return plan_imagined
    return None


def plan_of(decision: Any, seed: int) -> Plan:
    info = decision.info
    return Plan(seed, int(info["action_index"]), float(decision.accel), list(info["q"]), list(info["n"]))


def recorded_plan(d: RecordedDecision) -> Plan:
    info = d.info
    return Plan(int(info["planner_seed"]), int(info["action_index"]), float(d.accel), list(info["q"]),
                list(info["n"]))


def other_seeds(seed: int, count: int) -> list[int]:
    """`count` further planner seeds derived from the recorded one (deterministic)."""
    return [int(s) for s in np.random.SeedSequence([seed, 1]).generate_state(count, np.uint32)] if count else []


def replan(path: Path, at: float, overrides: dict[str, Any] | None = None, repeats: int = 10) -> Replan:
    """Re-plan the decision in force at `at` s with the planner that made it: once with the recorded
    seed, then `repeats - 1` others."""
    history = read_history(path, topics=REPLAN_TOPICS)
    d = decision_at(history, at)
    config: EpisodeConfig = history.config
    if overrides:
        config = settle(with_overrides(config, overrides))  # an external policy's policy_config checked
    plan = planner_of(d.policy)
    assert plan is not None  # decision_at refused the others
    visibility = seen_at(history, d.step)
    if visibility is not None:
        plan = occluded_planner(d.policy, visibility) or plan
    belief = belief_at(history, d.step)
    recorded = recorded_plan(d)
    seeds = [recorded.seed, *other_seeds(recorded.seed, max(0, repeats - 1))]
    plans = [plan_of(plan(belief, history.ego_path, config, s), s) for s in seeds]
    return Replan(d.t, d.index, d.policy, recorded, plans, tuple(config.actions), dict(overrides or {}))


def action_summary(result: Replan) -> list[dict[str, Any]]:
    """Per action: the recorded root Q/N, and over the re-plans how often it was chosen and its mean Q."""
    rows = []
    for i, accel in enumerate(result.actions):
        qs = [p.q[i] for p in result.plans]
        mean = sum(qs) / len(qs)
        sd = math.sqrt(sum((q - mean) ** 2 for q in qs) / (len(qs) - 1)) if len(qs) > 1 else 0.0
        rows.append({"action": accel, "recorded_q": result.recorded.q[i], "recorded_n": result.recorded.n[i],
                     "recorded_choice": i == result.recorded.action_index,
                     "chosen": sum(p.action_index == i for p in result.plans) / len(result.plans),
                     "q_mean": mean, "q_sd": sd})
    return rows


def replan_text(result: Replan) -> str:
    same = result.plans[0].action_index == result.recorded.action_index
    lines = [f"{result.policy} decision {result.decision} at t={result.t:.2f} s; recorded action "
             f"{result.recorded.accel:+.1f} m/s^2 (seed {result.recorded.seed})",
             f"re-planned with the recorded seed: {result.plans[0].accel:+.1f} m/s^2 "
             f"({'same' if same else 'DIFFERENT'})" + (f"; overrides {result.overrides}" if result.overrides else ""),
             f"{len(result.plans)} re-plans:",
             f"{'action':>7} {'rec Q':>9} {'rec N':>6} {'chosen':>7} {'Q mean':>9} {'Q sd':>7}"]
    for r in action_summary(result):
        mark = " <- recorded" if r["recorded_choice"] else ""
        lines.append(f"{r['action']:+7.1f} {r['recorded_q']:9.2f} {r['recorded_n']:6d} {r['chosen']:7.0%} "
                     f"{r['q_mean']:9.2f} {r['q_sd']:7.2f}{mark}")
    return "\n".join(lines)
