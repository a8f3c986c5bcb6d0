"""The kind belief's fit (analysis/kind_fit.py, `intersect fit-model` with drivers of several kinds):
its steps are the ones the recorded belief learned from (real SUMO, a real kind posterior), the
estimators recover parameters set by hand, and fit-model prints and writes the kinds' fit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from analysis.kind_fit import (
    KindStep,
    calibration,
    density,
    drivers,
    fit,
    fit_ignore,
    fit_sigma_a,
    forecasts,
    kind_steps,
    own_kind_misses,
)
from cli.main import app
from intersect.config import KINDS, EpisodeConfig, load_toml, with_overrides
from intersect.planner.kinds import OUTLIER, bayes_step, kind_likelihoods
from recordings.format.history import read_history
from recordings.format.run import RunDirectory
from recordings.runner.local import run_batch

MIX = {"world.kinds.blind": 0.4, "world.kinds.distracted": 0.3}


def kind_run(root: Path, seed: int, episodes: int) -> Path:
    """TTC left turns in dense traffic of three kinds of driver (the ego meets drivers on the junction)."""
    config = with_overrides(EpisodeConfig(scenario="left", policy="ttc"), {"world.density": 0.5, **MIX}).validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=seed, episodes=episodes))
    return root


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return (kind_run(tmp_path_factory.mktemp("kinds-train"), 61, 2),
            kind_run(tmp_path_factory.mktemp("kinds-held"), 62, 1))


def episodes(run: Path) -> list[Path]:
    return sorted((run / "episodes").glob("*.mcap"))


def test_the_replayed_steps_are_the_ones_the_recorded_posterior_learned_from(runs: tuple[Path, Path]) -> None:
    """Bayes over the replayed steps alone, from the prior, gives every track's recorded posterior (to
    the recording's rounding: measured speeds to 1e-4 m/s, so accelerations to about 1e-3 m/s^2)."""
    history = read_history(episodes(runs[0])[0])
    config = history.config
    steps = kind_steps(history, str(runs[0]))
    assert len(steps) >= 10 and {s.kind for s in steps} <= set(KINDS)
    prior = np.asarray(config.world.kinds.shares(), float)
    sd = math.hypot(config.belief.kind_sigma_a, steps[0].sensor_sd)
    posterior: dict[str, np.ndarray] = {}
    at: dict[tuple[str, float], KindStep] = {(s.car, round(s.t, 6)): s for s in steps}
    checked = 0
    for _, belief in sorted(history.beliefs.items()):
        for track in belief.tracks:
            p = posterior.get(track.id, prior)
            step = at.get((track.id, round(belief.t, 6)))
            if step is not None:
                likelihoods = kind_likelihoods(step.accel, np.array([step.yielding, step.blind, 1.0]), sd,
                                               config.world.kinds.distracted_ignore)
                p = bayes_step(p, likelihoods, prior, config.belief.kind_forgetting)
            posterior[track.id] = p
            assert track.kinds is not None
            np.testing.assert_allclose(p, track.kinds, atol=1e-3)
            checked += 1
    assert checked > len(steps)
    moved = {s.car for s in steps}
    assert any(not np.allclose(posterior[car], prior) for car in moved)


def test_the_mix_counts_each_driver_once_with_its_true_kind(runs: tuple[Path, Path]) -> None:
    result = fit(episodes(runs[0]))
    assert result is not None
    truth = [kind for path in episodes(runs[0]) for kind in drivers(read_history(path, topics=("/truth",))).values()]
    assert result["train_drivers"] == len(truth) >= 20
    for kind, share in result["mix"].items():
        assert share["drivers"] == truth.count(kind)
        assert share["low"] <= share["share"] <= share["high"]
    configured = dict(zip(KINDS, with_overrides(EpisodeConfig(), MIX).world.kinds.shares(), strict=True))
    assert all(result["mix"][k]["low"] <= configured[k] <= result["mix"][k]["high"] for k in KINDS)


def test_the_reliability_table_counts_each_forecast_against_the_drivers_true_kind(runs: tuple[Path, Path]) -> None:
    paths = episodes(runs[0])
    f = forecasts(paths)
    assert len(f.every_p) > len(f.last_p) > 0 and set(np.unique(f.every_blind)) <= {0.0, 1.0}
    result = calibration(paths, bins=5)
    assert result is not None and result["forecasts"] == len(f.every_p)
    rows = result["every_decision"]
    assert sum(row["forecasts"] for row in rows) == len(f.every_p)
    assert sum(row["blind"] for row in rows) == int(f.every_blind.sum())
    assert all(row["share_blind"] == round(row["blind"] / row["forecasts"], 3) for row in rows)
    for row in result["last_decision"]:
        low, high = (float(x) for x in row["pr_blind"].split("-"))
        assert low - 1e-9 <= row["mean_p"] <= high + 1e-9 and row["low_95"] <= row["share_blind"] <= row["high_95"]
    assert result["drivers"] <= sum(len(drivers(read_history(path, topics=("/truth",)))) for path in paths)


def _steps(kind: str, misses: np.ndarray, sensor_sd: float, apart: float = 0.0) -> list[KindStep]:
    """Steps of one kind whose measured acceleration misses its kind's model by `misses`; the blind
    model `apart` m/s^2 above the yielding one."""
    return [KindStep("run", f"ep-{i // 50:05d}", f"car{i}", 0.0, kind, float(m), 0.0, apart, sensor_sd)
            for i, m in enumerate(misses)]


def _draws(rng: np.random.Generator, sd: float, n: int) -> np.ndarray:
    """n misses from the kind belief's likelihood at total spread `sd` (its OUTLIER share 3x as wide)."""
    wide = rng.random(n) < OUTLIER
    return rng.normal(0.0, np.where(wide, 3.0 * sd, sd))


def test_the_spread_fitted_on_steps_drawn_at_a_known_spread_recovers_it() -> None:
    rng = np.random.default_rng(5)
    sensor_sd = 0.57  # sqrt(2) 0.1 m/s / 0.25 s, pomcpow's decisions
    for sigma_a in (0.5, 1.0, 2.0):
        misses, sds = own_kind_misses(_steps("yielding", _draws(rng, math.hypot(sigma_a, sensor_sd), 3000), sensor_sd))
        assert fit_sigma_a(misses, sds) == pytest.approx(sigma_a, rel=0.1), sigma_a


def test_the_ignore_probability_is_recovered_from_distracted_drivers_and_refused_without_them() -> None:
    rng = np.random.default_rng(6)
    sd, apart, q = 0.8, 3.0, 0.3
    blind_now = rng.random(2000) < q
    accel = np.where(blind_now, apart, 0.0) + _draws(rng, sd, 2000)
    steps = _steps("distracted", accel, 0.0, apart)
    fitted = fit_ignore(steps, sd)
    assert fitted["low"] <= q <= fitted["high"] and abs(fitted["value"] - q) < 0.05
    assert fitted["high"] - fitted["low"] < 0.1
    assert density(np.zeros(1), np.ones(1))[0] > density(np.ones(1), np.ones(1))[0]
    none = fit_ignore(_steps("yielding", accel, 0.0, apart), sd)
    assert none["value"] is None and "distracted" in none["why"]


def test_fit_model_prints_and_writes_the_kinds_fit_held_out_per_run(runs: tuple[Path, Path], tmp_path: Path) -> None:
    out = tmp_path / "model.json"
    result = CliRunner().invoke(app, ["fit-model", str(runs[0]), "--holdout", str(runs[1]), "--out", str(out),
                                      "--rounds", "1"])
    assert result.exit_code == 0, result.output
    assert "driver kinds: the mix" in result.output and "belief.kind_sigma_a" in result.output
    model = json.loads(out.read_text())
    kinds = model["kinds"]
    assert set(kinds["mix"]) == set(KINDS) and kinds["kind_sigma_a"]["steps"] > 0
    assert [row["run"] for row in kinds["holdout_runs"]] == [str(runs[1])]
    assert kinds["holdout_runs"][0]["drivers"] > 0
    reliable = kinds["holdout_calibration"]
    assert "kind posterior's calibration" in result.output
    assert sum(row["forecasts"] for row in reliable["last_decision"]) == reliable["drivers"] > 0
    overrides = load_toml(out)
    assert overrides["belief.kind_sigma_a"] == kinds["kind_sigma_a"]["value"]
    assert with_overrides(EpisodeConfig(), overrides).belief.kind_sigma_a == kinds["kind_sigma_a"]["value"]
