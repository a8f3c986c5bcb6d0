"""Metrics on recordings whose answers are known: synthetic steps through the real MCAP writer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from analysis.aggregate import episodes_frame, group_metrics
from analysis.metrics import braking_time, braking_time_near, traffic_max_decel, waiting_time
from analysis.statistics import mean_ci, wilson
from intersect.config import EpisodeConfig, to_dict
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from intersect.seeds import EpisodeSeeds
from intersect.state import CarState, EgoState, WorldState
from recordings.format.history import read_history
from recordings.format.mcap_writer import McapRecorder

DT = 0.05


def _write(path: Path, accels: list[float], speeds: list[float], outcome: str = "success",
           policy: str = "ttc", far_accel: float | None = None, config: EpisodeConfig | None = None) -> None:
    config = config or EpisodeConfig(policy=policy)  # type: ignore[arg-type]
    recorder = McapRecorder(path)
    line = np.linspace(-10, 30, 81)
    ego_path = EgoPath(line, np.full(81, 1.6), line, np.full(81, math.pi / 2), 0.0, 10.0, 20.0)
    recorder.begin(EpisodeHeader(path.stem, to_dict(config), EpisodeSeeds.derive(1), ego_path, {}, 0.0))
    for k, (a, v) in enumerate(zip(accels, speeds, strict=True)):
        ego = EgoState(0.0, 1.6, -9.45, math.pi / 2, 0.0, 0.0, 4.5, 1.8)
        cars = (CarState("a", -20.0, -1.6, 0.0, v, a, 5.0, 1.8),
                CarState("b", 40.0, 1.6, math.pi, 13.0, 0.0, 5.0, 1.8))
        if far_accel is not None:  # a car just entering the main road, 140 m out
            cars += (CarState("c", -140.0 + 13.0 * k * DT, -1.6, 0.0, 13.0, far_accel, 5.0, 1.8),)
        events = (Event(k * DT, k, outcome),) if k == len(accels) - 1 else ()
        recorder.on_step(StepRecord(WorldState(round(k * DT, 9), k, ego, cars), events=events))
    t_end = (len(accels) - 1) * DT
    recorder.end(EpisodeResult(path.stem, outcome, t_end,  # type: ignore[arg-type]
                               t_end if outcome == "success" else None,
                               "a" if outcome == "collision" else None, len(accels) - 1, 0, 0.1))


def test_braking_and_waiting_time_count_steps(tmp_path: Path) -> None:
    accels = [0.0] * 10 + [-3.0] * 7 + [-0.5] * 5 + [0.0] * 8  # 7 steps braking harder than 1 m/s^2
    speeds = [10.0] * 20 + [0.0] * 4 + [1.0] * 6  # 4 steps stopped
    _write(tmp_path / "e.mcap", accels, speeds)
    _, cars = read_history(tmp_path / "e.mcap").tracks
    assert braking_time(cars, DT) == pytest.approx(7 * DT)
    assert waiting_time(cars, DT) == pytest.approx(4 * DT)


def test_braking_near_leaves_out_cars_beyond_the_sensor_range(tmp_path: Path) -> None:
    accels = [0.0] * 10 + [-3.0] * 7 + [0.0] * 13  # car a, 20 m from the junction: 7 steps braking
    _write(tmp_path / "e.mcap", accels, [10.0] * 30, far_accel=-5.0)  # car c brakes at 5 m/s^2 throughout
    _, cars = read_history(tmp_path / "e.mcap").tracks
    assert braking_time(cars, DT) == pytest.approx(30 * DT)  # the paper's braking time counts car c
    assert braking_time_near(cars, DT, radius=100.0) == pytest.approx(7 * DT)
    assert traffic_max_decel(cars, radius=100.0) == pytest.approx(3.0)
    assert traffic_max_decel(cars, radius=200.0) == pytest.approx(5.0)
    row = episodes_frame([tmp_path / "e.mcap"]).row(0, named=True)  # the sensor's range, 100 m
    assert row["braking_near"] == pytest.approx(7 * DT) and row["traffic_max_decel"] == pytest.approx(3.0)


def test_episode_rows_and_group_rates(tmp_path: Path) -> None:
    flat = [0.0] * 20
    for i, outcome in enumerate(["success", "success", "collision", "timeout"]):
        _write(tmp_path / f"e{i}.mcap", flat, [10.0] * 20, outcome)
    _write(tmp_path / "r.mcap", flat, [10.0] * 20, "success", policy="random")
    frame = episodes_frame(sorted(tmp_path.glob("*.mcap")))
    rows = {r["policy"]: r for r in group_metrics(frame, ["policy"])}
    ttc = rows["ttc"]
    assert ttc["episodes"] == 4
    assert ttc["collision_rate"] == 0.25 and ttc["success_rate"] == 0.5 and ttc["timeout_rate"] == 0.25
    assert ttc["time_to_cross_mean"] == pytest.approx(19 * DT)  # over successes only
    lo, hi = ttc["collision_rate_ci"]
    assert lo < 0.25 < hi
    assert rows["random"]["episodes"] == 1
    with pytest.raises(KeyError):
        group_metrics(frame, ["no_such_field"])
    by_queries = group_metrics(frame, ["planner.queries"])
    assert [r["episodes"] for r in by_queries] == [5]


def test_intervals() -> None:
    lo, hi = wilson(0, 100)
    assert lo == pytest.approx(0.0, abs=1e-12) and 0.03 < hi < 0.04  # rule of three, roughly
    m, lo, hi = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and lo == pytest.approx(2 - 4.302652729911275 / math.sqrt(3))  # t, 2 dof
    assert hi - m == pytest.approx(m - lo)
    m, lo, hi = mean_ci([0.0] * 17 + [3.0, 4.0, 2.8], support=(0.0, math.inf))  # waiting times, mostly 0
    assert lo == 0.0 and hi > m > 0
    many = [float(x % 7) for x in range(10_000)]
    m, lo, hi = mean_ci(many)
    sd = float(np.std(many, ddof=1))
    assert hi - m == pytest.approx(1.96 * sd / 100, rel=1e-3)  # t -> normal for large N


def test_grouping_by_a_field_older_recordings_lack_counts_them_as_its_default() -> None:
    from analysis.aggregate import with_defaults

    frame = pl.DataFrame({
        "policy": ["pomcpow"] * 4, "scenario": ["left"] * 4, "density": [0.2] * 4,
        "collision": [False] * 4, "success": [True] * 4, "timeout": [False] * 4, "ego_at_fault": [False] * 4,
        "config.pomcpow.kind_belief": [None, None, False, True],  # two made before the field existed
    })
    rows = group_metrics(frame, by=["pomcpow.kind_belief"])
    assert {r["pomcpow.kind_belief"]: r["episodes"] for r in rows} == {True: 3, False: 1}
    assert with_defaults(frame, ["policy"]) is frame  # not a config field: left alone


def test_metrics_of_an_episode_in_memory_equal_those_of_its_file(tmp_path: Path) -> None:
    """history_of encodes as the writer does: a captured episode's metrics need no file."""
    from analysis.metrics import episode_metrics
    from intersect.config import with_overrides
    from intersect.episode import run_episode
    from recordings.format.history import history_of
    from recordings.format.memory import MemoryRecorder

    config = with_overrides(EpisodeConfig(), {"policy": "ttc", "world.density": 0.4, "world.timeout": 12.0})
    capture = MemoryRecorder()
    run_episode(config, 4, [capture, McapRecorder(tmp_path / "ep.mcap")], episode_id="ep")
    assert capture.header is not None and capture.result is not None
    in_memory = episode_metrics(history_of(capture.header, capture.records, capture.result))
    on_disk = episode_metrics(read_history(tmp_path / "ep.mcap"))
    assert in_memory.pop("file") == "<memory:ep>" and on_disk.pop("file") == str(tmp_path / "ep.mcap")
    assert in_memory == on_disk and in_memory["duration"] > 0


def test_a_policy_setting_names_only_its_own_policy_rows(tmp_path: Path) -> None:
    from dataclasses import replace

    base = EpisodeConfig(policy="pomcpow")
    configs = [replace(base, pomcpow=replace(base.pomcpow, kind_belief=kinds)) for kinds in (True, False)]
    configs += [replace(c, policy="ttc") for c in configs]  # TTC episodes recorded with either value
    paths = []
    for k, config in enumerate(configs):
        paths.append(tmp_path / f"ep-{k:05d}.mcap")
        _write(paths[-1], [0.0] * 5, [10.0] * 5, config=config)
    rows = group_metrics(episodes_frame(paths), ("policy", "pomcpow.kind_belief"), split=True)
    named = sorted((r["policy"], r["pomcpow.kind_belief"], r["episodes"]) for r in rows if r["policy"] == "pomcpow")
    assert named == [("pomcpow", False, 1), ("pomcpow", True, 1)]
    ttc = [r for r in rows if r["policy"] == "ttc"]  # the setting did not shape them: one row, the field empty
    assert [(r["pomcpow.kind_belief"], r["episodes"]) for r in ttc] == [(None, 2)]


def test_markdown_shows_the_columns_asked_for(ttc_run: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    chosen = runner.invoke(app, ["metrics", str(ttc_run), "--format", "markdown", "--columns", "success,min_ttc"])
    assert chosen.exit_code == 0, chosen.output
    header = chosen.stdout.splitlines()[0]
    assert header == "| policy | scenario | density | N | success % | min TTC (s) |"
    every = runner.invoke(app, ["metrics", str(ttc_run), "--format", "markdown"]).stdout.splitlines()[0]
    assert "collision %" in every and "braking (s)" in every  # without --columns: every column, as before
    by_kind = runner.invoke(app, ["metrics", str(ttc_run), "--format", "markdown", "--by",
                                  "policy,pomcpow.kind_belief", "--columns", "success"])
    assert by_kind.stdout.splitlines()[2].startswith("| ttc | - | right | 0.2 | 3 |"), by_kind.stdout  # not pomcpow's


def test_a_removed_key_at_the_kept_behaviour_pools_and_a_retired_variant_splits() -> None:
    """Runs recorded while `world.idm.sigma` existed (at 0.0, today's behaviour) pool with runs made
    since (which lack it); one that set another value ran a variant whose code is gone: its own row."""
    frame = pl.DataFrame({
        "policy": ["ttc"] * 5, "scenario": ["left"] * 5, "density": [0.2] * 5,
        "collision": [False] * 5, "success": [True] * 5, "timeout": [False] * 5, "ego_at_fault": [False] * 5,
        "config.world.idm.sigma": [0.0, 0.0, None, None, 0.5],
        "config.occlusion.parked_prob": [0.5, None, None, 0.25, None],  # kept whatever it held (ANY)
    })
    rows = group_metrics(frame, by=["policy"], split=True)
    assert {r.get("world.idm.sigma"): r["episodes"] for r in rows} == {None: 4, 0.5: 1}
    assert all("occlusion.parked_prob" not in r for r in rows)
