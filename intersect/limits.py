"""What every config field may hold: one declared range per numeric field, and the relations
between fields. `EpisodeConfig.validate` runs `check` once, before anything is written.

A section added to the config gets the same checks by declaring its fields' ranges in `LIMITS`
(a numeric field without a declared range is still refused when not finite, and
tests/test_limits.py fails until it has one). Upper bounds are generous: they keep out values that
cannot be meant (a 10-hour episode, a million queries per decision) and would only exhaust memory.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Range:
    """An interval of allowed values; `low_open`/`high_open` exclude the end itself."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    unit: str = ""

    def allows(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        text = f"{'(' if self.low_open else '['}{_num(self.low)}, {_num(self.high)}{')' if self.high_open else ']'}"
        return f"{text} {self.unit}".rstrip()


def _num(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def positive(high: float, unit: str = "") -> Range:
    return Range(0.0, high, low_open=True, unit=unit)


def at_least(low: float, high: float, unit: str = "") -> Range:
    return Range(low, high, unit=unit)


MAX_NESTING = 32  # levels of tables, dotted keys and arrays in a config or experiment file (they use 4)
MAX_ACTIONS = 64  # the planners' action set (the paper's has 4)
_TOML_STRINGS = re.compile(r'"""[\s\S]*?"""|\'\'\'[\s\S]*?\'\'\'|"(?:\\.|[^"\\\n])*"|\'[^\'\n]*\'|#[^\n]*')


_TOML_HEADER = re.compile(r"^\s*\[\[?[^\[\],=]*\]\]?\s*$")


def nesting_problem(text: str, keys: bool = True) -> str | None:
    """Why a TOML (or JSON) text nests too deeply to be a config, or None; read before parsing it
    (Python's TOML parser takes quadratic time and memory on long dotted keys, and recurses on
    nested arrays and tables until RecursionError). `keys=False`: a value alone (`--set`)."""
    code = _TOML_STRINGS.sub('""', text)
    depth = deepest = 0
    for char in code:
        if char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    if deepest > MAX_NESTING:
        return f"arrays or tables nested {deepest} deep"
    for line in code.splitlines() if keys else ():
        key = line.partition("=")[0] if "=" in line else line if _TOML_HEADER.match(line) else ""
        if key.count(".") >= MAX_NESTING:
            return f"a key of {key.count('.') + 1} dotted parts"
    return None


PROBABILITY = Range(0.0, 1.0)
HOUR = 3600.0

LIMITS: dict[str, Range] = {
    "actions": Range(-20.0, 20.0, unit="m/s^2"),
    "world.density": Range(0.0, 1.0, low_open=True, unit="vehicles/s"),
    "world.speed_limit": positive(70.0, "m/s"),
    "world.main_road_length": at_least(30.0, 5000.0, "m"),
    "world.minor_road_length": at_least(20.0, 5000.0, "m"),
    "world.lane_width": at_least(2.0, 10.0, "m"),
    "world.step_length": Range(0.001, 1.0, unit="s"),
    "world.warmup": at_least(0.0, HOUR, "s"),
    "world.timeout": positive(HOUR, "s"),
    "world.goal_margin": at_least(0.0, 100.0, "m"),
    "world.ego_length": Range(1.0, 20.0, unit="m"),
    "world.ego_width": Range(0.5, 5.0, unit="m"),
    "world.ego_max_speed": positive(70.0, "m/s"),
    "world.idm.accel": positive(20.0, "m/s^2"),
    "world.idm.decel": positive(20.0, "m/s^2"),
    "world.idm.emergency_decel": positive(50.0, "m/s^2"),
    "world.idm.tau": positive(10.0, "s"),
    "world.idm.min_gap": at_least(0.0, 50.0, "m"),
    "world.idm.delta": positive(20.0),
    "world.idm.sigma": PROBABILITY,
    "world.idm.speed_factor": positive(3.0),
    "world.idm.speed_dev": at_least(0.0, 1.0),
    "world.idm.length": Range(1.0, 30.0, unit="m"),
    "world.idm.width": Range(0.5, 5.0, unit="m"),
    "world.idm.reaction_time": positive(10.0, "s"),
    "world.idm.ignore_junction_foe_prob": PROBABILITY,
    "world.kinds.blind": PROBABILITY,
    "world.kinds.distracted": PROBABILITY,
    "world.kinds.distracted_ignore": PROBABILITY,
    "sensor.sigma_p": at_least(0.0, 100.0, "m"),
    "sensor.sigma_v": at_least(0.0, 100.0, "m/s"),
    "sensor.range": positive(10000.0, "m"),
    "belief.sigma_cv": positive(100.0),
    "belief.sigma_ca": positive(100.0),
    "belief.p_stay": Range(0.0, 1.0, low_open=True),
    "belief.mu0_cv": PROBABILITY,
    "belief.prior_sigma_a": positive(100.0, "m/s^2"),
    "belief.sigma_v_cross": positive(100.0, "m/s"),
    "belief.noise_scale": positive(100.0),
    "belief.horizons": at_least(1, 200, "steps"),
    "belief.prediction_dt": Range(0.01, 10.0, unit="s"),
    "belief.kind_sigma_a": positive(100.0, "m/s^2"),
    "belief.kind_forgetting": PROBABILITY,
    "belief.kind_reaction": at_least(0.0, 10.0, "s"),
    "ttc.threshold": positive(100.0, "s"),
    "ttc.consecutive": at_least(1, 1000, "decisions"),
    "ttc.period": positive(10.0, "s"),
    "ttc.idm_accel": positive(20.0, "m/s^2"),
    "ttc.idm_decel": positive(20.0, "m/s^2"),
    "ttc.idm_tau": positive(10.0, "s"),
    "ttc.idm_min_gap": at_least(0.0, 50.0, "m"),
    "random.period": positive(10.0, "s"),
    "planner.queries": at_least(1, 100_000),
    "planner.depth": at_least(1, 200, "steps"),
    "planner.exploration": at_least(0.0, 1e6),
    "planner.pw_alpha": PROBABILITY,
    "planner.pw_k": positive(1000.0),
    "planner.discount": Range(0.0, 1.0, low_open=True),
    "planner.period": positive(10.0, "s"),
    "planner.lateral_noise": at_least(0.0, 10.0),
    "planner.yield_min_gap": at_least(0.0, 50.0, "m"),
    "planner.yield_max_decel": positive(50.0, "m/s^2"),
    "pomcpow.queries": at_least(1, 100_000),
    "pomcpow.depth": at_least(1, 200, "steps"),
    "pomcpow.exploration": at_least(0.0, 1e6),
    "pomcpow.obs_k": positive(1000.0),
    "pomcpow.obs_alpha": PROBABILITY,
    "pomcpow.obs_sigma_p": positive(100.0, "m"),
    "pomcpow.obs_sigma_v": positive(100.0, "m/s"),
    "pomcpow.substeps": at_least(1, 100),
    "pomcpow.politeness": at_least(0.0, 1e6),
    "pomcpow.waiting_cost": at_least(0.0, 1e6),
    "pomcpow.braking_cost": at_least(0.0, 1e6),
    "pomcpow.braking_threshold": positive(20.0, "m/s^2"),
    "pomcpow.rollout_threshold": at_least(0.0, 100.0, "s"),
    "pomcpow.rollout_politeness": PROBABILITY,
    "pomcpow.entry_gap": at_least(0.0, 100.0, "s"),
    "pomcpow.tie_margin": at_least(0.0, 100.0),
    "pomcpow.tie_tolerance": at_least(0.0, 1e6),
    "pomcpow.drivers.accel": positive(20.0, "m/s^2"),
    "pomcpow.drivers.decel": positive(20.0, "m/s^2"),
    "pomcpow.drivers.tau": positive(10.0, "s"),
    "pomcpow.drivers.min_gap": at_least(0.0, 50.0, "m"),
    "pomcpow.drivers.delta": positive(20.0),
    "pomcpow.drivers.max_decel": positive(50.0, "m/s^2"),
    "pomcpow.drivers.desired_speed": positive(100.0, "m/s"),
    "pomcpow.drivers.desired_speed_dev": at_least(0.0, 50.0, "m/s"),
    "pomcpow.drivers.accel_noise": at_least(0.0, 20.0, "m/s^2"),
    "pomcpow.drivers.surprise_prob": PROBABILITY,
    "pomcpow.drivers.surprise_noise": at_least(0.0, 20.0, "m/s^2"),
    "pomcpow.drivers.commit_offset": Range(-50.0, 50.0, unit="m"),
    "pomcpow.drivers.conflict_offset": Range(-50.0, 50.0, unit="m"),
    "pomcpow.drivers.yield_margin": Range(-10.0, 100.0, unit="s"),
    "pomcpow.drivers.desired_cap": at_least(0.0, 100.0, "m/s"),
    "pomcpow.drivers.clear_offset": Range(-50.0, 50.0, unit="m"),
    "pomcpow.drivers.merge_offset": Range(-50.0, 50.0, unit="m"),
    "pomcpow.drivers.yield_prob": PROBABILITY,
    "pomcpow.drivers.yield_spread": at_least(0.0, 50.0, "m"),
    "pomcpow.drivers.yield_decel_limit": at_least(0.0, 100.0, "m/s^2"),
    "pomcpow.drivers.reaction_steps": at_least(1, 100, "steps"),
    "occlusion.building_prob": PROBABILITY,
    "occlusion.building_width_min": at_least(0.0, 500.0, "m"),
    "occlusion.building_width_max": at_least(0.0, 500.0, "m"),
    "occlusion.building_depth_min": at_least(0.0, 500.0, "m"),
    "occlusion.building_depth_max": at_least(0.0, 500.0, "m"),
    "occlusion.setback_main_min": at_least(0.0, 500.0, "m"),
    "occlusion.setback_main_max": at_least(0.0, 500.0, "m"),
    "occlusion.setback_minor_min": at_least(0.0, 500.0, "m"),
    "occlusion.setback_minor_max": at_least(0.0, 500.0, "m"),
    "occlusion.width_fractions": Range(0.0, 1.0, low_open=True),
    "occlusion.parked_prob": PROBABILITY,
    "occlusion.parked_from": at_least(0.0, 1000.0, "m"),
    "occlusion.parked_to": at_least(0.0, 1000.0, "m"),
    "occlusion.rays": at_least(8, 10_000, "rays"),
    "occlusion.coast_sigma": at_least(0.0, 1000.0, "m"),
    "occlusion.phantoms": at_least(0, 1000, "cars"),
    "occlusion.creep_speed": positive(20.0, "m/s"),
    "occlusion.creep_limit": at_least(0.0, 20.0, "m"),
    "occlusion.view_margin": at_least(0.0, 100.0, "s"),
    **{f"reward.{name}": Range(-1e6, 1e6) for name in
       ("collision", "accelerate", "maintain", "moderate_brake", "strong_brake", "crossing")},
}


MAX_ITEMS = {"actions": MAX_ACTIONS}  # the longest list a field may hold (every episode header carries it)
MAY_BE_EMPTY = frozenset({"occlusion.width_fractions"})  # lists whose empty value means "not used"


def leaves(config: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted key, value) of every field of a (nested) config dataclass, in declaration order."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from leaves(value, f"{key}.")
        else:
            yield key, value


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def field_problem(key: str, value: Any, limits: dict[str, Range] = LIMITS) -> str | None:
    """Why this field's value is refused (one line naming key, value and what is allowed), or None."""
    if isinstance(value, tuple):
        if not value and key not in MAY_BE_EMPTY:
            return f"{key}=[] is empty: give at least one value"
        if len(value) > MAX_ITEMS.get(key, len(value)):
            return f"{key} has {len(value):,} values: give at most {MAX_ITEMS[key]}"
        for item in value:
            problem = field_problem(key, item, limits)
            if problem is not None:
                return f"{problem} (in {key}={list(value)})"
        return None
    if not is_number(value):
        return None
    allowed = limits.get(key)
    if not math.isfinite(value):
        return f"{key}={value} is not a finite number" + (f": allowed {allowed}" if allowed else "")
    if allowed is not None and not allowed.allows(value):
        return f"{key}={value} is outside the allowed range {allowed}"
    return None


def _multiple(value: float, step: float) -> bool:
    ratio = value / step
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio)


def _periods(config: Any) -> Iterator[str]:
    step = config.world.step_length
    for key in ("ttc.period", "random.period", "planner.period", "world.idm.reaction_time"):
        section, name = key.rsplit(".", 1)
        node = config
        for part in section.split("."):
            node = getattr(node, part)
        value = getattr(node, name)
        if not _multiple(value, step):
            yield f"{key}={value} must be a positive multiple of world.step_length={step}"


POLICY_PERIOD = positive(10.0, "s")


def _policy_period(config: Any) -> Iterator[str]:
    """An external policy's period (policy_config.period), when given: in range, on the SUMO step."""
    period = config.policy_config.get("period")
    if period is None:
        return
    if not is_number(period) or not POLICY_PERIOD.allows(period):
        yield f"policy_config.period={period!r} is outside the allowed range {POLICY_PERIOD}"
    elif not _multiple(period, step := config.world.step_length):
        yield f"policy_config.period={period} must be a positive multiple of world.step_length={step}"


def _actions(config: Any) -> Iterator[str]:
    if len(set(config.actions)) != len(config.actions):
        yield f"actions={list(config.actions)} repeats a value: give each acceleration once"


def _decelerations(config: Any) -> Iterator[str]:
    idm = config.world.idm
    if idm.emergency_decel < idm.decel:
        yield (f"world.idm.emergency_decel={idm.emergency_decel} is below world.idm.decel={idm.decel}: "
               "the emergency deceleration must be at least the comfortable one")


def _kinds(config: Any) -> Iterator[str]:
    kinds = config.world.kinds
    if kinds.blind + kinds.distracted > 1.0 + 1e-9:
        yield (f"world.kinds.blind={kinds.blind} and world.kinds.distracted={kinds.distracted} add up to more "
               "than 1: the shares of the kinds (the rest yield) must sum to at most 1")


def _occlusion_ranges(config: Any) -> Iterator[str]:
    """Each drawn occlusion quantity's minimum at most its maximum."""
    occ = config.occlusion
    for low, high in (("building_width_min", "building_width_max"), ("building_depth_min", "building_depth_max"),
                      ("setback_main_min", "setback_main_max"), ("setback_minor_min", "setback_minor_max"),
                      ("parked_from", "parked_to")):
        if getattr(occ, low) > getattr(occ, high):
            yield (f"occlusion.{low}={getattr(occ, low)} is above occlusion.{high}={getattr(occ, high)}: "
                   "give a minimum at most the maximum")



RELATIONS: list[Callable[[Any], Iterator[str]]] = [_periods, _policy_period, _actions, _decelerations, _kinds,
                                                   _occlusion_ranges]


def problems(config: Any) -> Iterator[str]:
    """Every reason the config is refused, fields first (each in declaration order), then relations."""
    for key, value in leaves(config):
        problem = field_problem(key, value)
        if problem is not None:
            yield problem
    for relation in RELATIONS:
        yield from relation(config)
