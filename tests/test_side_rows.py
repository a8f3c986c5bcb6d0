"""Side rows (recordings/format/side.py): the row the runner writes beside each .mcap is exactly the
row the analysis cache builds from that .mcap, on real episodes of several policies; a missing,
damaged, older or stale one is detected and rebuilt from the .mcap; runs without them still read."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import msgspec
import polars as pl
import pytest
from typer.testing import CliRunner

from analysis import cache
from cli.main import app
from intersect.config import EpisodeConfig, with_overrides
from recordings.format.run import RunDirectory
from recordings.format.side import SIDE_FORMAT, read_side_row, side_path
from recordings.runner.local import run_batch

runner = CliRunner()
# (name, config overrides, rrd): every policy, both turns, the kinds pomcpow plans over, an occluded
# corner; the planners' budgets small and the episodes at most 20 s long, to keep the module quick
RUNS = (
    ("ttc-right", {"scenario": "right", "policy": "ttc"}, True),
    ("random-left", {"scenario": "left", "policy": "random"}, False),
    ("pomcp-right", {"scenario": "right", "policy": "pomcp", "planner.queries": 100}, False),
    ("pomcpow-kinds-left", {"scenario": "left", "policy": "pomcpow", "pomcpow.queries": 300,
                            "world.kinds.blind": 0.5}, False),
    ("ttc-occluded-left", {"scenario": "left", "policy": "ttc", "world.occlusion": "urban"}, False),
)


def encoded(row: dict) -> bytes:
    """A row's bytes: equal exactly when every key, its place and its value are (NaN included)."""
    return msgspec.msgpack.encode(row)


class Runs:
    """The runs of RUNS, each recorded when first asked for (as `intersect run` records them: with side
    rows), so that a test reading one run does not wait for the planners of the others."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.made: dict[str, Path] = {}

    def __getitem__(self, name: str) -> Path:
        if name not in self.made:
            overrides, rrd = next((o, r) for n, o, r in RUNS if n == name)
            config = with_overrides(EpisodeConfig(), {"world.density": 0.3, "world.timeout": 20.0, **overrides})
            root = self.root / name
            run_batch(config, root, RunDirectory(root).create(config, run_seed=23, episodes=1, rrd=rrd), rrd=rrd,
                      rows=cache.SIDE_ROWS)
            self.made[name] = root
        return self.made[name]

    def all(self) -> list[Path]:
        return [self[name] for name, _, _ in RUNS]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    return Runs(tmp_path_factory.mktemp("side"))


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, copy_function=shutil.copy2)  # mtimes kept: the side rows stay current
    return dst


def test_side_row_is_the_cache_row_of_the_mcap(runs: Runs) -> None:
    kinds, occluded = False, False
    for root in runs.all():
        (mcap,) = cache.run_recordings(root)
        assert side_path(mcap).exists()
        written = read_side_row(mcap)
        assert written is not None
        assert encoded(written) == encoded(cache.keyed_row(mcap))
        kinds |= written["config.world.kinds.blind"] > 0
        occluded |= written.get("visible_eastbound") is not None
    assert kinds and occluded  # the fixture holds what it claims to


@pytest.fixture
def computed(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Every recording whose row is computed from the .mcap (not read from a side row), in order."""
    paths: list[Path] = []
    real = cache.compute_rows

    def counting(todo: list[Path], workers: int | None = None) -> list[dict]:
        paths.extend(todo)
        return real(todo, workers)

    monkeypatch.setattr(cache, "compute_rows", counting)
    return paths


def test_frame_from_side_rows_is_the_frame_from_the_recordings(runs: Runs, computed: list[Path]) -> None:
    dirs = runs.all()
    from_side = pl.concat([cache.run_episodes(d, use_cache=False, side_rows=True) for d in dirs],
                          how="diagonal_relaxed")
    assert computed == []
    from_mcap = pl.concat([cache.run_episodes(d, use_cache=False) for d in dirs], how="diagonal_relaxed")
    assert len(computed) == len(dirs)
    assert from_side.schema == from_mcap.schema and from_side.equals(from_mcap)


def test_side_row_names_the_recording_where_it_is_now(runs: Runs, tmp_path: Path) -> None:
    moved = copy_run(runs["ttc-right"], tmp_path / "moved")
    (mcap,) = cache.run_recordings(moved)
    row = cache.side_row(mcap, cache.file_key(mcap))
    assert row is not None and row["file"] == str(mcap)
    assert encoded(row) == encoded(cache.keyed_row(mcap))


def _older_format(side: Path) -> None:
    """The same row in the layout of another format version."""
    layout = msgspec.msgpack.decode(side.read_bytes())
    side.write_bytes(msgspec.msgpack.encode({**layout, "format": SIDE_FORMAT - 1}))


@pytest.mark.parametrize("spoil", ["missing", "truncated", "damaged", "older format", "mcap touched",
                                   "mcap replaced", "other code"])
def test_spoilt_side_row_is_rebuilt_from_the_mcap(runs: Runs, tmp_path: Path, computed: list[Path],
                                                  monkeypatch: pytest.MonkeyPatch, spoil: str) -> None:
    root = copy_run(runs["ttc-occluded-left"], tmp_path / "run")
    (mcap,) = cache.run_recordings(root)
    side = side_path(mcap)
    if spoil == "missing":
        side.unlink()
    elif spoil == "truncated":
        side.write_bytes(side.read_bytes()[:100])
    elif spoil == "damaged":
        data = bytearray(side.read_bytes())
        data[-3] ^= 0x01  # a bit of the row's last value
        side.write_bytes(bytes(data))
    elif spoil == "older format":
        _older_format(side)
    elif spoil == "mcap touched":
        st = mcap.stat()
        os.utime(mcap, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    elif spoil == "mcap replaced":
        shutil.copyfile(cache.run_recordings(runs["ttc-right"])[0], mcap)  # another episode, same name
    elif spoil == "other code":
        monkeypatch.setattr(cache, "CACHE_VERSION", cache.CACHE_VERSION + 1)
    assert cache.side_row(mcap, cache.file_key(mcap)) is None
    assert cache.run_episodes(root, use_cache=False, side_rows=True).height == 1
    assert computed == [mcap]
    rebuilt = read_side_row(mcap)
    assert rebuilt is not None and encoded(rebuilt) == encoded(cache.keyed_row(mcap))
    cache.run_episodes(root, use_cache=False, side_rows=True)
    assert computed == [mcap]  # the rebuilt row is the one read next time


def test_run_without_side_rows_reads_and_gets_them(runs: Runs, tmp_path: Path) -> None:
    root = copy_run(runs["random-left"], tmp_path / "old")
    (mcap,) = cache.run_recordings(root)
    side_path(mcap).unlink()
    expected = cache.run_episodes(runs["random-left"], use_cache=False)
    frame = cache.run_episodes(root)
    assert frame.drop("file").equals(expected.drop("file"))
    assert side_path(mcap).exists()


def test_cli_run_and_sweep_write_side_rows_with_and_without_rrd(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = runner.invoke(app, ["run", "--scenario", "right", "--policy", "ttc", "--episodes", "1", "--seed", "3",
                                 "--no-rrd", "--out", str(run), "--quiet"])
    assert result.exit_code == 0, result.output
    experiment = tmp_path / "small.toml"
    experiment.write_text('name = "small"\nseed = 5\nepisodes = 1\n\n[base]\nscenario = "left"\npolicy = "ttc"\n\n'
                          '[grid]\nttc.threshold = [3.5, 4.5]\n')
    result = runner.invoke(app, ["sweep", str(experiment), "--out", str(tmp_path / "sweep"), "--workers", "1",
                                 "--quiet"])
    assert result.exit_code == 0, result.output
    mcaps = [*cache.run_recordings(run), *sorted((tmp_path / "sweep").glob("*/episodes/*.mcap"))]
    assert len(mcaps) == 3
    for mcap in mcaps:
        written = read_side_row(mcap)
        assert written is not None and encoded(written) == encoded(cache.keyed_row(mcap))
