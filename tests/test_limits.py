"""Every numeric config field declares its range beside it (intersect.schema), checked once by
validate(): the edges of each range, non-finite values and the relations between fields, each
refused in one line naming key and value."""

from __future__ import annotations

import json
import math

import pytest

from intersect.config import ConfigError, EpisodeConfig, with_overrides
from intersect.schema import Range, is_number, leaves, ranges
from recordings.format.run import manifest_text, plan_episodes

NUMERIC = [key for key, value in leaves(EpisodeConfig()) if is_number(value) or isinstance(value, tuple)]
LIMITS = ranges(EpisodeConfig())


def test_every_numeric_field_declares_its_range() -> None:
    assert sorted(set(NUMERIC) - set(LIMITS)) == []  # a new field or section: give it setting(default, range)
    assert sorted(set(LIMITS) - set(NUMERIC)) == []  # a range only on a numeric field


def test_the_defaults_lie_inside_their_ranges() -> None:
    EpisodeConfig().validate()
    for key, value in leaves(EpisodeConfig()):
        for item in value if isinstance(value, tuple) else (value,):
            if key in LIMITS:
                assert LIMITS[key].allows(item), (key, item, LIMITS[key])


def outside(limit: Range) -> list[float]:
    """Values just outside the range (and the open ends themselves)."""
    span = max(abs(limit.low), abs(limit.high), 1.0)
    return [limit.low if limit.low_open else limit.low - 1e-6 * span,
            limit.high if limit.high_open else limit.high + 1e-6 * span]


EDGES = [(key, value) for key, limit in LIMITS.items() for value in outside(limit)]


def override(key: str, value: float) -> dict[str, object]:
    default = dict(leaves(EpisodeConfig()))[key]
    if isinstance(default, tuple):
        return {key: [value, *default[1:]]}
    if isinstance(default, int):  # the nearest integer outside the range
        return {key: math.ceil(value) + (1 if value == LIMITS[key].high else 0) if value >= LIMITS[key].high
                else math.floor(value) - (1 if value == LIMITS[key].low else 0)}
    return {key: value}


@pytest.mark.parametrize("key, value", EDGES, ids=[f"{k}={v:g}" for k, v in EDGES])
def test_a_value_just_outside_its_range_is_refused_naming_it(key: str, value: float) -> None:
    values = override(key, value)
    with pytest.raises(ConfigError) as refused:
        with_overrides(EpisodeConfig(), values)
    message = str(refused.value)
    assert key in message and "\n" not in message and str(LIMITS[key]) in message


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("key", [k for k, v in leaves(EpisodeConfig()) if isinstance(v, float)])
def test_non_finite_floats_are_refused(key: str, value: float) -> None:
    with pytest.raises(ConfigError, match="is not a finite number"):
        with_overrides(EpisodeConfig(), {key: value})


@pytest.mark.parametrize("overrides, words", [
    ({"ttc.period": 0.12}, "multiple of world.step_length"),
    ({"world.idm.reaction_time": 0.07}, "world.idm.reaction_time=0.07 must be a positive multiple"),
    ({"actions": [0.0, 0.0]}, "repeats a value"),
    ({"world.idm.emergency_decel": 3.0}, "below world.idm.decel"),
])
def test_relations_between_fields(overrides: dict[str, object], words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        with_overrides(EpisodeConfig(), overrides)


def test_the_episode_plan_is_lazy_and_the_manifest_streams_byte_identical() -> None:
    huge = plan_episodes(7, 10**9)  # made instantly: nothing is planned until asked for
    assert len(huge) == 10**9 and huge[-1].index == 10**9 - 1 and huge[5] == list(plan_episodes(7, 6))[5]
    head = {"format": "intersect-run/1", "run_seed": 7, "config": {"a": [1, 2]}, "rrd": True}
    for n in (0, 1, 4):
        planned = plan_episodes(7, n)
        whole = json.dumps({**head, "episodes": [p.to_dict() for p in planned]}, indent=1)
        assert "".join(manifest_text(head, planned)) == whole
