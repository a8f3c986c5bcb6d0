"""pomcpow's driver model against recorded reactive traffic (real SUMO, real POMCP and pomcpow
episodes), and `intersect fit-model` end to end."""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from analysis.aggregate import group_columns, with_defaults
from analysis.drivers import FIT_START, descend, episode_interval, imm_error, load_cases, mean_error, sampled_scores
from cli.main import app
from intersect.config import DriverModel, DriverModelConfig, EpisodeConfig, load_toml, to_dict, with_overrides
from recordings.format.run import RunDirectory
from recordings.runner.local import run_batch


def reactive_run(root: Path, policy: str, scenario: str, seed: int, episodes: int) -> Path:
    """Episodes of a planner that makes SUMO's drivers brake and queue for it (density 0.5)."""
    config = with_overrides(EpisodeConfig(scenario=scenario, policy=policy),
                            {"world.density": 0.5, "planner.queries": 500, "pomcpow.queries": 500}).validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=seed, episodes=episodes))
    return root


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], list[Path]]:
    """Training and held-out runs: POMCP turning left, pomcpow turning right, other seeds held out."""
    def runs_of(name: str, seed: int) -> list[Path]:
        return [reactive_run(tmp_path_factory.mktemp(f"{name}-pomcp"), "pomcp", "left", seed, 1),
                reactive_run(tmp_path_factory.mktemp(f"{name}-pomcpow"), "pomcpow", "right", seed, 1)]
    return runs_of("train", 31), runs_of("held", 32)


def episodes_of(dirs: list[Path]) -> list[Path]:
    return [p for d in dirs for p in sorted((d / "episodes").glob("*.mcap"))]


def test_the_fitted_driver_model_beats_cv_ca_on_held_out_reactive_traffic(
        runs: tuple[list[Path], list[Path]]) -> None:
    train, held = (load_cases(episodes_of(dirs)) for dirs in runs)
    assert len(held) >= 40 and {case.kind for case in held} == {"ego", "following", "free"}
    fitted, _ = descend(train, FIT_START, rounds=1)
    assert mean_error(held, fitted) < 0.75 * imm_error(held)
    assert mean_error(held, fitted) < mean_error(held, DriverModel())
    ego = [case for case in held if case.kind == "ego"]
    assert sampled_scores(ego, fitted)["mean_error_m"] < imm_error(ego)


def test_the_nees_interval_resamples_episodes_not_cases(runs: tuple[list[Path], list[Path]]) -> None:
    """episode_interval on the held-out cases: a value constant over cases has no spread; one that
    differs only between episodes spreads as its episodes do, however many cases each holds."""
    held = load_cases(episodes_of(runs[1]))
    assert episode_interval(held, np.ones(len(held))) == (1.0, 1.0)
    episodes = sorted({(case.run, case.episode) for case in held})
    assert len(episodes) == 2
    by_episode = np.array([float(episodes.index((case.run, case.episode))) for case in held])
    low, high = episode_interval(held, by_episode)
    share = by_episode.mean()  # the cases' share in the second episode
    assert low < share < high and low <= 0.05 * share + 1e-9 and high >= 1.0 - 0.05 * (1.0 - share) - 1e-9


def test_every_driver_field_is_recorded_and_an_older_recording_reads_as_the_default() -> None:
    """The driver keys are recorded whole, at their defaults too; a run recorded before a key existed
    groups by it as its default (the one that keeps the behaviour from before)."""
    drivers = to_dict(EpisodeConfig())["pomcpow"]["drivers"]
    assert {f.name for f in fields(DriverModelConfig)} == set(drivers)
    assert drivers["yield_margin"] == 1.0
    changed = with_overrides(EpisodeConfig(), {"pomcpow.drivers.yield_margin": 4.0})
    assert to_dict(changed)["pomcpow"]["drivers"]["yield_margin"] == 4.0
    # a run recorded before yield_margin existed
    frame = pl.DataFrame({"config.policy": ["pomcpow", "pomcpow"], "config.pomcpow.drivers.max_decel": [4.5, 6.0]})
    keys = group_columns(frame, ["policy", "pomcpow.drivers.yield_margin"])
    assert with_defaults(frame, keys)["config.pomcpow.drivers.yield_margin"].to_list() == [1.0, 1.0]
    with pytest.raises(KeyError):
        group_columns(frame, ["pomcpow.drivers.no_such_field"])


def test_fit_model_writes_a_model_that_run_accepts(runs: tuple[list[Path], list[Path]], tmp_path: Path) -> None:
    out = tmp_path / "model.json"
    args = ["fit-model", *map(str, runs[0]), *[a for d in runs[1] for a in ("--holdout", str(d))],
            "--out", str(out), "--rounds", "1"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "driver model, fitted" in result.output and "IMM CV/CA" in result.output
    model = json.loads(out.read_text())
    assert model["train"]["cases"] > 0 and model["holdout"]["cases"] > 0
    assert model["holdout"]["mean_error_m"] < model["holdout"]["imm_mean_error_m"]
    assert {row["kind"] for row in model["holdout_breakdown"]} >= {"ego", "all"}
    # calibrated per run: every point tried is scored in each training run; held out, each run on its own
    assert all(set(point["runs"]) == {str(d) for d in runs[0]} for point in model["calibration"])
    assert [row["run"] for row in model["holdout_runs"]] == [str(d) for d in runs[1]]
    # the chosen spread covers the held-out truths better than none at all
    drivers = DriverModel(**model["drivers"])
    held = load_cases(episodes_of(runs[1]))
    spreadless = replace(drivers, accel_noise=0.0, yield_prob=1.0, yield_spread=0.0)
    assert model["holdout"]["outside_90"] < sampled_scores(held, spreadless, seed=1)["outside_90"]
    overrides = load_toml(out)
    assert overrides and all(key.startswith("pomcpow.drivers.") for key in overrides)
    fitted = with_overrides(EpisodeConfig(policy="pomcpow"), overrides).validate()
    # the planner takes the fitted model's config keys; its IDM values and structure stay in "drivers"
    assert fitted.pomcpow.drivers == DriverModelConfig(**{f.name: model["drivers"][f.name]
                                                          for f in fields(DriverModelConfig)})
    assert set(model["drivers"]) == {f.name for f in fields(DriverModel)}
    bad = CliRunner().invoke(app, ["fit-model", str(runs[0][0]), "--out", str(tmp_path / "model.txt")])
    assert bad.exit_code == 2 and not (tmp_path / "model.txt").exists()


def test_fit_model_refuses_an_output_it_cannot_write_before_fitting(runs: tuple[list[Path], list[Path]]) -> None:
    """sysfs takes no new files (even as root): the refusal comes before the fit, in one line."""
    result = CliRunner().invoke(app, ["fit-model", str(runs[0][0]), "--out", "/sys/model.json"])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and "/sys cannot be written" in lines[0]
