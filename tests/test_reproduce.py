"""Re-running a recorded episode from its recording alone: identical as recorded, a located
divergence under an override or a tampered recording."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from intersect.config import EpisodeConfig
from intersect.episode import run_episode
from recordings.format.mcap_reader import read_episode
from recordings.format.mcap_writer import McapRecorder
from recordings.format.memory import MemoryRecorder
from recordings.runner.reproduce import reproduce

runner = CliRunner()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MemoryRecorder]:
    root = tmp_path_factory.mktemp("reproduce")
    memory = MemoryRecorder()
    config = EpisodeConfig(scenario="right", policy="ttc").validate()
    run_episode(config, 3, [memory, McapRecorder(root / "ep.mcap")], episode_id="ep-00003")
    return root / "ep.mcap", memory


def test_as_recorded_it_reproduces_step_for_step(recorded: tuple[Path, MemoryRecorder], tmp_path: Path) -> None:
    path, memory = recorded
    result = runner.invoke(app, ["reproduce", str(path), "--format", "json", "--out", str(tmp_path), "--no-rrd"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["identical"] and report["divergence"] is None
    assert report["steps_compared"] == len(memory.records)
    assert report["decisions_compared"] == sum(r.decision is not None for r in memory.records)
    assert report["recorded"] == report["now"]
    again = read_episode(tmp_path / "ep-00003.mcap")  # the re-run's own recording, as the first
    assert again.records("/truth") == read_episode(path).records("/truth")
    assert not (tmp_path / "ep-00003.rrd").exists()


def test_an_override_is_a_counterfactual_in_the_same_traffic(recorded: tuple[Path, MemoryRecorder]) -> None:
    path, memory = recorded
    waited = [r.truth.t for r in memory.records if r.decision is not None and r.decision.accel <= 0]
    assert waited, "premise: the TTC policy held or braked at least once in this episode"
    r = reproduce(path, {"ttc.threshold": 0.5})
    assert not r.identical and r.divergence is not None
    assert r.divergence.t <= waited[-1] + 1e-9 and "decision" in r.divergence.what
    assert r.now["time_to_cross"] is None or r.now["time_to_cross"] < r.recorded["time_to_cross"]


def test_a_recording_that_does_not_match_is_exit_1_naming_the_step(recorded: tuple[Path, MemoryRecorder],
                                                                   tmp_path: Path) -> None:
    _, memory = recorded
    tampered = tmp_path / "tampered.mcap"
    writer = McapRecorder(tampered)
    assert memory.header is not None and memory.result is not None
    writer.begin(memory.header)
    for record in memory.records:
        if record.truth.step == 40:
            ego = replace(record.truth.ego, x=record.truth.ego.x + 1.0)
            record = replace(record, truth=replace(record.truth, ego=ego))
        writer.on_step(record)
    writer.end(memory.result)
    result = runner.invoke(app, ["reproduce", str(tampered)])
    assert result.exit_code == 1
    assert "first divergence at t=2.00 s (step 40): the ego is 1.000 m from where it was recorded" in result.stdout
    assert "did not reproduce as recorded" in result.stderr


def test_a_damaged_recording_is_one_line_exit_2(recorded: tuple[Path, MemoryRecorder], tmp_path: Path) -> None:
    path, _ = recorded
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    result = runner.invoke(app, ["reproduce", str(cut)])
    assert result.exit_code == 2 and "cut.mcap" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    bad = runner.invoke(app, ["reproduce", str(path), "--set", "planner.nothing=1"])
    assert bad.exit_code == 2 and "unknown config key" in bad.stderr


def test_a_recording_of_a_retired_variant_is_refused_by_name_and_one_of_retired_defaults_reproduces(
        recorded: tuple[Path, MemoryRecorder], tmp_path: Path) -> None:
    """A recording whose config switched on a variant since removed (intersect.config.RETIRED) is
    not re-run as something else: one line naming the variant, exit 2. The same recording with the
    retired keys at today's behaviour, and with obstacle distribution keys the config once had
    (they acted only with a retired choice), reproduces step for step."""
    from tests.mcap_edit import rewrite_mcap

    path, _ = recorded
    config = read_episode(path).config
    retired = tmp_path / "retired.mcap"
    config["planner"].update({"yielding": True, "yield_min_gap": 2.5, "lateral_noise": 0.0})
    rewrite_mcap(path, retired, header={"config": json.dumps(config)})
    result = runner.invoke(app, ["reproduce", str(retired)])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and "Traceback" not in result.output, result.output
    assert "it used planner.yielding=true, a variant that is retired" in lines[0] and "lateral_noise" not in lines[0]
    kept = tmp_path / "kept.mcap"
    config["planner"]["yielding"] = False
    config["belief"]["no_reversing"] = False
    config["occlusion"] = {"building_width_min": 5.0, "building_width_max": 20.0}
    rewrite_mcap(path, kept, header={"config": json.dumps(config)})
    result = runner.invoke(app, ["reproduce", str(kept), "--format", "json"])
    assert result.exit_code == 0 and json.loads(result.stdout)["identical"], result.output


def test_a_run_directory_is_audited_on_a_sample_of_its_episodes(tmp_path: Path) -> None:
    from recordings.runner.reproduce import sample_episodes

    out = tmp_path / "run"
    made = runner.invoke(app, ["run", "--scenario", "left", "--policy", "ttc", "--episodes", "5", "--seed", "4",
                               "--no-rrd", "--quiet", "--out", str(out)])
    assert made.exit_code == 0, made.output
    result = runner.invoke(app, ["reproduce", str(out), "--sample", "3"])
    assert result.exit_code == 0, result.output
    lines = result.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines[:3]] == ["ep-00000", "ep-00002", "ep-00004"]
    assert all("identical" in line for line in lines[:3]) and lines[-1].startswith("3 of 3 episodes identical")
    paths = [Path(f"ep-{i}") for i in range(10)]
    assert sample_episodes(paths, 4) == [paths[0], paths[3], paths[6], paths[9]]
    assert sample_episodes(paths, 20) == paths and sample_episodes(paths, 1) == [paths[0]]
