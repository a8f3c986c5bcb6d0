"""`intersect plot` on a real sweep: the points are `intersect metrics`' rows (values, intervals, N),
the figure shows exactly them, and bad input is one line with nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib.image
import polars as pl
import pytest
from typer.testing import CliRunner

from analysis.plot import draw, plot_table, plotted
from analysis.statistics import wilson
from cli.main import app
from recordings.format.run import current_umask
from recordings.runner.sweep import SWEEP_FILE, expand_run_dirs

runner = CliRunner()
EPISODES = 2
GRID = """
name = "plot"
seed = 23
episodes = 2

[base]
scenario = "right"
policy = "ttc"

[grid]
ttc.threshold = [2.0, 4.5]
world.density = [0.2, 0.5]
"""


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny real sweep: TTC at two thresholds and two densities, two episodes per point."""
    tmp = tmp_path_factory.mktemp("plot")
    (tmp / "grid.toml").write_text(GRID)
    out = tmp / "sweep"
    result = runner.invoke(app, ["sweep", str(tmp / "grid.toml"), "--out", str(out), "--workers", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    return out


def metrics_rows(sweep: Path, by: str) -> list[dict]:
    dirs = [str(p) for p in expand_run_dirs([sweep])]
    result = runner.invoke(app, ["metrics", *dirs, "--format", "json", "--by", by])
    assert result.exit_code == 0, result.output
    return [json.loads(line) for line in result.stdout.splitlines()]


def test_points_are_the_metrics_rows(sweep_dir: Path) -> None:
    plot = plot_table(expand_run_dirs([sweep_dir]), "world.density", "time_to_cross", ["ttc.threshold"])
    rows = metrics_rows(sweep_dir, "ttc.threshold,world.density")
    assert plot.table.height == len(rows) == 4 and plot.line_fields == ["ttc.threshold"] and plot.split == []
    for row in rows:
        point = plot.table.filter((pl.col("line") == str(row["ttc.threshold"]))
                                  & (pl.col("x") == row["world.density"])).row(0, named=True)
        assert point["value"] == row["time_to_cross_mean"]
        assert [point["lo"], point["hi"]] == row["time_to_cross_mean_ci"]
        assert point["n"] == row["time_to_cross_n"]
    assert plot.shared == {"policy": "ttc", "scenario": "right"}


def test_rates_in_percent_with_wilson_intervals(sweep_dir: Path) -> None:
    plot = plot_table(expand_run_dirs([sweep_dir]), "ttc.threshold", "success", ["world.density"])
    episodes = runner.invoke(app, ["episodes", *map(str, expand_run_dirs([sweep_dir])), "--format", "json"])
    frame = pl.read_ndjson(episodes.stdout.encode())
    for point in plot.table.iter_rows(named=True):
        group = frame.filter((pl.col("config.ttc.threshold") == point["x"])
                             & (pl.col("config.world.density") == float(point["line"])))
        k, n = int(group["success"].sum()), group.height
        assert point["n"] == n == EPISODES
        assert point["value"] == pytest.approx(100 * k / n)
        assert (point["lo"], point["hi"]) == pytest.approx(tuple(100 * v for v in wilson(k, n)))


def test_the_figure_shows_the_table(sweep_dir: Path) -> None:
    plot = plot_table(expand_run_dirs([sweep_dir]), "ttc.threshold", "time_to_cross", ["world.density"])
    fig = draw(plot, "ttc.threshold", "time_to_cross")
    shown = plotted(fig).sort("line", "x")
    expected = plot.table.select("line", "x", "value", "lo", "hi").sort("line", "x")
    assert shown.equals(expected)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "ttc.threshold (s)" and ax.get_ylabel() == "time to cross (s)"


def test_labels_and_legend(sweep_dir: Path) -> None:
    plot = plot_table(expand_run_dirs([sweep_dir]), "ttc.threshold", "success", ["world.density"])
    ax = draw(plot, "ttc.threshold", "success").axes[0]
    assert ax.get_xlabel() == "ttc.threshold (s)" and ax.get_ylabel() == "success (%)"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [f"{d} (N={EPISODES} per point)"
                                                                   for d in ("0.2", "0.5")]
    assert ax.get_legend().get_title().get_text() == "world.density"
    assert "policy ttc, scenario right" in ax.get_title()


def test_cli_writes_a_png_and_prints_the_points(sweep_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "collision.png"
    result = runner.invoke(app, ["plot", str(sweep_dir), "--x", "world.density", "--y", "collision",
                                 "--by", "ttc.threshold", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    height, width, _ = matplotlib.image.imread(out).shape
    assert width > 400 and height > 300
    assert sorted(p.name for p in tmp_path.iterdir()) == ["collision.png"]  # no temporary file left
    assert out.stat().st_mode & 0o777 == 0o666 & ~current_umask()  # as any file the user writes
    assert result.stdout.count("N=2") == 4 and "4 points on 2 lines" in result.stdout


def test_other_fields_split_the_lines(sweep_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "success.svg"
    result = runner.invoke(app, ["plot", str(sweep_dir), "--x", "ttc.threshold", "--y", "success",
                                 "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "the runs differ in world.density" in result.stderr
    assert out.read_text().lstrip().startswith("<?xml") and "<svg" in out.read_text()
    assert "4 points on 2 lines" in result.stdout


@pytest.mark.parametrize(("args", "says"), [
    (["--x", "ttc.threshold", "--y", "succes"], "--y succes: unknown metric (did you mean success?)"),
    (["--x", "ttc.treshold", "--y", "success"], "not a config field (did you mean ttc.threshold"),
    (["--x", "policy", "--y", "success"], "--x policy: its values are not numbers"),
    (["--x", "ttc.threshold", "--y", "success", "--by", "ttc.threshold"], "it is already --x"),
    (["--x", "ttc.threshold", "--y", "success", "--by", "wrld.density"], "--by wrld.density: not a config field"),
    (["--x", "ttc.threshold", "--y", "success", "--out", "{tmp}/fig.jpg"], "give a file ending in .png, .svg or .pdf"),
    (["--x", "ttc.threshold", "--y", "success", "--out", "{tmp}/none/fig.png"], "does not exist"),
])
def test_refusals(sweep_dir: Path, tmp_path: Path, args: list[str], says: str) -> None:
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    result = runner.invoke(app, ["plot", str(sweep_dir), *args])
    assert result.exit_code == 2 and result.stderr.count("\n") == 1 and says in result.stderr, result.output
    assert result.stderr.startswith("error: ") and list(tmp_path.iterdir()) == []


def test_no_runs_is_refused(sweep_dir: Path, tmp_path: Path) -> None:
    empty, unstarted = tmp_path / "empty", tmp_path / "unstarted"
    empty.mkdir()
    unstarted.mkdir()
    shutil.copy(sweep_dir / SWEEP_FILE, unstarted / SWEEP_FILE)  # a sweep none of whose points has run
    out = tmp_path / "fig.png"
    for where, says in ((empty, "holds no run"), (unstarted, "no run directories in")):
        result = runner.invoke(app, ["plot", str(where), "--x", "ttc.threshold", "--y", "success", "--out", str(out)])
        assert result.exit_code == 2 and result.stderr.count("\n") == 1 and says in result.stderr, result.output
    assert not out.exists()
