"""Recordings: every quantity the loop produced is in the .mcap and the .rrd of an episode, read
back and compared; damaged files give clear errors; a run killed with SIGKILL resumes exactly."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from intersect.config import EpisodeConfig, from_dict, with_overrides
from intersect.episode import StepRecord, run_episode
from recordings.format.columns import BELIEF_COLUMNS, PREDICTION_ERROR_COLUMNS
from recordings.format.history import read_history
from recordings.format.interactions import InteractionTracker
from recordings.format.mcap_reader import RecordingError, iter_episodes, read_episode
from recordings.format.mcap_writer import McapRecorder
from recordings.format.memory import MemoryRecorder as KeptEpisode
from recordings.rerun.properties import recording_id
from recordings.rerun.recorder import RerunRecorder
from recordings.rerun.rrd_reader import RrdRecording, read_rrd, verify_rrd

REPO = Path(__file__).resolve().parents[1]
POSITION_TOL = 2e-3  # m: the .rrd stores positions as float32, the .mcap rounds them to 0.1 mm


class MemoryRecorder(KeptEpisode):
    """Keeps what the loop hands to recorders, to compare the files against."""

    @property
    def steps(self) -> list[StepRecord]:
        return self.records

    @property
    def decisions(self) -> list[StepRecord]:
        return [s for s in self.steps if s.decision is not None]


@dataclass
class Recorded:
    memory: MemoryRecorder
    mcap: Path
    rrd: Path


CASES = {
    "ttc": ({"scenario": "right", "policy": "ttc"}, 3),
    "random": ({"scenario": "left", "policy": "random", "world.timeout": 12.0}, 4),
    "pomcp": ({"scenario": "right", "policy": "pomcp", "planner.queries": 150, "world.timeout": 12.0}, 2),
}


@pytest.fixture(scope="module", params=list(CASES))
def recorded(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    overrides, seed = CASES[request.param]
    config = with_overrides(EpisodeConfig(), overrides)
    root = tmp_path_factory.mktemp(f"rec-{request.param}")
    memory = MemoryRecorder()
    mcap, rrd = root / "ep.mcap", root / "ep.rrd"
    run_episode(config, seed, [memory, RerunRecorder(rrd), McapRecorder(mcap)], episode_id="ep-test")
    return Recorded(memory, mcap, rrd)


@pytest.fixture(scope="module")
def rrd_cache() -> dict[Path, RrdRecording]:
    return {}


def load_rrd(recorded: Recorded, cache: dict[Path, RrdRecording]) -> RrdRecording:
    if recorded.rrd not in cache:
        cache[recorded.rrd] = read_rrd(recorded.rrd)
    return cache[recorded.rrd]


# -- the .mcap -------------------------------------------------------------------------------------


def test_mcap_truth_every_step(recorded: Recorded) -> None:
    truth = read_episode(recorded.mcap).records("/truth")
    assert [m["step"] for m in truth] == [s.truth.step for s in recorded.memory.steps]
    for message, step in zip(truth, recorded.memory.steps, strict=True):
        assert message["t"] == pytest.approx(step.truth.t)
        ego = step.truth.ego
        for name in ("s", "x", "y", "heading", "speed", "accel", "length", "width"):
            assert message["ego"][name] == pytest.approx(getattr(ego, name), abs=1e-4)
        assert [c["id"] for c in message["cars"]] == [c.id for c in step.truth.cars]
        for got, car in zip(message["cars"], step.truth.cars, strict=True):
            for name in ("x", "y", "heading", "speed", "accel", "length", "width"):
                assert got[name] == pytest.approx(getattr(car, name), abs=1e-4)


def test_mcap_observations_belief_predictions(recorded: Recorded) -> None:
    episode = read_episode(recorded.mcap)
    decisions = recorded.memory.decisions
    observations, beliefs = episode.records("/observation"), episode.records("/belief")
    assert len(observations) == len(beliefs) == len(decisions)
    for obs, belief, step in zip(observations, beliefs, decisions, strict=True):
        assert step.observation is not None and step.belief is not None
        assert [m["id"] for m in obs["measurements"]] == [m.id for m in step.observation.measurements]
        for got, m in zip(obs["measurements"], step.observation.measurements, strict=True):
            assert (got["x"], got["y"], got["speed"]) == pytest.approx((m.x, m.y, m.speed), abs=1e-4)
        for got, track in zip(belief["tracks"], step.belief.tracks, strict=True):
            assert got["id"] == track.id
            np.testing.assert_allclose(got["mean"], track.mean)
            np.testing.assert_allclose(np.reshape(got["cov"], (6, 6)), track.cov)
            assert (got["mu_cv"], got["mu_ca"]) == pytest.approx(tuple(track.mu))
    made = [s for s in recorded.memory.steps if s.predictions is not None]
    predictions = episode.records("/prediction")
    assert len(predictions) == len(made) > 0
    for got, step in zip(predictions, made, strict=True):
        assert step.predictions is not None
        for track in got["tracks"]:
            expected = step.predictions[track["id"]]
            np.testing.assert_allclose(np.stack([track["x"], track["y"]], axis=1), expected, atol=1e-4)


def test_mcap_prediction_errors_decisions_events(recorded: Recorded) -> None:
    episode = read_episode(recorded.mcap)
    errors = [e for m in episode.records("/prediction_error") for e in m["errors"]]
    expected = [e for s in recorded.memory.steps for e in s.prediction_errors]
    assert len(errors) == len(expected)
    for got, e in zip(errors, expected, strict=True):
        assert (got["id"], got["horizon"]) == (e.track_id, e.horizon)
        assert got["error"] == pytest.approx(e.error_m, abs=1e-4)
    decisions = episode.records("/decision")
    for got, step in zip(decisions, recorded.memory.decisions, strict=True):
        assert step.decision is not None
        assert got["accel"] == step.decision.accel and got["decision"] == step.decision_index
        assert json.loads(json.dumps(got["info"])) == _jsonable(step.decision.info)
    final = [e for e in episode.records("/event") if e["kind"] in ("collision", "success", "timeout")]
    loop_events = [e for s in recorded.memory.steps for e in s.events]
    assert [(e["kind"], e["other_id"]) for e in final] == [(e.kind, e.other_id) for e in loop_events]
    assert episode.summary["outcome"] == recorded.memory.result.outcome  # type: ignore[union-attr]


def test_mcap_interactions_match_the_truth(recorded: Recorded) -> None:
    episode = read_episode(recorded.mcap)
    tracker = InteractionTracker(recorded.memory.header.config["world"]["lane_width"])  # type: ignore[union-attr]
    expected, onsets = {}, []
    for step in recorded.memory.steps:
        current, new = tracker.update(step.truth)
        if current:
            expected[step.truth.step] = [(i.id, i.kind) for i in current]
        onsets += [(step.truth.step, i.id, f"{i.kind}_for_ego") for i in new]
    got = {m["step"]: [(c["id"], c["kind"]) for c in m["cars"]] for m in episode.records("/interaction")}
    assert got == expected
    events = [(e["step"], e["other_id"], e["kind"]) for e in episode.records("/event")
              if e["kind"].endswith("_for_ego")]
    assert events == onsets


def test_mcap_metadata_explains_the_episode(recorded: Recorded) -> None:
    header = read_episode(recorded.mcap).header
    loop = recorded.memory.header
    assert loop is not None
    assert header["config"] == loop.config and header["seeds"] == loop.seeds.to_dict()
    assert header["versions"] == loop.versions and len(header["git_commit"]) in (7, 40) or header[
        "git_commit"] == "unknown"
    assert header["started_at"] == pytest.approx(loop.started_at)
    result = read_episode(recorded.mcap).metadata["result"]
    assert float(result["ended_at"]) >= loop.started_at
    assert "/" not in json.dumps(header["config"]).replace("/s", "")  # no paths in the config


def test_the_codec_decodes_interactions_the_header_and_columns(recorded: Recorded) -> None:
    history = read_history(recorded.mcap)
    loop = recorded.memory.header
    assert loop is not None
    tracker = InteractionTracker(loop.config["world"]["lane_width"])
    expected = {}
    for step in recorded.memory.steps:
        current, _ = tracker.update(step.truth)
        if current:
            expected[step.truth.step] = [(i.id, i.kind, round(i.gap, 4), round(i.speed, 4)) for i in current]
    assert {r.step: [(c.id, c.kind, c.gap, c.speed) for c in r.cars] for r in history.interactions()} == expected
    header = history.header
    assert (header.episode_id, header.config, header.seeds, header.versions) == (
        loop.episode_id, loop.config, loop.seeds, loop.versions)
    assert header.started_at == pytest.approx(loop.started_at) and history.config == from_dict(loop.config)
    assert header.path.s_exit == pytest.approx(loop.path.s_exit)

    tracks = [(b.t, k) for b in history.beliefs.values() for k in b.tracks]
    columns = history.belief_columns()
    assert columns.columns == list(BELIEF_COLUMNS) and columns.height == len(tracks) > 0
    for row, (t, track) in zip(columns.iter_rows(named=True), tracks, strict=True):
        assert (row["t"], row["id"], row["mu_ca"]) == (t, track.id, track.mu[1])
        assert [row[k] for k in BELIEF_COLUMNS[3:]] == list(track.mean)
    errors = [e for step in sorted(history.prediction_errors) for e in history.prediction_errors[step]]
    frame = history.prediction_error_columns()
    assert frame.columns == list(PREDICTION_ERROR_COLUMNS) and frame.height == len(errors) > 0
    assert frame.rows() == [(e.t_made, e.track_id, e.horizon, e.error_m) for e in errors]


def test_mcap_reads_with_the_plain_library(recorded: Recorded, tmp_path: Path) -> None:
    """The doc's snippet, run in a fresh interpreter that never imports this project."""
    snippet = (REPO / "docs" / "recording-format.md").read_text().split("```python\n")[1].split("```")[0]
    script = snippet.replace("ep-00000.mcap", str(recorded.mcap)) + (
        "\nimport sys\nassert not any(m.split('.')[0] in ('intersect', 'recordings') for m in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                         env={"PATH": os.environ["PATH"]}, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "/truth" in out.stdout


# -- the .rrd --------------------------------------------------------------------------------------


def _rows(frame, column: str) -> dict[int, object]:  # noqa: ANN001
    return {int(s): v for s, v in zip(frame["step"], frame[column], strict=True) if v is not None}


def test_rrd_verifies_and_carries_the_metadata(recorded: Recorded, rrd_cache: dict) -> None:
    verify_rrd(recorded.rrd)
    rrd = load_rrd(recorded, rrd_cache)
    loop = recorded.memory.header
    assert loop is not None
    props = rrd.properties()
    assert rrd.config == loop.config
    assert props["seeds"] == loop.seeds.to_dict()
    assert props["versions"] == loop.versions
    episode = props["episode"]
    assert episode["recording_id"] == recording_id(loop.episode_id, loop.seeds.episode)
    assert episode["outcome"] == recorded.memory.result.outcome  # type: ignore[union-attr]
    assert episode["started_at"] == pytest.approx(loop.started_at) and episode["ended_at"] >= loop.started_at
    assert episode["git_commit"]
    assert json.loads(props["ego_path"]["json"]) == loop.path.to_dict()


def test_rrd_cars_ego_and_time_series(recorded: Recorded, rrd_cache: dict) -> None:
    rrd = load_rrd(recorded, rrd_cache)
    steps = recorded.memory.steps
    cars = rrd.entity("/world/cars")
    labels, strips = _rows(cars, "/world/cars:LineStrips2D:labels"), _rows(cars, "/world/cars:LineStrips2D:strips")
    assert sorted(strips) == [s.truth.step for s in steps]
    for step in steps[:: max(1, len(steps) // 25)]:
        assert list(labels.get(step.truth.step, [])) == [c.id for c in step.truth.cars]
        for strip, car in zip(strips[step.truth.step], step.truth.cars, strict=True):
            centre = np.mean(np.asarray(list(strip), float)[:4], axis=0)
            assert np.allclose(centre, (car.x, car.y), atol=POSITION_TOL)
    series = rrd.entity("/plots/**")
    ego = _rows(series, "/plots/ego:Scalars:scalars")
    np.testing.assert_allclose([list(map(float, ego[s.truth.step])) for s in steps],
                               [[s.truth.ego.speed, s.truth.ego.accel] for s in steps])
    names = rrd.entity("/plots/**", index=None)
    assert list(names["/plots/ego:SeriesLines:names"][0]) == ["speed (m/s)", "accel (m/s^2)"]
    action = _rows(series, "/plots/decision/action:Scalars:scalars")
    assert {k: float(v[0]) for k, v in action.items()} == pytest.approx(
        {s.truth.step: s.decision.accel for s in recorded.memory.decisions})  # type: ignore[union-attr]
    if "q" in recorded.memory.decisions[0].decision.info:  # type: ignore[union-attr]
        q = _rows(series, "/plots/decision/q:Scalars:scalars")
        n = _rows(series, "/plots/planner/n:Scalars:scalars")
        for s in recorded.memory.decisions:
            info = s.decision.info  # type: ignore[union-attr]
            assert list(map(float, q[s.truth.step])) == pytest.approx(list(info["q"]))
            assert list(map(float, n[s.truth.step])) == pytest.approx(list(info["n"]))
        actions = loop_actions(recorded)
        assert len(names["/plots/decision/q:SeriesLines:names"][0]) == len(actions)


def loop_actions(recorded: Recorded) -> list[float]:
    assert recorded.memory.header is not None
    return list(recorded.memory.header.config["actions"])


def test_rrd_measurements_tracks_predictions_errors(recorded: Recorded, rrd_cache: dict) -> None:
    rrd = load_rrd(recorded, rrd_cache)
    decisions = recorded.memory.decisions
    world = rrd.entity("/world/**")
    measured = _rows(world, "/world/measurements:Points2D:positions")
    estimates = _rows(world, "/world/tracks/estimate:Points2D:positions")
    ellipses = _rows(world, "/world/tracks/covariance:LineStrips2D:strips")
    for step in decisions:
        assert step.observation is not None and step.belief is not None
        k = step.truth.step
        np.testing.assert_allclose(np.asarray(list(measured.get(k, [])), float).reshape(-1, 2),
                                   [(m.x, m.y) for m in step.observation.measurements] or np.empty((0, 2)),
                                   atol=POSITION_TOL)
        np.testing.assert_allclose(np.asarray(list(estimates.get(k, [])), float).reshape(-1, 2),
                                   [(t.mean[0], t.mean[3]) for t in step.belief.tracks] or np.empty((0, 2)),
                                   atol=POSITION_TOL)
        assert len(ellipses.get(k, [])) == len(step.belief.tracks)
    series = rrd.entity("/plots/**")
    last = decisions[-1]
    for track in last.belief.tracks:  # type: ignore[union-attr]
        mu = _rows(series, f"/plots/mu_ca/{track.id}:Scalars:scalars")
        assert float(mu[last.truth.step][0]) == pytest.approx(float(track.mu[1]))
    predictions = _rows(world, "/world/tracks/prediction:LineStrips2D:strips")
    made = [s for s in recorded.memory.steps if s.predictions]
    for step in made[:5]:
        strips = [np.asarray(list(p), float) for p in predictions[step.truth.step]]
        for strip, tid in zip(strips, sorted(step.predictions), strict=True):  # type: ignore[arg-type]
            np.testing.assert_allclose(strip[1:], step.predictions[tid], atol=POSITION_TOL)  # type: ignore[index]
    errors = [s for s in recorded.memory.steps if s.prediction_errors]
    assert errors, "a 12 s episode scores predictions"
    style = rrd.entity("/plots/**", index=None)
    assert len(style["/plots/prediction_error:SeriesPoints:names"][0]) == 15  # points: NaN breaks no line
    column = _rows(series, "/plots/prediction_error:Scalars:scalars")
    assert sorted(column) == [s.truth.step for s in errors]
    for step in errors[:: max(1, len(errors) // 10)]:
        row = np.asarray(list(column[step.truth.step]), float)
        for h in range(1, len(row) + 1):
            due = [e.error_m for e in step.prediction_errors if e.horizon == h]
            if due:
                assert row[h - 1] == pytest.approx(np.mean(due))
            else:
                assert np.isnan(row[h - 1])


def test_rrd_text_log_has_every_decision_and_event(recorded: Recorded, rrd_cache: dict) -> None:
    log = load_rrd(recorded, rrd_cache).entity("/log")
    texts = [t for row in log["/log:TextLog:text"] if row is not None for t in row]
    assert sum(t.startswith("decision ") for t in texts) == len(recorded.memory.decisions)
    for event in (e for s in recorded.memory.steps for e in s.events):
        assert any(event.kind.upper() in t for t in texts)


# -- damage, abort, kill ---------------------------------------------------------------------------


def test_damaged_files_give_errors_naming_them(recorded: Recorded, tmp_path: Path) -> None:
    bad_mcap, bad_rrd = tmp_path / "cut.mcap", tmp_path / "cut.rrd"
    bad_mcap.write_bytes(recorded.mcap.read_bytes()[: recorded.mcap.stat().st_size // 2])
    bad_rrd.write_bytes(recorded.rrd.read_bytes()[: recorded.rrd.stat().st_size // 2])
    with pytest.raises(RecordingError, match="cut.mcap"):
        read_episode(bad_mcap)
    with pytest.raises(RecordingError, match="cut.rrd"):
        read_rrd(bad_rrd)
    with pytest.raises(RecordingError, match="cut.rrd"):
        verify_rrd(bad_rrd)
    with pytest.raises(RecordingError, match="cut.mcap"):
        list(iter_episodes([recorded.mcap, bad_mcap]))
    with pytest.warns(RuntimeWarning, match="cut.mcap"):
        kept = list(iter_episodes([recorded.mcap, bad_mcap], skip_corrupt=True))
    assert [e.path for e in kept] == [recorded.mcap]


class Explodes(MemoryRecorder):
    def on_step(self, record: StepRecord) -> None:
        if record.truth.step == 20:
            raise RuntimeError("boom")


def test_an_aborted_episode_leaves_no_file(tmp_path: Path) -> None:
    config = EpisodeConfig().validate()
    with pytest.raises(RuntimeError, match="boom"):
        run_episode(config, 1, [RerunRecorder(tmp_path / "a.rrd"), McapRecorder(tmp_path / "a.mcap"), Explodes()])
    assert list(tmp_path.iterdir()) == []


def _intersect(*args: str) -> list[str]:
    return [sys.executable, "-m", "cli.main", *args]


def _metrics(out: Path) -> dict:
    text = subprocess.run(_intersect("metrics", str(out), "--format", "json"), cwd=REPO, capture_output=True,
                          text=True, check=True, timeout=120).stdout
    return json.loads(text)


def test_sigkill_midway_then_resume_matches_an_uninterrupted_run(tmp_path: Path) -> None:
    args = ["run", "--policy", "ttc", "--episodes", "6", "--seed", "5", "--quiet"]
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    process = subprocess.Popen(_intersect(*args, "--out", str(killed)), cwd=REPO, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 90
    while len(list((killed / "episodes").glob("*.mcap"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # land somewhere inside a later episode
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    finals = sorted((killed / "episodes").glob("*.mcap"))
    assert 2 <= len(finals) < 6, "kill the run midway"
    for mcap in finals:
        read_episode(mcap)
        verify_rrd(mcap.with_suffix(".rrd"))
    for rrd in (killed / "episodes").glob("*.rrd"):
        verify_rrd(rrd)  # an .rrd whose .mcap is missing is still complete if final-named
    subprocess.run(_intersect(*args, "--out", str(killed), "--resume"), cwd=REPO, env=env, check=True,
                   capture_output=True, timeout=180)
    subprocess.run(_intersect(*args, "--out", str(whole)), cwd=REPO, env=env, check=True, capture_output=True,
                   timeout=180)
    assert not list((killed / "episodes").glob("*.part"))
    assert len(list((killed / "episodes").glob("*.rrd"))) == 6
    assert _metrics(killed) == _metrics(whole)
    for mcap in sorted((whole / "episodes").glob("*.mcap")):
        a, b = read_episode(mcap), read_episode(killed / "episodes" / mcap.name)
        assert a.header["seeds"] == b.header["seeds"] and a.messages["/truth"] == b.messages["/truth"]


def _jsonable(value: object) -> object:
    """What JSON keeps of a policy's info: non-finite floats become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def test_a_recording_with_a_retired_config_key_still_reads_for_metrics_and_failures(ttc_run: Path,
                                                                                     tmp_path: Path) -> None:
    """Keys the config no longer has (intersect.config.RETIRED) in an older run's manifest and episode
    headers: the run is still read (metrics, failures, episodes); a config given by hand with one is
    refused."""
    from typer.testing import CliRunner

    from cli.main import app
    from intersect.config import RETIRED, ConfigError
    from tests.mcap_edit import rewrite_mcap

    old = tmp_path / "old"
    shutil.copytree(ttc_run, old, ignore=shutil.ignore_patterns(".intersect.lock", ".cache"))
    manifest = json.loads((old / "manifest.json").read_text())
    config = manifest["config"]
    config["pomcpow"]["braking_threshold"] = 0.4
    config["pomcpow"]["drivers"]["surprise_prob"] = 0.1
    config["planner"]["rollout"] = "ttc"
    config["planner"]["yielding"], config["belief"]["no_reversing"] = True, True
    assert {"pomcpow.braking_threshold", "pomcpow.drivers.surprise_prob", "planner.rollout", "planner.yielding",
            "belief.no_reversing"} <= RETIRED.keys()
    (old / "manifest.json").write_text(json.dumps(manifest))
    for episode in sorted((old / "episodes").glob("*.mcap")):
        rewrite_mcap(episode, tmp_path / "edited.mcap", header={"config": json.dumps(config)})
        shutil.move(tmp_path / "edited.mcap", episode)
    history = read_history(sorted((old / "episodes").glob("*.mcap"))[0])
    original = json.loads((ttc_run / "manifest.json").read_text())["config"]
    assert history.config_dict["pomcpow"]["braking_threshold"] == 0.4 and history.config == from_dict(original)
    runner = CliRunner()
    for args in (["metrics", str(old), "--format", "json"], ["failures", str(old)],
                 ["episodes", str(old), "--format", "json"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, (args, result.output)
    before, after = (runner.invoke(app, ["metrics", str(run), "--format", "json"]).stdout for run in (ttc_run, old))
    assert after == before and json.loads(after.splitlines()[0])["episodes"] == 3
    with pytest.raises(ConfigError, match="unknown config key 'belief.no_reversing'"):
        from_dict(config)
