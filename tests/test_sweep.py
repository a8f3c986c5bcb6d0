"""Sweeps: experiment files, seeds by grid place, local vs Ray backends, kill + resume, the report."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from intersect.seeds import episode_seed
from recordings.format.run import RunDirectory
from recordings.runner import sweep as sw
from recordings.runner.experiment import load_experiment, point_seed

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
SMALL = """
name = "small"
seed = 17
episodes = 3

[base]
scenario = "right"
policy = "ttc"

[grid]
ttc.threshold = [3.5, 4.5]
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def metrics_json(out: Path) -> str:
    dirs = [str(p) for p in sw.expand_run_dirs([out])]
    result = runner.invoke(app, ["metrics", *dirs, "--format", "json", "--by", "policy,ttc.threshold"])
    assert result.exit_code == 0, result.output
    return result.stdout


def sweep(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", "sweep", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    """The small experiment swept uninterrupted on the local backend with 2 workers."""
    tmp = tmp_path_factory.mktemp("sweep")
    experiment = write(tmp / "small.toml", SMALL)
    out = tmp / "local"
    result = runner.invoke(app, ["sweep", str(experiment), "--out", str(out), "--workers", "2", "--quiet"])
    assert result.exit_code == 0, result.output
    return experiment, out, metrics_json(out)


def test_points_seeds_and_run_directories(reference: tuple[Path, Path, str]) -> None:
    experiment, out, _ = reference
    exp = load_experiment(experiment)
    assert [p.name for p in exp.points] == ["ttc.threshold=3.5", "ttc.threshold=4.5"]
    for point in exp.points:
        run = RunDirectory(out / point.name)
        manifest = run.manifest()
        assert manifest["run_seed"] == point_seed(17, point.index) and not manifest["rrd"]
        assert [e["seed"] for e in manifest["episodes"]] == [episode_seed(point.seed, j) for j in range(3)]
        assert len(run.completed()) == 3 and manifest["config"]["ttc"]["threshold"] == point.config.ttc.threshold
        assert not list((out / point.name / "episodes").glob("*.rrd"))
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [p.name for p in exp.points]
    # --episodes is a prefix of the same grid: the first episodes keep their seeds
    quick = load_experiment(experiment, episodes=1)
    assert [p.seed for p in quick.points] == [p.seed for p in exp.points]


def test_ray_backend_gives_the_same_metrics_with_long_lived_workers(reference: tuple[Path, Path, str],
                                                                     tmp_path: Path) -> None:
    pytest.importorskip("ray")
    experiment, _, expected = reference
    exp = load_experiment(experiment)
    out = tmp_path / "ray"
    tasks = sw.tasks_for(exp, out, sw.prepare(exp, out, exp.points, resume=False))
    workers = set()
    for _, outcome in sw.run_backend("ray", tasks, workers=2):
        assert isinstance(outcome, dict), outcome
        workers.add(outcome["worker"])
    assert 1 <= len(workers) <= 2  # six episodes on two actors: each imports and compiles once
    assert metrics_json(out) == expected


@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL])
def test_killed_sweep_resumes_to_the_same_result(reference: tuple[Path, Path, str], tmp_path: Path,
                                                 how: signal.Signals) -> None:
    experiment, _, expected = reference
    out = tmp_path / "killed"
    workers = "1" if how == signal.SIGINT else "2"
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "sweep", str(experiment), "--out", str(out),
                             "--workers", workers, "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("*/episodes/*.mcap")):
        time.sleep(0.05)
    os.killpg(proc.pid, how) if how == signal.SIGKILL else proc.send_signal(how)
    _, err = proc.communicate(timeout=60)
    done = list(out.glob("*/episodes/*.mcap"))
    assert 1 <= len(done) < 6, err
    if how == signal.SIGINT:
        assert proc.returncode == 130 and "--resume" in err, err
        assert not list(out.glob("*/episodes/*.part"))  # a clean stop leaves no partial files
    again = sweep(str(experiment), "--out", str(out), "--workers", workers, "--quiet")
    assert again.returncode == 2 and "already holds a sweep" in again.stderr
    resumed = sweep(str(experiment), "--out", str(out), "--workers", "2", "--resume", "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    assert not list(out.glob("*/episodes/*.part"))
    assert metrics_json(out) == expected


def test_report_from_a_sweep(reference: tuple[Path, Path, str], tmp_path: Path) -> None:
    _, out, _ = reference
    report = tmp_path / "docs" / "RESULTS.md"
    result = runner.invoke(app, ["report", str(out), "--out", str(report)])
    assert result.exit_code == 0, result.output
    text = report.read_text()
    assert "## Table IV: right turn" in text and "10.7270" in text and "| ttc | 4.5" not in text
    assert "| ttc | 3 |" in text  # only the paper's threshold enters Table IV, with its N
    assert "TO BE WRITTEN" not in text
    assert "fig4_ttc_threshold.png" in text and (tmp_path / "docs" / "results" / "fig4_ttc_threshold.png").exists()


BAD = [
    ("seed = 1\n", "missing 'episodes'"),
    ("episodes = 2\n", "missing 'seed'"),
    ("seed = 1\nepisodes = 0\n", "episodes must be an integer from 1 to"),
    ("seed = 1\nepisodes = 2\ncolour = 3\n", "unknown key 'colour'"),
    ("seed = 1\nepisodes = 2\n[grid]\nttc.thresold = [1.0]\n", "unknown config key 'ttc.thresold'"),
    ("seed = 1\nepisodes = 2\n[grid]\nttc.threshold = 4.5\n", "must be a non-empty list"),
    ("seed = 1\nepisodes = 2\n[grid]\npolicy = ['ttc', 'fast']\n", "unknown policy 'fast'"),
    ("seed = 1\nepisodes = 2\n[base]\nworld.density = 'high'\n", "must be a number"),
    ("seed = 1\nepisodes = 2\n[[points]]\nname = 'a'\n[[points]]\nname = 'a'\n", "both named 'a'"),
    ("seed = 1\nepisodes = [2\n", "not valid TOML"),
]


@pytest.mark.parametrize("text, words", BAD)
def test_bad_experiment_files_are_one_line_exit_2_and_write_nothing(tmp_path: Path, text: str, words: str) -> None:
    experiment = write(tmp_path / "bad.toml", text)
    out = tmp_path / "out"
    result = runner.invoke(app, ["sweep", str(experiment), "--out", str(out), "--quiet"])
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and words in lines[0], result.output
    assert not out.exists()


def test_other_bad_input(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                         reference: tuple[Path, Path, str]) -> None:
    experiment, out, _ = reference
    cases = [
        (["sweep", str(tmp_path / "none.toml")], "does not exist"),
        (["sweep", str(experiment), "--backend", "slurm"], "use local or ray"),
        (["sweep", str(experiment), "--points", "nothing*"], "matches no point"),
        (["sweep", str(experiment), "--out", str(out), "--resume", "--episodes", "2"], "not 2"),
        (["report", str(tmp_path), "--out", str(tmp_path / "report.md")], "holds no run"),
    ]
    for args, words in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and words in result.stderr, (args, result.output)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    result = runner.invoke(app, ["sweep", str(experiment), "--backend", "ray", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and "pip install 'intersect[ray]'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "r").exists()


def test_shipped_experiment_files_parse() -> None:
    expected = {"table4_right": 3, "table5_left": 3, "fig4_ttc_threshold": 11, "fig5_tradeoff": 17,
                "fig6_density": 18}
    for name, count in expected.items():
        exp = load_experiment(ROOT / "experiments" / f"{name}.toml")
        assert exp.episodes == 1000 and len(exp.points) == count and exp.name == name
    fig5 = load_experiment(ROOT / "experiments" / "fig5_tradeoff.toml")
    paper = [p for p in fig5.points if p.name == "policy=pomcp,reward=cost=4.99"][0]
    assert paper.config.reward == type(paper.config.reward)()  # Table III itself


def test_report_includes_the_authors_discussion_and_no_placeholder(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from analysis.report import build_report
    from intersect.config import EpisodeConfig
    from recordings.format.run import RunDirectory
    from recordings.runner.local import run_batch

    root = tmp_path / "ttc"
    config = EpisodeConfig(scenario="right", policy="ttc").validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=3, episodes=4, rrd=False), rrd=False)
    monkeypatch.chdir(tmp_path)
    bare, _, skipped = build_report([root], tmp_path / "R.md", tmp_path / "fig")
    with_text, _, _ = build_report([root], tmp_path / "R.md", tmp_path / "fig", discussion="Measured reasons.")
    assert "outside the 95% interval" in bare  # four short TTC episodes cannot match 10.73 s
    assert "TO BE WRITTEN" not in bare and "TO BE WRITTEN" not in with_text
    assert "## Discussion\n\nMeasured reasons." in with_text
    assert {name for name, _ in skipped} == {"fig4", "fig5", "fig6"}  # one TTC setting at one density
    assert all(why.startswith("skipped: it needs ") and why in bare for _, why in skipped)
    assert str(tmp_path) not in bare and "| ttc | ttc |" in bare  # the run as seen from the working directory


@pytest.mark.parametrize("path", sorted((ROOT / "experiments").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_experiment_loads_and_its_points_validate(path: Path) -> None:
    experiment = load_experiment(path)
    assert experiment.points and experiment.episodes >= (30 if path.stem.startswith("tune_") else 100)
    names = [p.name for p in experiment.points]
    seeds = {p.seed for p in experiment.points}
    paired = tomllib.loads(path.read_text()).get("paired", False)
    assert len(set(names)) == len(names) and (seeds == {experiment.seed} if paired else len(seeds) == len(names))
    for point in experiment.points:
        point.config.validate()
        for key, value in point.settings.items():  # each setting reached the point's config
            node: object = point.config
            for part in key.split("."):
                node = getattr(node, part)
            if not isinstance(value, dict):
                assert node == value or (isinstance(node, tuple) and list(node) == value), (key, node, value)
