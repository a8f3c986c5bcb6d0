"""pomcpow's driver model against recorded reactive traffic (real SUMO, real POMCP episodes), and
`intersect fit-model` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from analysis.drivers import imm_error, load_cases, mean_error
from cli.main import app
from intersect.config import DriverModelConfig, EpisodeConfig, load_toml, with_overrides
from recordings.run import RunDirectory
from recordings.runner.local import run_batch


def pomcp_run(root: Path, seed: int, episodes: int) -> Path:
    """Left turns of the paper's POMCP: it makes SUMO's drivers brake and queue for it."""
    config = with_overrides(EpisodeConfig(scenario="left", policy="pomcp"),
                            {"world.density": 0.5, "planner.queries": 500}).validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=seed, episodes=episodes))
    return root


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return (pomcp_run(tmp_path_factory.mktemp("train"), 31, 2),
            pomcp_run(tmp_path_factory.mktemp("held"), 32, 2))


def test_the_driver_model_beats_cv_ca_on_held_out_reactive_traffic(runs: tuple[Path, Path]) -> None:
    cases = load_cases(sorted((runs[1] / "episodes").glob("*.mcap")))
    assert len(cases) >= 20
    assert mean_error(cases, DriverModelConfig()) < imm_error(cases)


def test_fit_model_writes_a_model_that_run_accepts(runs: tuple[Path, Path], tmp_path: Path) -> None:
    out = tmp_path / "model.json"
    result = CliRunner().invoke(app, ["fit-model", str(runs[0]), "--holdout", str(runs[1]), "--out", str(out),
                                      "--rounds", "1"])
    assert result.exit_code == 0, result.output
    model = json.loads(out.read_text())
    assert model["train"]["cases"] > 0 and model["holdout"]["cases"] > 0
    assert model["train"]["mean_error_m"] <= model["trace"][0]["mean_error_m"] + 0.2  # sampled vs noise-free
    overrides = load_toml(out)
    assert overrides and all(key.startswith("pomcpow.drivers.") for key in overrides)
    with_overrides(EpisodeConfig(policy="pomcpow"), overrides).validate()
    bad = CliRunner().invoke(app, ["fit-model", str(runs[0]), "--out", str(tmp_path / "model.txt")])
    assert bad.exit_code == 2 and not (tmp_path / "model.txt").exists()
