"""The CLI: names, errors (one line, exit 2, nothing written) and determinism."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


@pytest.mark.parametrize("args, words", [
    (["--policy", "nope"], "unknown policy"),
    (["--scenario", "up"], "scenario"),
    (["--density", "0"], "density"),
    (["--density", "1.5"], "density"),
    (["--episodes", "0"], "episodes"),
    (["--set", "planner.nothing=3"], "unknown config key"),
    (["--set", "planner.queries=many"], "must be an integer"),
    (["--set", "noequals"], "key=value"),
])
def test_bad_run_input_is_one_line_exit_2_and_writes_nothing(tmp_path: Path, args: list[str],
                                                              words: str) -> None:
    out = tmp_path / "run"
    result = runner.invoke(app, ["run", "--out", str(out), "--quiet", *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.output
    assert not out.exists()


def test_config_lists_every_key_with_its_default_unit_and_range() -> None:
    from intersect.config import EpisodeConfig, to_dict
    from intersect.schema import keys

    result = runner.invoke(app, ["config"])
    assert result.exit_code == 0, result.output
    header, *rows = result.stdout.splitlines()
    assert header.split() == ["key", "default", "unit", "allowed"]
    listed = {row.split()[0]: row for row in rows}
    declared = list(keys(EpisodeConfig()))
    assert list(listed) == [key.name for key in declared]
    for key in declared:
        row = listed[key.name]
        assert key.range is None or (row.endswith(key.range.interval()) and key.unit in row), row
    assert listed["world.density"].split()[1:] == ["0.2", "vehicles/s", "(0,", "1]"]
    assert listed["world.occlusion"].endswith("none | icra2018 | urban | urban_traffic")
    as_json = runner.invoke(app, ["config", "--format", "json"])
    assert json.loads(as_json.stdout) == to_dict(EpisodeConfig(), full=True)
    refused = runner.invoke(app, ["config", "--format", "yaml"])
    assert refused.exit_code == 2 and "use table or json" in refused.stderr


MAX_KEYS = 85  # `intersect config`'s keys: a key more is a choice a user must understand


def test_the_config_stays_small_and_every_key_says_its_unit_and_range() -> None:
    """At most MAX_KEYS keys, each number with its range and its unit (or dimensionless), each other
    value with its choices; shown to catch a key that says neither."""
    from dataclasses import dataclass

    from intersect.config import EpisodeConfig
    from intersect.schema import DIMENSIONLESS, Range, keys, setting, undeclared

    assert len(list(keys(EpisodeConfig()))) <= MAX_KEYS
    assert list(undeclared(EpisodeConfig())) == []

    @dataclass(frozen=True)
    class Planted:
        said: float = setting(1.0, Range(0.0, 2.0, unit=DIMENSIONLESS))
        no_unit: float = setting(1.0, Range(0.0, 2.0))
        no_range: int = 3
        no_choices: object = None

    assert list(undeclared(Planted())) == ["no_unit", "no_range", "no_choices"]


def test_output_path_that_is_a_file(tmp_path: Path) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    result = runner.invoke(app, ["run", "--out", str(target), "--episodes", "1", "--quiet"])
    assert result.exit_code == 2 and "is a file" in result.stderr
    assert target.read_text() == "x"


def test_metrics_of_a_directory_without_a_run(tmp_path: Path) -> None:
    result = runner.invoke(app, ["metrics", str(tmp_path)])
    assert result.exit_code == 2 and "holds no run" in result.stderr
    result = runner.invoke(app, ["metrics", str(tmp_path / "missing")])
    assert result.exit_code == 2 and "not a directory" in result.stderr


def test_two_identical_runs_give_identical_metrics(tmp_path: Path) -> None:
    outputs = []
    for name in ("a", "b"):
        out = tmp_path / name
        result = runner.invoke(app, ["run", "--policy", "random", "--scenario", "left", "--episodes", "3",
                                     "--seed", "11", "--out", str(out), "--quiet"])
        assert result.exit_code == 0, result.output
        metrics = runner.invoke(app, ["metrics", str(out), "--format", "json"])
        assert metrics.exit_code == 0
        outputs.append(metrics.stdout)
    assert outputs[0] == outputs[1]
    row = json.loads(outputs[0].splitlines()[0])
    for key in ("policy", "scenario", "density", "episodes", "collision_rate", "success_rate",
                "timeout_rate", "time_to_cross_mean", "braking_time_mean", "waiting_time_mean"):
        assert key in row
    assert row["episodes"] == 3 and row["policy"] == "random"
    assert 0.0 <= row["collision_rate"] <= 1.0


def test_parallel_workers_give_the_same_recordings_as_one(tmp_path: Path) -> None:
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        result = runner.invoke(app, ["run", "--episodes", "3", "--seed", "5", "--workers", str(workers),
                                     "--out", str(out), "--quiet"])
        assert result.exit_code == 0, result.output
        outs[workers] = runner.invoke(app, ["metrics", str(out), "--format", "json"]).stdout
    assert outs[1] == outs[2]


def test_resume_needs_the_same_command(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert runner.invoke(app, ["run", "--episodes", "1", "--out", str(out), "--quiet"]).exit_code == 0
    again = runner.invoke(app, ["run", "--episodes", "1", "--out", str(out), "--quiet"])
    assert again.exit_code == 2 and "--resume" in again.stderr
    other = runner.invoke(app, ["run", "--episodes", "2", "--out", str(out), "--quiet", "--resume"])
    assert other.exit_code == 2 and "other settings" in other.stderr


def test_bench_planner_reports_latency_and_the_ratio_to_bare_rollouts() -> None:
    result = runner.invoke(app, ["bench", "planner", "--queries", "50", "--repeats", "3", "--no-cold",
                                 "--format", "json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["queries"] == 50 and report["tracks"] == 6 and report["depth"] == 15
    assert 0 < report["median_ms"] <= report["p95_ms"]
    assert report["ratio"] == pytest.approx(report["median_ms"] / report["bare_rollouts_ms"], rel=0.01)


def test_bench_recording_reports_both_measures_and_the_file_sizes() -> None:
    result = runner.invoke(app, ["bench", "recording", "--policy", "ttc", "--episodes", "2", "--repeats", "1",
                                 "--format", "json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert set(report["wall_s"]) == {"bare", "mcap", "mcap+rrd"}
    for variant in ("mcap", "mcap+rrd"):
        low, high = report["overhead_ci"][variant]
        assert low <= high
        assert report["writer_ms"][variant] > 0
        assert report["writer_fraction"][variant] == pytest.approx(
            report["writer_ms"][variant] / 1e3 / report["bare_episode_s"], rel=1e-6)
        low, high = report["writer_fraction_ci"][variant]
        assert 0 < low <= report["writer_fraction"][variant] <= high
    assert report["writer_ms"]["mcap+rrd"] > report["writer_ms"]["mcap"]  # the .rrd costs something too
    assert report["meets_target"] == (report["writer_fraction_ci"]["mcap+rrd"][1] < 0.1
                                      and report["overhead_ci"]["mcap+rrd"][0] < 0.1)
    assert report["rrd_bytes_per_episode"] > 0 and report["mcap_bytes_per_episode"] > 0


def test_bench_recording_rejects_too_few_episodes() -> None:
    result = runner.invoke(app, ["bench", "recording", "--episodes", "1"])
    assert result.exit_code == 2 and "give 2 to 10000" in result.stderr


def test_a_config_file_keeps_its_policy_and_scenario(tmp_path: Path) -> None:
    config = tmp_path / "left-random.toml"
    config.write_text('policy = "random"\nscenario = "left"\n[world]\nwarmup = 2.0\ntimeout = 3.0\n')
    quick = ["--episodes", "1", "--quiet", "--no-rrd", "--config", str(config)]
    result = runner.invoke(app, ["run", "--out", str(tmp_path / "file"), *quick])
    assert result.exit_code == 0, result.output
    recorded = json.loads((tmp_path / "file" / "manifest.json").read_text())["config"]
    assert (recorded["policy"], recorded["scenario"]) == ("random", "left")
    result = runner.invoke(app, ["run", "--out", str(tmp_path / "flag"), "--policy", "go", *quick])
    assert result.exit_code == 0, result.output
    recorded = json.loads((tmp_path / "flag" / "manifest.json").read_text())["config"]
    assert (recorded["policy"], recorded["scenario"]) == ("go", "left")  # the command line wins over the file


def test_metrics_counts_a_directory_given_twice_once(ttc_run: Path) -> None:
    once = runner.invoke(app, ["metrics", str(ttc_run), "--format", "json"])
    twice = runner.invoke(app, ["metrics", str(ttc_run), str(ttc_run / "." / "episodes" / ".."), "--format", "json"])
    assert once.exit_code == 0 and twice.exit_code == 0, twice.output
    assert json.loads(once.stdout)["episodes"] == 3
    assert twice.stdout == once.stdout
