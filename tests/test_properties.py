"""Property-based (hypothesis): any override is accepted within its declared range or refused with
one ConfigError line, and any damaged recording is read or refused with RecordingError, never
another exception."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from intersect.config import ConfigError, EpisodeConfig, parse_overrides, with_overrides
from intersect.limits import problems
from intersect.policies.registry import settle
from intersect.schema import is_number, leaves, ranges
from recordings.format.mcap_reader import RecordingError, read_episode
from recordings.rerun.rrd_reader import read_rrd

KEYS = [key for key, _ in leaves(EpisodeConfig())]
SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12), st.booleans(),
                    st.text(max_size=8), st.sampled_from(["right", "left", "ttc", "pomcp", "exit", "goal"]))
VALUES = st.one_of(SCALARS, st.lists(st.one_of(st.floats(-30, 30), st.integers(-30, 30)), max_size=6))
LIMITS = ranges(EpisodeConfig())
FIXTURE = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def assert_in_range(config: EpisodeConfig) -> None:
    assert next(problems(config), None) is None
    for key, value in leaves(config):
        for item in value if isinstance(value, tuple) else (value,):
            if is_number(item):
                assert math.isfinite(item) and (key not in LIMITS or LIMITS[key].allows(item)), (key, item)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(KEYS), VALUES, min_size=1, max_size=4))
def test_any_override_is_accepted_in_range_or_refused_in_one_line(overrides: dict[str, Any]) -> None:
    try:
        config = settle(with_overrides(EpisodeConfig(), overrides))
    except ConfigError as err:
        assert str(err) and "\n" not in str(err)
        return
    assert_in_range(config)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(KEYS), st.text(max_size=20))
def test_any_set_text_is_accepted_in_range_or_refused_in_one_line(key: str, text: str) -> None:
    try:
        config = settle(with_overrides(EpisodeConfig(), parse_overrides([f"{key}={text}"])))
    except ConfigError as err:
        assert str(err) and "\n" not in str(err)
        return
    assert_in_range(config)


def damage(data: bytes, cut: float | None, flips: list[tuple[float, int]]) -> bytes:
    out = bytearray(data[:int(len(data) * cut)] if cut is not None else data)
    for where, bit in flips:
        if out:
            out[int(where * (len(out) - 1))] ^= 1 << bit
    return bytes(out)


DAMAGE = (st.one_of(st.none(), st.floats(0.0, 0.999)),
          st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 7)), min_size=0, max_size=3))


@FIXTURE
@given(*DAMAGE)
def test_a_damaged_mcap_reads_or_is_refused_as_a_recording_error(ttc_run: Path, tmp_path_factory: Any,
                                                                 cut: float | None,
                                                                 flips: list[tuple[float, int]]) -> None:
    original = sorted((ttc_run / "episodes").glob("*.mcap"))[0].read_bytes()
    target = tmp_path_factory.mktemp("mcap") / "ep.mcap"
    target.write_bytes(damage(original, cut, flips))
    try:
        recording = read_episode(target)
        recording.header, recording.summary  # noqa: B018 - the accessors must not raise either
        for topic in recording.messages:
            recording.records(topic)
    except RecordingError as err:
        assert str(target) in str(err) and "\n" not in str(err)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(*DAMAGE)
def test_a_damaged_rrd_reads_or_is_refused_as_a_recording_error(ttc_run: Path, tmp_path_factory: Any,
                                                                cut: float | None,
                                                                flips: list[tuple[float, int]]) -> None:
    original = sorted((ttc_run / "episodes").glob("*.rrd"))[0].read_bytes()
    target = tmp_path_factory.mktemp("rrd") / "ep.rrd"
    target.write_bytes(damage(original, cut, flips))
    try:
        read_rrd(target).properties()
    except RecordingError as err:
        assert str(target) in str(err)
