"""The config as its own schema: each field carries its unit and allowed range beside its default
(`setting`), and one generic check refuses a value outside it in one line naming the key, the value
and the range. Relations between fields are intersect.limits'.

Upper bounds are generous: they keep out values that cannot be meant (a 10-hour episode, a million
queries per decision) and would only exhaust memory.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal


@dataclass(frozen=True)
class Range:
    """An interval of allowed values; `low_open`/`high_open` exclude the end itself."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    unit: str | None = None  # None: not declared; DIMENSIONLESS: a pure number

    def allows(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def interval(self) -> str:
        return f"{'(' if self.low_open else '['}{_num(self.low)}, {_num(self.high)}{')' if self.high_open else ']'}"

    def __str__(self) -> str:
        return f"{self.interval()} {self.unit or ''}".rstrip()


def _num(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


DIMENSIONLESS = ""  # the unit of a pure number (a share, a count of nothing in particular, a weight of rewards)


def positive(high: float, unit: str | None = None) -> Range:
    return Range(0.0, high, low_open=True, unit=unit)


def at_least(low: float, high: float, unit: str | None = None) -> Range:
    return Range(low, high, unit=unit)


PROBABILITY = Range(0.0, 1.0, unit=DIMENSIONLESS)
HOUR = 3600.0


def setting(default: Any, allowed: Range | None = None, *, unit: str | None = None, may_be_empty: bool = False,
            interval: bool = False) -> Any:
    """A config field's default with its range (whose unit is the field's) or, for a non-numeric
    field, its unit alone; `may_be_empty`: a list whose empty value means "not used"; `interval`:
    a [low, high] pair a quantity is drawn from, both ends in the range and low <= high."""
    unit = allowed.unit if allowed is not None else unit
    return dataclasses.field(default=default, metadata={"range": allowed, "unit": unit, "may_be_empty": may_be_empty,
                                                        "interval": interval})


@dataclass(frozen=True)
class Key:
    """One leaf of the schema: its dotted name, its value, and what the field declares."""

    name: str
    value: Any
    field: dataclasses.Field[Any]
    hint: Any

    @property
    def range(self) -> Range | None:
        return self.field.metadata.get("range")

    @property
    def unit(self) -> str:
        return self.field.metadata.get("unit") or ""

    @property
    def unit_declared(self) -> bool:
        """Whether the field says its unit (DIMENSIONLESS included); a non-numeric field has none."""
        return self.field.metadata.get("unit") is not None

    @property
    def may_be_empty(self) -> bool:
        return self.field.metadata.get("may_be_empty", False)

    @property
    def interval(self) -> bool:
        return self.field.metadata.get("interval", False)

    def allowed(self) -> str:
        """What the field may hold, in words: its interval, its choices, or its type."""
        if self.range is not None:
            return f"[low, high] in {self.range.interval()}" if self.interval else self.range.interval()
        if typing.get_origin(self.hint) is Literal:
            return " | ".join(map(str, typing.get_args(self.hint)))
        return {bool: "true | false", str: "text"}.get(self.hint, "")


def keys(config: Any, prefix: str = "") -> Iterator[Key]:
    """Every leaf field of a (nested) config dataclass, in declaration order."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from keys(value, f"{prefix}{f.name}.")
        else:
            yield Key(f"{prefix}{f.name}", value, f, hints[f.name])


def undeclared(config: Any) -> Iterator[str]:
    """Every key that does not say what it holds: a number (or list of numbers) without a range
    or a unit (DIMENSIONLESS counts as one), or another value without its choices. `policy_config`,
    an external policy's table, is its policy's to declare."""
    for key in keys(config):
        if key.name == "policy_config":
            continue
        numeric = is_number(key.value) or isinstance(key.value, tuple)
        if numeric and (key.range is None or not key.unit_declared) or not numeric and not key.allowed():
            yield key.name


def leaves(config: Any) -> Iterator[tuple[str, Any]]:
    """(dotted key, value) of every field of a (nested) config dataclass, in declaration order."""
    for key in keys(config):
        yield key.name, key.value


def ranges(config: Any) -> dict[str, Range]:
    """The declared range of every field that has one, by dotted key."""
    return {key.name: key.range for key in keys(config) if key.range is not None}


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


MAX_ACTIONS = 64  # the planners' action set (the paper's has 4)
MAX_ITEMS = {"actions": MAX_ACTIONS}  # the longest list a field may hold (every episode header carries it)


def field_problem(key: str, value: Any, limits: Mapping[str, Range], may_be_empty: bool = False,
                  interval: bool = False) -> str | None:
    """Why this field's value is refused (one line naming key, value and what is allowed), or None."""
    if interval:
        return interval_problem(key, value, limits)
    if isinstance(value, tuple):
        if not value and not may_be_empty:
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


def interval_problem(key: str, value: Any, limits: Mapping[str, Range]) -> str | None:
    """Why an interval field's value is refused: not two numbers, either end outside the range, or
    its low end above its high end."""
    if not isinstance(value, tuple) or len(value) != 2:
        shown = list(value) if isinstance(value, tuple) else value
        return f"{key}={shown} is not an interval: give two numbers [low, high], for example {key}=[5, 20]"
    problem = field_problem(key, value, limits)
    if problem is not None:
        return problem
    low, high = value
    if low > high:
        return f"{key}={list(value)} has its low end above its high end: give [low, high] with low <= high"
    return None


def field_problems(config: Any) -> Iterator[str]:
    """Every field outside its declared range, in declaration order."""
    for key in keys(config):
        limits = {key.name: key.range} if key.range is not None else {}
        problem = field_problem(key.name, key.value, limits, key.may_be_empty, key.interval)
        if problem is not None:
            yield problem
