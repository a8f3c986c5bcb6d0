"""Prediction error against horizon: synthetic recordings with known answers, the CLI, a real run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from analysis.prediction import (
    PredictionDataError,
    by_horizon,
    car_trajectories,
    error_at,
    fit,
    grid,
    load_errors,
)
from cli.main import app
from intersect.config import BeliefConfig, EpisodeConfig, to_dict
from intersect.episode import EpisodeHeader, EpisodeResult, Event, StepRecord
from intersect.geometry import EgoPath
from intersect.prediction_error import PredictionError
from intersect.seeds import EpisodeSeeds
from intersect.state import Belief, CarState, EgoState, Track, WorldState
from recordings.format.history import read_history
from recordings.format.mcap_reader import read_episode
from recordings.format.mcap_writer import McapRecorder
from recordings.format.run import RunDirectory

DT = 0.05
PDT = 0.25
runner = CliRunner()
EGO = EgoState(0.0, 1.6, -9.45, math.pi / 2, 0.0, 0.0, 4.5, 1.8)
# Two tracks with known beliefs at t = 0: "a" mostly CV, fast, far; "b" mostly CA, slow, near.
TRACKS = (Track("a", np.array([30.0, 13.0, 0.0, 0.0, 0.0, 0.0]), np.eye(6), np.array([0.9, 0.1]), 0.0, 5, 1.8),
          Track("b", np.array([3.0, 0.0, 0.0, -4.0, 4.0, 0.0]), np.eye(6), np.array([0.2, 0.8]), 0.0, 5, 1.8))
ERROR_PER_STEP = {"a": 0.1, "b": 1.0}  # m: the error of a prediction h steps ahead is h times this


def _write(path: Path, horizons: int = 4, with_errors: bool = True) -> None:
    """An episode of (horizons * 5 + 1) SUMO steps: one belief at t = 0, and at t = h * 0.25 the
    errors of both tracks' h-step predictions."""
    recorder = McapRecorder(path)
    line = np.linspace(-10, 30, 81)
    ego_path = EgoPath(line, np.full(81, 1.6), line, np.full(81, math.pi / 2), 0.0, 10.0, 20.0)
    recorder.begin(EpisodeHeader(path.stem, to_dict(EpisodeConfig()), EpisodeSeeds.derive(1), ego_path, {}, 0.0))
    steps = horizons * 5 + 1
    for k in range(steps):
        t = round(k * DT, 9)
        cars = (CarState("a", 30.0 + 13.0 * t, 0.0, 0.0, 13.0, 0.0, 5.0, 1.8),)
        belief = Belief(0.0, EGO, TRACKS) if k == 0 else None
        errors: tuple[PredictionError, ...] = ()
        if with_errors and k and k % 5 == 0:
            h = k // 5
            errors = tuple(PredictionError(0.0, i, h, 0.0, 0.0, 0.0, 0.0, h * e) for i, e in ERROR_PER_STEP.items())
        events = (Event(t, k, "success"),) if k == steps - 1 else ()
        recorder.on_step(StepRecord(WorldState(t, k, EGO, cars), belief=belief, decision_index=0 if k == 0 else None,
                                    prediction_errors=errors, events=events))
    t_end = (steps - 1) * DT
    recorder.end(EpisodeResult(path.stem, "success", t_end, t_end, None, steps - 1, 1, 0.1))


def _run_dir(root: Path, episodes: int = 1, with_errors: bool = True) -> Path:
    run = RunDirectory(root)
    planned = run.create(EpisodeConfig(), run_seed=0, episodes=episodes)
    manifest = json.loads(run.manifest_path.read_text())
    manifest["rrd"] = False  # these synthetic episodes have an .mcap only
    run.manifest_path.write_text(json.dumps(manifest))
    for p in planned:
        _write(root / p.file, with_errors=with_errors)
    return root


def test_curve_and_breakdowns_on_known_errors(tmp_path: Path) -> None:
    _write(tmp_path / "e.mcap")
    errors = load_errors([tmp_path / "e.mcap"])
    curve = by_horizon(errors)
    assert curve["horizon"].to_list() == [1, 2, 3, 4]
    assert curve["seconds"].to_list() == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert curve["n"].to_list() == [2, 2, 2, 2]
    h = np.arange(1, 5)
    assert curve["mean_m"].to_numpy() == pytest.approx(0.55 * h)
    assert curve["p95_m"].to_numpy() == pytest.approx(0.1 * h + 0.95 * 0.9 * h)  # linear between the two
    assert error_at(curve, 2) == pytest.approx(1.1) and math.isnan(error_at(curve, 10))

    def by(group: str) -> dict[str, list[float]]:
        frame = by_horizon(errors, [group])
        return {k: part["mean_m"].to_list() for (k,), part in frame.group_by([group], maintain_order=True)}

    assert by("model") == {"ca": pytest.approx(1.0 * h), "cv": pytest.approx(0.1 * h)}
    assert by("speed_band") == {"2-6 m/s": pytest.approx(1.0 * h), ">=10 m/s": pytest.approx(0.1 * h)}
    assert by("distance_band") == {"0-20 m": pytest.approx(1.0 * h), "20-50 m": pytest.approx(0.1 * h)}
    with pytest.raises(PredictionDataError, match="unknown breakdown"):
        by_horizon(errors, ["colour"])


def test_no_errors_is_a_clear_error(tmp_path: Path) -> None:
    _write(tmp_path / "e.mcap", with_errors=False)
    with pytest.raises(PredictionDataError, match="no prediction errors"):
        load_errors([tmp_path / "e.mcap"])


def test_trajectories_are_cut_to_the_sensor_range(tmp_path: Path) -> None:
    _write(tmp_path / "e.mcap", horizons=4)  # car "a" from x = 30 m at 13 m/s for 1 s
    truth = read_history(tmp_path / "e.mcap").tracks[1]
    (whole,) = car_trajectories(truth, sensor_range=100.0)
    assert whole.shape == (21, 5) and whole[:, 1] == pytest.approx(30.0 + 13.0 * whole[:, 0])
    (part,) = car_trajectories(truth, sensor_range=36.6)  # in range until x = 36.6 m: t <= 0.5 s
    assert part[-1, 0] == pytest.approx(0.5) and len(part) == 11
    assert car_trajectories(truth, sensor_range=10.0) == []


def test_cli_json_shape_and_plot(tmp_path: Path) -> None:
    run = _run_dir(tmp_path / "run", episodes=2)
    plot = tmp_path / "curve.png"
    result = runner.invoke(app, ["prediction", str(run), "--format", "json", "--plot", str(plot)])
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert [set(r) for r in rows] == [{"horizon", "seconds", "mean_m", "p95_m", "n"}] * 4
    assert [r["n"] for r in rows] == [4] * 4 and rows[1]["mean_m"] == pytest.approx(1.1)
    assert plot.stat().st_size > 10_000
    by_model = runner.invoke(app, ["prediction", str(run), "--format", "json", "--by", "model"])
    assert {json.loads(line)["model"] for line in by_model.stdout.splitlines()} == {"ca", "cv"}
    table = runner.invoke(app, ["prediction", str(run)])
    assert table.exit_code == 0 and "mean_m" in table.stdout and "distance_band" in table.stdout


@pytest.mark.parametrize("args, words", [
    (["{missing}"], "not a directory"),
    (["{run}", "--format", "xml"], "--format xml"),
    (["{run}", "--by", "colour"], "unknown breakdown"),
    (["{empty}"], "no prediction errors"),
    (["{run}", "--plot", "{missing}/x.png"], "does not exist"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path: Path, args: list[str], words: str) -> None:
    paths = {"run": str(_run_dir(tmp_path / "run")), "empty": str(_run_dir(tmp_path / "empty", with_errors=False)),
             "missing": str(tmp_path / "nowhere")}
    result = runner.invoke(app, ["prediction", *[a.format(**paths) for a in args]])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.output


def test_real_run_curve_and_fit(ttc_run: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["prediction", str(ttc_run), "--format", "json"])
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert [r["horizon"] for r in rows] == list(range(1, 16))
    means = [r["mean_m"] for r in rows]
    assert all(r["n"] > 0 for r in rows) and means[-1] > means[0] > 0
    assert all(r["p95_m"] >= r["mean_m"] for r in rows)
    # The recorded errors agree with a recomputation from the recorded predictions and the truth.
    episode = sorted((ttc_run / "episodes").glob("*.mcap"))[0]
    recording = read_episode(episode)
    pred = (recording.frame("/prediction").select("t", "tracks").explode("tracks").unnest("tracks")
            .explode("x", "y").with_columns(pl.int_range(1, pl.len() + 1).over("t", "id").alias("horizon")))
    errs = load_errors([episode]).filter(pl.col("horizon") == 4).head(5)
    truth = recording.frame("/truth").select("t", "cars").explode("cars").unnest("cars")
    for row in errs.iter_rows(named=True):
        p = pred.filter((pl.col("t") - row["t_made"]).abs() < 1e-6, pl.col("id") == row["id"],
                        pl.col("horizon") == 4)
        tr = truth.filter((pl.col("t") - (row["t_made"] + 1.0)).abs() < 1e-6, pl.col("id") == row["id"])
        assert math.hypot(p["x"][0] - tr["x"][0], p["y"][0] - tr["y"][0]) == pytest.approx(row["error"], abs=1e-3)
    # The fit picks the grid point with the smallest objective, and scores it on held-out runs.
    out = fit([episode], grid([0.1, 2.0], [4.0], [0.95]), BeliefConfig(), holdout=[episode])
    best = min(out["rows"], key=lambda r: r["objective_m"])
    assert out["chosen"]["sigma_cv"] == best["sigma_cv"]
    held = np.array(out["holdout_chosen"]["mean_m"])
    assert held.shape == (15,) and np.all(np.isfinite(held)) and held[-1] > held[0]
