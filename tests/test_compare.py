"""`intersect compare` on two real runs of the same seed, and `metrics` within the terminal."""

from __future__ import annotations

import json
import math
from pathlib import Path

import polars as pl
import pytest
from scipy import stats
from typer.testing import CliRunner

from analysis.cache import episodes
from analysis.compare import compare_frames, mcnemar_exact, paired_diff
from cli.main import app
from intersect.config import EpisodeConfig
from recordings.format.run import RunDirectory
from recordings.runner.local import run_batch

JSON_KEYS = ("pairs", "time_to_cross_diff_mean", "time_to_cross_diff_ci", "braking_time_diff_mean",
             "braking_time_diff_ci", "waiting_time_diff_mean", "waiting_time_diff_ci", "collision_mcnemar_p",
             "success_mcnemar_p", "outcome_changes")


def _run(root: Path, seed: int, episodes_: int, **ttc: float) -> Path:
    config = EpisodeConfig(scenario="right", policy="ttc").validate()
    if ttc:
        from intersect.config import with_overrides

        config = with_overrides(config, {f"ttc.{k}": v for k, v in ttc.items()})
    run_batch(config, root, RunDirectory(root).create(config, run_seed=seed, episodes=episodes_, rrd=False),
              rrd=False)
    return root


@pytest.fixture(scope="module")
def cautious(ttc_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared TTC run's traffic (seed 7), driven with a longer TTC threshold."""
    return _run(tmp_path_factory.mktemp("cautious"), 7, 3, threshold=7.0)


def test_mcnemar_exact_against_a_hand_computed_case() -> None:
    # 1 pair where only A collided, 6 where only B did: 2 * (C(7,0) + C(7,1)) / 2^7 = 16 / 128
    assert mcnemar_exact(1, 6) == pytest.approx(0.125, abs=1e-15)
    assert mcnemar_exact(6, 1) == pytest.approx(0.125, abs=1e-15)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 32)


def test_paired_intervals_match_scipy_on_a_real_pair_of_runs(ttc_run: Path, cautious: Path) -> None:
    a, b = episodes([ttc_run]), episodes([cautious])
    result = compare_frames(a, b)
    assert result.pairs == 3 and result.unpaired_a == result.unpaired_b == 0
    joined = a.join(b, on="seed", suffix="_b")
    checked = 0
    for name in ("braking_time", "waiting_time", "duration", "time_to_cross"):
        both = joined.filter(pl.col(name).is_not_null() & pl.col(f"{name}_b").is_not_null())
        x, y = both[name].to_numpy(), both[f"{name}_b"].to_numpy()
        diff = result.diffs[name]
        assert diff.n == len(x)
        assert diff.mean == pytest.approx(float((y - x).mean()), abs=1e-12)
        if len(x) >= 2 and (y - x).std() > 0:
            ci = stats.ttest_rel(y, x).confidence_interval(0.95)
            assert diff.ci == pytest.approx((ci.low, ci.high), rel=1e-9)
            checked += 1
    assert checked >= 2  # the check ran on real differences, not only on ties
    # a longer threshold waits for larger gaps: it never crosses sooner in the same traffic
    assert result.diffs["time_to_cross"].mean is not None and result.diffs["time_to_cross"].mean >= 0


def test_paired_diff_of_one_pair_has_no_interval() -> None:
    d = paired_diff([1.0], [3.5])
    assert d.mean == 2.5 and d.ci == (None, None) and d.n == 1


def test_compare_json_has_the_issue_keys_and_the_markdown_lists_changes(ttc_run: Path, cautious: Path) -> None:
    result = CliRunner().invoke(app, ["compare", str(ttc_run), str(cautious), "--format", "json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert all(k in out for k in JSON_KEYS)
    assert out["pairs"] == 3 and isinstance(out["outcome_changes"], list)
    assert 0 < out["collision_mcnemar_p"] <= 1 and 0 < out["success_mcnemar_p"] <= 1
    md = CliRunner().invoke(app, ["compare", str(ttc_run), str(cautious), "--format", "markdown"])
    assert md.exit_code == 0 and "| braking imposed (s) | 3 |" in md.stdout


def test_outcome_changes_name_both_episodes_and_the_command(ttc_run: Path) -> None:
    a = episodes([ttc_run])
    b = a.with_columns(pl.when(pl.col("episode_id") == "ep-00001").then(pl.lit("collision"))
                       .otherwise(pl.col("outcome")).alias("outcome"),
                       (pl.col("episode_id") == "ep-00001").alias("collision"))
    result = compare_frames(a, b)
    (change,) = result.outcome_changes
    assert (change.episode_a, change.outcome_a, change.outcome_b) == ("ep-00001", "success", "collision")
    assert change.command == f"intersect view {ttc_run}/episodes/ep-00001.rrd {ttc_run}/episodes/ep-00001.rrd"
    assert result.collision == {"a": 0, "b": 1, "a_only": 0, "b_only": 1}
    assert result.collision_mcnemar_p == 1.0 and math.isclose(result.success_mcnemar_p, 1.0)


def test_runs_sharing_no_seed_are_refused_in_one_line(ttc_run: Path, tmp_path: Path) -> None:
    other = _run(tmp_path / "other", 8, 1)
    result = CliRunner().invoke(app, ["compare", str(ttc_run), str(other)])
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1 and "share no episode seed" in result.stderr
    bad = CliRunner().invoke(app, ["compare", str(ttc_run), str(ttc_run), "--format", "csv"])
    assert bad.exit_code == 2 and "--format csv" in bad.stderr


@pytest.mark.parametrize("args", [[], ["--columns", "collision,success,min_ttc,peak_decel"]])
def test_metrics_table_fits_100_columns(ttc_run: Path, cautious: Path, args: list[str]) -> None:
    result = CliRunner().invoke(app, ["metrics", str(ttc_run), str(cautious), *args], env={"COLUMNS": "100"})
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 100, result.stdout
    assert "collision" in result.stdout and "waiting" in result.stdout if not args else "min TTC" in result.stdout


def test_metrics_wide_shows_intervals_and_machine_formats_keep_every_field(ttc_run: Path) -> None:
    wide = CliRunner().invoke(app, ["metrics", str(ttc_run), "--wide"], env={"COLUMNS": "100"})
    assert wide.exit_code == 0 and "peak decel (m/s2)" in wide.stdout and " [" in wide.stdout
    default = CliRunner().invoke(app, ["metrics", str(ttc_run)], env={"COLUMNS": "100"})
    assert " [" not in default.stdout and "min TTC" not in default.stdout
    md = CliRunner().invoke(app, ["metrics", str(ttc_run), "--format", "markdown"])
    assert md.stdout.splitlines()[0].count("|") == 16  # every column, as before
    for fmt in ("json", "csv"):
        full = CliRunner().invoke(app, ["metrics", str(ttc_run), "--format", fmt])
        narrowed = CliRunner().invoke(app, ["metrics", str(ttc_run), "--format", fmt, "--columns", "collision"])
        assert full.stdout == narrowed.stdout and "min_pet_mean_ci" in full.stdout
    bad = CliRunner().invoke(app, ["metrics", str(ttc_run), "--columns", "speed"])
    assert bad.exit_code == 2 and "unknown column 'speed'" in bad.stderr


def test_a_moved_run_names_its_files_where_they_are_now(ttc_run: Path, tmp_path: Path) -> None:
    import shutil

    episodes([ttc_run])  # the cache, written beside the run, keeps the paths of this place
    moved = Path(shutil.copytree(ttc_run, tmp_path / "moved"))  # copy2: sizes and mtimes kept, the cache reused
    a = episodes([moved])
    assert a["file"].str.starts_with(str(ttc_run)).all()  # what the cached rows say
    b = a.with_columns(pl.when(pl.col("episode_id") == "ep-00000").then(pl.lit("timeout"))
                       .otherwise(pl.col("outcome")).alias("outcome"))
    from analysis.cache import with_current_files

    (change,) = compare_frames(with_current_files(a, moved), b).outcome_changes
    assert change.file_a == str(moved / "episodes" / "ep-00000.mcap")


@pytest.mark.parametrize(("sigma", "pairs"), [(0.0, True), (0.5, False)])
def test_a_run_recorded_with_a_since_retired_world_key_pairs_when_it_kept_todays_world(
        ttc_run: Path, tmp_path: Path, sigma: float, pairs: bool) -> None:
    """world.idm.sigma is retired at 0.0: a run that recorded it at 0.0 is of today's world (pairs),
    one that set another value is not (refused, naming the retired variant)."""
    import shutil

    old = tmp_path / "old"
    shutil.copytree(ttc_run, old)
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["config"]["world"]["idm"]["sigma"] = sigma
    (old / "manifest.json").write_text(json.dumps(manifest))
    result = CliRunner().invoke(app, ["compare", str(old), str(ttc_run)])
    if pairs:
        assert result.exit_code == 0, result.stderr
    else:
        assert result.exit_code == 2 and "world.idm.sigma=0.5" in result.stderr


def test_cars_that_hide_cars_pair_with_the_same_corner_and_no_other() -> None:
    """urban_traffic draws urban's obstacles and arrivals (only what the sensor sees differs): its
    runs pair with urban's; the other presets are other junctions."""
    from intersect.occlusion import scene_of

    assert scene_of("urban_traffic") == "urban"
    assert [scene_of(p) for p in ("urban", "icra2018", "none")] == ["urban", "icra2018", "none"]


def test_compare_pairs_an_urban_run_with_its_urban_traffic_twin_and_refuses_icra2018(tmp_path: Path) -> None:
    from intersect.config import with_overrides

    def occluded(name: str, preset: str) -> Path:
        config = with_overrides(EpisodeConfig(scenario="left", policy="ttc").validate(), {"world.occlusion": preset})
        root = tmp_path / name
        run_batch(config, root, RunDirectory(root).create(config, run_seed=11, episodes=2, rrd=False), rrd=False)
        return root

    urban, traffic = occluded("urban", "urban"), occluded("traffic", "urban_traffic")
    icra = occluded("icra", "icra2018")
    paired = CliRunner().invoke(app, ["compare", str(urban), str(traffic), "--format", "json"])
    assert paired.exit_code == 0, paired.stderr
    assert json.loads(paired.stdout)["pairs"] == 2
    refused = CliRunner().invoke(app, ["compare", str(urban), str(icra)])
    assert refused.exit_code == 2 and "world.occlusion is 'urban' in A and 'icra2018' in B" in refused.stderr
