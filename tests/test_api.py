"""The per-episode, per-step and per-decision frames (analysis.api), `intersect episodes`, and the
example script that compares two runs, all on small real runs."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import polars as pl
import pytest
from typer.testing import CliRunner

from analysis import api
from cli.main import app
from intersect.config import EpisodeConfig
from recordings.format.history import read_history
from recordings.format.run import RunDirectory, current_umask
from recordings.format.side import side_path
from recordings.runner.local import run_batch

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def pomcpow_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two pomcpow episodes on a small search budget (a policy with Q values and a belief)."""
    root = tmp_path_factory.mktemp("pomcpow-run")
    config = EpisodeConfig(scenario="left", policy="pomcpow").validate()
    from intersect.config import with_overrides

    config = with_overrides(config, {"pomcpow.queries": 200})
    run_batch(config, root, RunDirectory(root).create(config, run_seed=3, episodes=2, rrd=False), rrd=False)
    return root


def test_episodes_one_row_per_episode_with_metrics_and_config(ttc_run: Path, pomcpow_run: Path) -> None:
    frame = api.episodes([ttc_run, pomcpow_run])
    assert frame.height == 3 + 2
    assert frame.columns[:len(api.EPISODE_COLUMNS)] == list(api.EPISODE_COLUMNS)
    config = [c for c in frame.columns if c.startswith("config.")]
    assert config == sorted(config) and "config.pomcpow.queries" in config and "config.actions" in config
    assert frame.filter(pl.col("policy") == "pomcpow")["config.pomcpow.queries"].to_list() == [200, 200]
    assert frame.filter(pl.col("policy") == "ttc")["config.pomcpow.queries"].to_list() == [2000] * 3  # the default
    # every config field is filled, also those a recording of the open junction leaves out
    assert not [c for c in config if frame[c].null_count()]
    assert frame["run"].to_list() == [str(ttc_run)] * 3 + [str(pomcpow_run)] * 2
    # each row is the recording's own: its outcome and duration as the history holds them
    for row in frame.iter_rows(named=True):
        history = read_history(row["file"], topics=("/episode",))
        assert (row["episode_id"], row["outcome"], row["duration"]) == (
            history.episode_id, history.result.outcome, history.result.t_end)


def test_interval_columns_split_into_lo_and_hi() -> None:
    frame = pl.DataFrame({"collision": [0.1], "collision_ci": [[0.0, 0.3]], "config.actions": [[-4.0, 2.0]]})
    split = api.interval_columns(frame)
    assert split.columns == ["collision", "collision_ci_lo", "collision_ci_hi", "config.actions"]
    assert split.row(0) == (0.1, 0.0, 0.3, "[-4.0, 2.0]")


def test_episodes_command_formats_agree(ttc_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "e.parquet"
    result = runner.invoke(app, ["episodes", str(ttc_run), "--format", "parquet", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.stat().st_mode & 0o777 == 0o666 & ~current_umask()  # as any file the user writes, not 0600
    parquet = pl.read_parquet(out)
    csv = runner.invoke(app, ["episodes", str(ttc_run), "--format", "csv"])
    lines = runner.invoke(app, ["episodes", str(ttc_run), "--format", "json"]).stdout.splitlines()
    assert csv.exit_code == 0
    header = csv.stdout.splitlines()[0].split(",")
    assert header == parquet.columns  # no list in these columns but config.* lists, kept as JSON text
    rows = [json.loads(line) for line in lines]
    assert [r["episode_id"] for r in rows] == parquet["episode_id"].to_list()
    assert [r["time_to_cross"] for r in rows] == parquet["time_to_cross"].to_list()
    assert json.loads(rows[0]["config.actions"]) == parquet["config.actions"][0].to_list()


def test_episodes_command_refuses_bad_input(ttc_run: Path, tmp_path: Path) -> None:
    for args, says in ((["--format", "xml"], "--format xml"), (["--format", "parquet"], "give --out"),
                       (["--out", str(tmp_path)], "is a directory"),
                       (["--out", str(tmp_path / "no" / "e.csv")], "does not exist")):
        result = runner.invoke(app, ["episodes", str(ttc_run), *args])
        assert result.exit_code != 0 and says in result.output, result.output
        assert "Traceback" not in result.output
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_steps_one_row_per_car_per_step(pomcpow_run: Path) -> None:
    frame = api.steps(pomcpow_run)
    path = RunDirectory(pomcpow_run).completed()[0]
    history = read_history(path)
    one = frame.filter(pl.col("episode_id") == history.episode_id)
    assert one.height == sum(1 + len(w.cars) for w in history.truth)
    assert one.filter(pl.col("car") == "ego").height == len(history.truth)
    # a measured car's observation and the belief at a decision, as the history holds them
    step = sorted(history.beliefs)[4]
    track = history.beliefs[step].tracks[0]
    row = one.filter((pl.col("step") == step) & (pl.col("car") == track.id)).row(0, named=True)
    assert (row["belief_x"], row["belief_vy"]) == (track.mean[0], track.mean[4])
    measured = {m.id: m for m in history.observations[step].measurements}[track.id]
    assert (row["obs_x"], row["obs_y"]) == (measured.x, measured.y)
    truth = {c.id: c for c in history.truth_by_step[step].cars}[track.id]
    assert (row["x"], row["speed"]) == (truth.x, truth.speed)
    # the realised prediction errors, one column per horizon
    err_step = sorted(history.prediction_errors)[-1]
    error = history.prediction_errors[err_step][0]
    got = one.filter((pl.col("step") == err_step) & (pl.col("car") == error.track_id))
    assert got[f"pred_error_h{error.horizon}"].to_list() == [error.error_m]
    assert f"pred_error_h{history.config.belief.horizons}" in frame.columns


def test_decisions_carry_action_and_info(ttc_run: Path, pomcpow_run: Path) -> None:
    frame = api.decisions([ttc_run, pomcpow_run])
    history = read_history(RunDirectory(pomcpow_run).completed()[1], topics=("/decision", "/episode"))
    mine = frame.filter(pl.col("episode_id") == history.episode_id, pl.col("run") == str(pomcpow_run))
    assert mine["accel"].to_list() == [d.accel for d in history.decisions]
    assert mine["info.q"].to_list() == [d.info["q"] for d in history.decisions]
    assert frame.filter(pl.col("policy") == "ttc")["info.q"].null_count() == frame.filter(
        pl.col("policy") == "ttc").height


def test_compare_two_runs_example_runs(ttc_run: Path, pomcpow_run: Path, tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """The example script, executed as a user runs it, on two tiny real runs."""
    monkeypatch.setenv("INTERSECT_RUN_A", str(ttc_run))
    monkeypatch.setenv("INTERSECT_RUN_B", str(pomcpow_run))
    monkeypatch.setenv("INTERSECT_FIGURE", str(tmp_path / "compare.png"))
    scope = runpy.run_path(str(ROOT / "examples" / "compare_two_runs.py"), run_name="__main__")
    summary = scope["summary"]
    assert summary["policy"].to_list() == ["ttc", "pomcpow"]
    assert summary["N"].to_list() == [3, 2]
    assert (tmp_path / "compare.png").stat().st_size > 10_000


def _same_tracks(a: tuple, b: tuple) -> bool:
    import numpy as np

    return all(np.array_equal(getattr(x, f), getattr(y, f), equal_nan=x is not None and getattr(x, f).dtype != object)
               for x, y in zip(a, b, strict=True) for f in x.__dataclass_fields__)


def test_typed_truth_decoder_matches_the_json_one(ttc_run: Path, pomcpow_run: Path) -> None:
    from recordings.format.codec import loads
    from recordings.format.columns import decode_truth_tracks, decode_truth_tracks_raw
    from recordings.format.mcap_reader import read_episode

    for path in [*RunDirectory(ttc_run).completed(), *RunDirectory(pomcpow_run).completed()]:
        raw = read_episode(path, ("/truth", "/episode")).messages["/truth"]
        assert _same_tracks(decode_truth_tracks_raw(raw), decode_truth_tracks(loads(b"[" + b",".join(raw) + b"]")))
    nulls = [b'{"t":0.0,"step":0,"ego":{"s":null,"x":0,"y":0,"heading":0,"speed":1,"accel":null,"length":4.5,'
             b'"width":1.8},"cars":[{"id":"a","x":1,"y":null,"heading":0,"speed":2,"accel":0,"length":5,"width":2,'
             b'"kind":"blind"}]}']
    odd = [nulls[0].replace(b'"step":0', b'"step":"0"')]  # a shape the typed decoder refuses: the JSON path reads it
    for raw in (nulls, odd):
        assert _same_tracks(decode_truth_tracks_raw(raw), decode_truth_tracks(loads(raw[0].join([b"[", b"]"]))))
    with pytest.raises(ValueError):
        decode_truth_tracks_raw([b'{"t":0.0,"st'])


def test_bench_analysis_reports_both_paths(ttc_run: Path) -> None:
    result = runner.invoke(app, ["bench", "analysis", str(ttc_run), "--repeats", "1", "--format", "json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["same_rows"] is True and report["same_frame"] is True and report["episodes"] == 3
    assert report["steps"] == sum(read_history(p, topics=("/episode",)).result.steps
                                  for p in RunDirectory(ttc_run).completed())
    measures = ("cold_json", "cold_typed", "truth_read_json", "truth_read_typed", "cold_frame_mcap",
                "cold_frame_side", "cached")
    assert min(report[f"{m}_{clock}us_per_step"] for m in measures for clock in ("", "cpu_")) > 0
    assert all(side_path(p).exists() for p in RunDirectory(ttc_run).completed())  # a run made without: built
    bad = runner.invoke(app, ["bench", "analysis", str(ttc_run), "--repeats", "0"])
    assert bad.exit_code == 2 and "--repeats 0" in bad.output


def test_foxglove_scene_holds_every_step(ttc_run: Path, tmp_path: Path) -> None:
    """The separate scene file: Foxglove's schemas, one SceneUpdate and one FrameTransform per step,
    the road once, the ego and every car at each step, the belief at each decision."""
    pytest.importorskip("foxglove")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    episode = RunDirectory(ttc_run).completed()[0]
    before = episode.read_bytes()
    out = tmp_path / "scene.mcap"
    result = runner.invoke(app, ["foxglove", str(episode), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert episode.read_bytes() == before  # the recording is left as it is
    history = read_history(episode)
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert {t: s.name for t, s in schemas.items()} == {"/scene": "foxglove.SceneUpdate",
                                                           "/tf": "foxglove.FrameTransform"}
        pool = descriptor_pool.DescriptorPool()
        for file in descriptor_pb2.FileDescriptorSet.FromString(schemas["/scene"].data).file:
            pool.Add(file)
        update = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))
        scenes = [update.FromString(m.data) for _, _, m in reader.iter_messages(topics=["/scene"])]
        tfs = list(reader.iter_messages(topics=["/tf"]))
    assert len(scenes) == len(tfs) == len(history.truth)
    assert [e.id for e in scenes[0].entities].count("road") == 1
    assert not any(e.id == "road" for s in scenes[1:] for e in s.entities)
    for scene, world in zip(scenes, history.truth, strict=True):
        ids = {e.id for e in scene.entities}
        assert {"ego", *(f"car/{c.id}" for c in world.cars)} <= ids
        assert ("belief" in ids) == (world.step in history.beliefs)
        ego = next(e for e in scene.entities if e.id == "ego").cubes[0]
        assert (ego.pose.position.x, ego.pose.position.y) == (world.ego.x, world.ego.y)
    bad = runner.invoke(app, ["foxglove", str(episode), "--out", str(episode)])
    assert bad.exit_code == 2 and "the recording itself" in bad.output


def test_browse_rows_show_a_dash_for_missing_text() -> None:
    from analysis.browse import COLUMNS, metrics_of

    row = dict.fromkeys(COLUMNS) | {"outcome": "success", "failure_class": "-", "time_to_cross": 4.456, "seed": 3}
    shown = metrics_of(row)
    assert shown["collision_with"] == "-" and shown["time_to_cross"] == 4.46 and shown["min_ttc"] is None
