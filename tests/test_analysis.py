"""The new metrics on synthetic recordings with known answers (through the real McapRecorder), the
grouping and its intervals, and the parquet cache."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from analysis import cache
from analysis.aggregate import group_metrics, rows_frame
from analysis.metrics import collision_type, episode_row
from analysis.statistics import wilson
from analysis.tables import render
from intersect.config import EpisodeConfig, to_dict
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from intersect.seeds import EpisodeSeeds
from intersect.state import CarState, EgoState, WorldState
from recordings.format.mcap_writer import McapRecorder
from recordings.format.run import RunDirectory

DT = 0.05
LINE = np.linspace(-10, 30, 81)
# a straight path north along x = 1.6 (s = y), junction between s = 0 and s = 10
PATH = EgoPath(LINE, np.full(81, 1.6), LINE, np.full(81, math.pi / 2), 0.0, 10.0, 20.0)
LANE_Y = 5.0  # an eastbound lane crossing the path: the ego overlaps it for s in [4.5, 10], x in [0.7, 2.5]


def write(path: Path, egos: list[tuple[float, float, float]], cars: list[list[CarState]],
          outcome: str = "success", config: EpisodeConfig | None = None, other: str | None = None) -> None:
    """One step per (s, speed, accel) of the ego, with the given cars."""
    config = config or EpisodeConfig()
    recorder = McapRecorder(path)
    recorder.begin(EpisodeHeader(path.stem, to_dict(config), EpisodeSeeds.derive(1), PATH, {}, 0.0))
    last = len(egos) - 1
    for k, ((s, v, a), step_cars) in enumerate(zip(egos, cars, strict=True)):
        ego = EgoState(s, 1.6, s - 2.25, math.pi / 2, v, a, 4.5, 1.8)
        events = (Event(k * DT, k, outcome, other),) if k == last else ()
        recorder.on_step(StepRecord(WorldState(round(k * DT, 9), k, ego, tuple(step_cars)), events=events))
    t_end = round(last * DT, 9)
    recorder.end(EpisodeResult(path.stem, outcome, t_end, t_end if outcome == "success" else None,  # type: ignore[arg-type]
                               other if outcome == "collision" else None, last, 0, 0.1))


def car(x: float, speed: float, name: str = "a", accel: float = 0.0) -> CarState:
    return CarState(name, x, LANE_Y, 0.0, speed, accel, 5.0, 1.8)


def test_min_ttc_of_a_crossing_conflict(tmp_path: Path) -> None:
    # ego front at s=0.5 going 2 m/s: in the area 2.0 s .. 4.75 s; car (front -17.5) at 10 m/s: 1.82 .. 2.5 s
    write(tmp_path / "e.mcap", [(0.5, 2.0, 0.0)], [[car(-20.0, 10.0)]])
    row = episode_row(tmp_path / "e.mcap")
    assert row["min_ttc"] == pytest.approx(2.0)
    assert row["min_ttc_car"] == "a"


def test_no_ttc_when_the_ego_waits_or_the_car_has_passed(tmp_path: Path) -> None:
    write(tmp_path / "w.mcap", [(0.0, 0.0, 0.0)], [[car(-20.0, 10.0)]])
    write(tmp_path / "p.mcap", [(0.5, 2.0, 0.0)], [[car(10.0, 10.0)]])
    assert episode_row(tmp_path / "w.mcap")["min_ttc"] is None
    assert episode_row(tmp_path / "p.mcap")["min_ttc"] is None


def test_post_encroachment_time(tmp_path: Path) -> None:
    # ego at 10 m/s from s=0.5 occupies the area until t=0.95 s; the car's front reaches x=0.7 after 2.82 s
    steps = range(70)
    egos = [(0.5 + 10 * k * DT, 10.0, 0.0) for k in steps]
    cars = [[car(-30.0 + 10 * k * DT, 10.0)] for k in steps]
    write(tmp_path / "e.mcap", egos, cars)
    row = episode_row(tmp_path / "e.mcap")
    assert row["min_pet"] == pytest.approx(2.85 - 0.95, abs=1e-6)
    assert row["min_pet_car"] == "a"
    assert row["min_ttc"] is None  # never on a collision course


def test_ego_comfort(tmp_path: Path) -> None:
    accels = [0.0, 0.0, 2.0, 2.0, -4.0, -4.0, 0.0]
    write(tmp_path / "e.mcap", [(0.0, 1.0, a) for a in accels], [[] for _ in accels])
    row = episode_row(tmp_path / "e.mcap")
    assert row["ego_max_decel"] == pytest.approx(4.0)
    assert row["ego_max_abs_jerk"] == pytest.approx(6.0 / DT)


def test_duration_counts_every_outcome(tmp_path: Path) -> None:
    write(tmp_path / "t.mcap", [(0.0, 0.0, 0.0)] * 21, [[] for _ in range(21)], outcome="timeout")
    row = episode_row(tmp_path / "t.mcap")
    assert row["duration"] == pytest.approx(1.0) and row["time_to_cross"] is None


def _box(x: float, y: float, heading: float, speed: float) -> CarState:
    return CarState("a", x, y, heading, speed, 0.0, 5.0, 1.8)


def test_collision_fault() -> None:
    ego_north = _box(0.0, 0.0, math.pi / 2, 3.0)
    assert collision_type(ego_north, _box(0.0, 3.0, 0.0, 5.0)) == "ego_struck"  # car crossing in front
    assert collision_type(ego_north, _box(-3.5, 0.5, 0.0, 8.0)) == "other_struck"  # car into the ego's side
    assert collision_type(_box(0, 0, math.pi / 2, 0.0), _box(-3.5, 0.5, 0.0, 8.0)) == "ego_stopped"
    assert collision_type(ego_north, _box(0.0, 3.0, 0.0, 0.0)) == "other_stopped"


def test_collision_row_is_at_fault(tmp_path: Path) -> None:
    # the ego drives north into a car standing across its path
    write(tmp_path / "c.mcap", [(4.0, 3.0, 0.0), (5.0, 3.0, 0.0)], [[car(1.6, 0.0)]] * 2, "collision", other="a")
    row = episode_row(tmp_path / "c.mcap")
    assert row["collision"] and row["collision_type"] == "other_stopped" and row["ego_at_fault"] is True
    assert row["collision_t"] == pytest.approx(DT)


def _run(root: Path, outcomes: list[str], config: EpisodeConfig) -> RunDirectory:
    run = RunDirectory(root)
    planned = run.create(config, 1, len(outcomes), rrd=False)
    for p, outcome in zip(planned, outcomes, strict=True):
        write(root / p.file, [(0.0, 0.0, 0.0)] * 11, [[car(-20.0, 10.0)]] * 11, outcome, config,
              other="a" if outcome == "collision" else None)
    return run


def test_grouping_by_config_fields_with_intervals(tmp_path: Path) -> None:
    _run(tmp_path / "a", ["success", "collision", "timeout", "success"], EpisodeConfig())
    _run(tmp_path / "b", ["success"] * 3, EpisodeConfig(policy="pomcp"))
    frame = cache.episodes([tmp_path / "a", tmp_path / "b"])
    rows = {r["policy"]: r for r in group_metrics(frame, ["policy", "planner.queries"])}
    ttc = rows["ttc"]
    assert ttc["episodes"] == 4 and ttc["planner.queries"] is None  # POMCP's setting: not the TTC rule's
    assert rows["pomcp"]["planner.queries"] == 2000
    assert ttc["collision_rate"] == 0.25 and ttc["collision_rate_ci"] == pytest.approx(list(wilson(1, 4)))
    assert ttc["time_to_cross_mean"] == pytest.approx(0.5) and ttc["duration_mean"] == pytest.approx(0.5)
    assert rows["pomcp"]["success_rate"] == 1.0
    json_row = group_metrics(frame, ["scenario"])[0]
    for key in ("policy", "scenario", "density", "episodes", "collision_rate", "success_rate", "timeout_rate",
                "time_to_cross_mean", "braking_time_mean", "waiting_time_mean"):
        assert key in json_row
    assert json_row["policy"] == "mixed"
    for fmt in ("table", "csv", "json", "markdown"):
        assert "ttc" in render(list(rows.values()), fmt)


def test_cache_reused_and_rebuilt_when_a_recording_changes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "run"
    run = _run(root, ["success", "timeout"], EpisodeConfig())
    first = cache.run_episodes(root)
    assert cache.cache_path(root).exists()
    computed: list[Path] = []
    real = cache.compute_rows

    def counting(paths: list[Path], workers: int | None = None) -> list[dict]:
        computed.extend(paths)
        return real(paths, workers)

    monkeypatch.setattr(cache, "compute_rows", counting)
    again = cache.run_episodes(root)
    assert computed == [] and again.equals(first)
    changed = root / run.planned()[1].file
    write(changed, [(0.0, 0.0, 0.0)] * 21, [[] for _ in range(21)], "timeout")  # rewritten: 1.0 s long
    rebuilt = cache.run_episodes(root)
    assert computed == [changed]
    assert rebuilt.filter(rebuilt["_name"] == changed.name)["duration"][0] == pytest.approx(1.0)


def test_rows_in_parallel_match_in_process(tmp_path: Path) -> None:
    _run(tmp_path / "r", ["success", "timeout", "collision"], EpisodeConfig())
    paths = cache.run_recordings(tmp_path / "r")
    monkey_from = cache.PARALLEL_FROM
    try:
        cache.PARALLEL_FROM = 1
        parallel = rows_frame(cache.compute_rows(paths, workers=2))
    finally:
        cache.PARALLEL_FROM = monkey_from
    serial = rows_frame(cache.compute_rows(paths, workers=1))
    assert parallel.drop("_mtime_ns").equals(serial.drop("_mtime_ns"))
