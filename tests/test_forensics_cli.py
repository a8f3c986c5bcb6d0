"""`metrics` never mixes configurations in one row, `failures` names runs, `--explain RUN/ep-N`, and
an empty JSON Lines result is no line (real runs through the CLI)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()
QUICK = ["--scenario", "left", "--episodes", "2", "--seed", "7", "--set", "world.warmup=5", "--quiet", "--no-rrd"]


def invoke(args: list[str]) -> tuple[int, str, str]:
    result = runner.invoke(app, args)
    return result.exit_code, result.stderr, result.stdout


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same seeds under TTC 4.5 s and TTC 1.0 s (3 s episodes: all time out), a go run, and a go run
    among drivers blind to the junction (which collides)."""
    root = tmp_path_factory.mktemp("runs")
    out = {"ttc45": root / "ttc45", "ttc10": root / "ttc10", "go": root / "go", "blind": root / "blind"}
    for name, extra in (("ttc45", ["--policy", "ttc", "--set", "world.timeout=3"]),
                        ("ttc10", ["--policy", "ttc", "--set", "ttc.threshold=1.0", "--set", "world.timeout=3"]),
                        ("go", ["--policy", "go", "--set", "world.density=0.6", "--episodes", "6"]),
                        ("blind", ["--policy", "go", "--set", "world.density=0.6", "--set", "world.kinds.blind=1.0",
                                   "--set", "world.warmup=20", "--episodes", "4"])):
        code, errors, _ = invoke(["run", *QUICK, *extra, "--out", str(out[name])])
        assert code == 0, errors
    return out


def test_metrics_splits_groups_by_a_config_field_that_differs_and_says_so(runs: dict[str, Path]) -> None:
    code, errors, out = invoke(["metrics", str(runs["ttc45"]), str(runs["ttc10"]), "--format", "json"])
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert sorted(r["ttc.threshold"] for r in rows) == [1.0, 4.5] and all(r["episodes"] == 2 for r in rows)
    assert "ttc.threshold" in errors and "split" in errors


def test_metrics_by_run(runs: dict[str, Path]) -> None:
    code, errors, out = invoke(["metrics", str(runs["ttc45"]), str(runs["go"]), "--by", "run", "--format", "json"])
    assert code == 0, errors
    rows = [json.loads(line) for line in out.splitlines()]
    assert sorted(r["run"] for r in rows) == sorted([str(runs["ttc45"]), str(runs["go"])])
    assert {r["policy"] for r in rows} == {"ttc", "go"}


def test_failures_name_the_run_and_explain_takes_run_slash_episode(runs: dict[str, Path]) -> None:
    code, errors, out = invoke(["failures", str(runs["go"]), str(runs["ttc45"]), "--format", "json"])
    assert code == 0, errors
    found = [json.loads(line) for line in out.splitlines()]
    assert found and all(f["run"] in (str(runs["go"]), str(runs["ttc45"])) for f in found)
    first = found[0]
    code, errors, text = invoke(["failures", str(runs["go"]), str(runs["ttc45"]), "--explain",
                                 f"{first['run']}/{first['episode_id']}", "--seconds", "1"])
    assert code == 0, errors
    assert text.splitlines()[0].startswith(f"{first['run']}/{first['episode_id']}: {first['kind']}")
    assert all(len(line) <= 100 for line in text.splitlines()[:-1])


def test_explain_names_the_class_of_every_collision(runs: dict[str, Path]) -> None:
    code, errors, out = invoke(["failures", str(runs["blind"]), "--kind", "collision", "--format", "json"])
    assert code == 0, errors
    found = [json.loads(line) for line in out.splitlines()]
    assert found, "going at once among blind drivers at density 0.6 should collide"
    for failure in found:
        code, errors, text = invoke(["failures", str(runs["blind"]), "--explain", failure["episode_id"],
                                     "--seconds", "1"])
        assert code == 0, errors
        assert f"class {failure['failure_class']}" in text


def test_a_bare_episode_id_held_by_two_runs_is_refused_naming_both(runs: dict[str, Path]) -> None:
    code, errors, _ = invoke(["failures", str(runs["ttc45"]), str(runs["ttc10"]), "--explain", "ep-00000"])
    assert code != 0 and len(errors.strip().splitlines()) == 1
    assert f"{runs['ttc45']}/ep-00000" in errors and f"{runs['ttc10']}/ep-00000" in errors


def test_no_failure_in_json_is_no_line_and_in_the_table_a_count(tmp_path: Path) -> None:
    run = tmp_path / "calm"
    code, errors, _ = invoke(["run", *QUICK, "--policy", "ttc", "--set", "world.density=0.01", "--out", str(run)])
    assert code == 0, errors
    code, _, out = invoke(["failures", str(run), "--kind", "collision", "--format", "json"])
    assert code == 0 and out == ""
    code, _, out = invoke(["failures", str(run), "--kind", "collision"])
    assert code == 0 and out.splitlines()[-1] == "0 failed of 2 episodes"


def test_report_and_figures_require_out() -> None:
    for command in ("report", "figures"):
        code, errors, _ = invoke([command, "somewhere"])
        assert code == 2 and "--out" in errors
