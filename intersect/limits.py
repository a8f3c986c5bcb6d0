"""The relations between config fields; each field's own range is declared beside it
(intersect.schema, `setting` in intersect/config.py). `EpisodeConfig.validate` runs `problems`
once, before anything is written.

Range, positive, at_least and field_problem stay importable from here: external policies declare
their settings' ranges with them (docs/policies.md).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from typing import Any

from intersect.schema import PROBABILITY, Range, at_least, field_problem, field_problems, is_number, positive

__all__ = ["MAX_NESTING", "PROBABILITY", "Range", "at_least", "field_problem", "is_number", "nesting_problem",
           "positive", "problems"]


MAX_NESTING = 32  # levels of tables, dotted keys and arrays in a config or experiment file (they use 4)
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


RELATIONS: list[Callable[[Any], Iterator[str]]] = [_periods, _policy_period, _actions, _decelerations, _kinds]


def problems(config: Any) -> Iterator[str]:
    """Every reason the config is refused, fields first (each in declaration order), then relations."""
    yield from field_problems(config)
    for relation in RELATIONS:
        yield from relation(config)
