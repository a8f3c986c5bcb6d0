"""The beyond-the-paper trade-off figure and its dominance check, on per-episode rows whose answer
is known (the figure code reads the same frame `intersect metrics` aggregates)."""

from __future__ import annotations

from pathlib import Path

import polars as pl

from analysis.figures import beyond_tradeoff, dominance, tradeoff_table


def rows(policy: str, n: int, time: float, braking: float, collisions: int = 0, waiting: float = 0.0,
         near: float | None = None, **config: float) -> list[dict]:
    return [{"policy": policy, "scenario": "right", "density": 0.2, "collision": i < collisions,
             "success": i >= collisions, "timeout": False, "ego_at_fault": False,
             "time_to_cross": None if i < collisions else time + 0.01 * (i % 3),
             "braking_time": braking + 0.01 * (i % 2), "waiting_time": waiting,
             "braking_near": braking if near is None else near, "duration": time,
             **{f"config.{k.replace('__', '.')}": v for k, v in config.items()}} for i in range(n)]


def frame() -> pl.DataFrame:
    data = (rows("ttc", 30, 4.8, 0.8, collisions=1, ttc__threshold=1.5)  # fast but collides: not counted
            + rows("ttc", 30, 6.0, 0.5, waiting=0.1, ttc__threshold=3.0)
            + rows("ttc", 30, 8.3, 0.2, near=0.0, ttc__threshold=4.5)  # its braking all far out
            + rows("pomcpow", 30, 5.0, 0.45, waiting=0.3, pomcpow__politeness=2.0, pomcpow__waiting_cost=2.0,
                   pomcpow__braking_cost=0.0, pomcpow__drivers__max_decel=4.5)
            + rows("pomcpow", 30, 4.5, 0.3, collisions=2, pomcpow__politeness=0.0, pomcpow__waiting_cost=0.0,
                   pomcpow__braking_cost=0.0, pomcpow__drivers__max_decel=4.5)
            + rows("pomcpow", 30, 7.9, 0.19, near=0.05, pomcpow__politeness=2.0, pomcpow__waiting_cost=2.0,
                   pomcpow__braking_cost=0.0, pomcpow__drivers__max_decel=1.5))
    return pl.DataFrame(data, infer_schema_length=None)


def test_each_collision_free_threshold_is_checked_against_collision_free_settings() -> None:
    check = dominance(tradeoff_table(frame()))
    assert check["ttc_threshold"].to_list() == [3.0, 4.5]  # 1.5 s collided: no claim about it
    by = dict(zip(check["ttc_threshold"], check["dominated_by"], strict=True))
    # 3.0 s: the fastest collision-free setting that brakes no more (not the colliding faster one)
    assert by[3.0] == "pomcpow p=2.0 w=2.0 b=0.0 d=4.5"
    assert by[4.5] == "pomcpow p=2.0 w=2.0 b=0.0 d=1.5"
    assert check["dominating_settings"].to_list() == [1, 1]  # d=1.5 is slower than 3.0 s
    # waiting imposed is set beside the criterion, not part of it: 3.0 s waits less than its dominator
    assert dict(zip(check["ttc_threshold"], check["also_waiting"], strict=True)) == {3.0: False, 4.5: True}
    # on braking within the sensor's range 4.5 s imposes none, which d=1.5's 0.05 s does not match
    assert dict(zip(check["ttc_threshold"], check["dominated_by_near"], strict=True)) == {
        3.0: "pomcpow p=2.0 w=2.0 b=0.0 d=4.5", 4.5: None}


def test_an_undominated_threshold_is_reported_as_such() -> None:
    data = frame().filter(~((pl.col("policy") == "pomcpow") & (pl.col("config.pomcpow.drivers.max_decel") == 1.5)))
    check = dominance(tradeoff_table(data))
    assert check.filter(pl.col("ttc_threshold") == 4.5)["dominated_by"].to_list() == [None]


def test_the_figure_and_its_tables_are_written(tmp_path: Path) -> None:
    written = beyond_tradeoff(frame(), tmp_path)
    assert [p.name for p in written] == ["beyond_tradeoff.png", "beyond_tradeoff.csv", "beyond_dominance.csv"]
    assert all(p.stat().st_size > 0 for p in written)
    table = pl.read_csv(tmp_path / "beyond_tradeoff.csv")
    assert set(table["label"]) >= {"TTC 3.0", "pomcpow p=2.0 w=2.0 b=0.0 d=1.5"}
    assert beyond_tradeoff(frame().filter(pl.col("policy") == "ttc"), tmp_path / "none") == []


def test_a_setting_off_its_default_yield_margin_is_a_point_of_its_own() -> None:
    """Two pomcpow settings alike but for the drivers' yield margin are two points, the one off the
    default named by it; recordings made before the field existed read as the default."""
    weights = {"pomcpow__politeness": 20.0, "pomcpow__waiting_cost": 2.0, "pomcpow__braking_cost": 20.0,
               "pomcpow__drivers__max_decel": 1.0}
    data = (rows("pomcpow", 10, 8.0, 0.34, **weights)
            + rows("pomcpow", 10, 8.2, 0.28, pomcpow__drivers__yield_margin=5.0, **weights))
    labels = sorted(tradeoff_table(pl.DataFrame(data, infer_schema_length=None))["label"])
    assert labels == ["pomcpow p=20.0 w=2.0 b=20.0 d=1.0", "pomcpow p=20.0 w=2.0 b=20.0 d=1.0 ym=5.0"]
