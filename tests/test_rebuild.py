"""An episode's .rrd rebuilt from its .mcap alone holds what the loop's own .rrd holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from intersect.config import EpisodeConfig, with_overrides
from intersect.episode import run_episode
from recordings.format.mcap_reader import RecordingError
from recordings.format.mcap_writer import McapRecorder
from recordings.rerun.rebuild import rebuild_rrd, rebuilt_rrd
from recordings.rerun.recorder import RerunRecorder
from recordings.rerun.rrd_reader import read_rrd, verify_rrd
from recordings.rerun.viewer import rrd_for

CASES = {
    "pomcp": ({"scenario": "right", "policy": "pomcp", "planner.queries": 150, "world.timeout": 12.0}, 2),
    "ttc": ({"scenario": "left", "policy": "ttc", "world.timeout": 15.0}, 5),
}


@pytest.fixture(scope="module", params=list(CASES))
def pair(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    overrides, seed = CASES[request.param]
    root = tmp_path_factory.mktemp(f"rebuild-{request.param}")
    run_episode(with_overrides(EpisodeConfig(), overrides), seed,
                [RerunRecorder(root / "ep.rrd"), McapRecorder(root / "ep.mcap")], episode_id="ep-rebuild")
    return root / "ep.mcap", root / "ep.rrd", rebuild_rrd(root / "ep.mcap", root / "rebuilt.rrd")


def _numbers(value: object) -> np.ndarray:
    """Every number in a nested cell, flattened (strips, points, scalars)."""
    if value is None:
        return np.empty(0)
    if isinstance(value, pl.Series):
        return np.concatenate([_numbers(v) for v in value.to_list()]) if len(value) else np.empty(0)
    if isinstance(value, (list, tuple)):
        return np.concatenate([_numbers(v) for v in value]) if value else np.empty(0)
    return np.array([value], float)


def test_rebuilt_rrd_verifies_and_matches_the_loops_own(pair: tuple[Path, Path, Path]) -> None:
    _, original, rebuilt = pair
    verify_rrd(rebuilt)
    a, b = read_rrd(original), read_rrd(rebuilt)
    for contents in ("/world/**", "/plots/**", "/log"):
        left, right = a.entity(contents), b.entity(contents)
        assert sorted(left.columns) == sorted(right.columns), contents
        assert left["step"].to_list() == right["step"].to_list(), contents
        compared = 0
        for column in left.columns:
            if column in ("step", "sim_time"):
                continue
            if left[column].dtype in (pl.String, pl.List(pl.String)):  # labels, log texts and levels
                assert left[column].to_list() == right[column].to_list(), column
            else:
                # 0.1 mm; a velocity arrow (1 s of travel) also carries the heading's rounding, 1e-4 rad x speed
                atol = 1e-3 if column.startswith("/world/velocity") else 2e-4
                for x, y in zip(left[column].to_list(), right[column].to_list(), strict=True):
                    np.testing.assert_allclose(_numbers(y), _numbers(x), atol=atol, err_msg=column)
            compared += 1
        assert compared >= {"/world/**": 15, "/plots/**": 5, "/log": 2}[contents], (contents, left.columns)
    pa, pb = a.properties(), b.properties()
    assert pa["config"] == pb["config"] and pa["seeds"] == pb["seeds"] and pa["versions"] == pb["versions"]
    assert pa["ego_path"] == pb["ego_path"]
    assert {k: v for k, v in pa["episode"].items() if k != "ended_at"} == \
        {k: v for k, v in pb["episode"].items() if k != "ended_at"}
    assert pb["episode"]["ended_at"] == pytest.approx(pa["episode"]["ended_at"], abs=5.0)


def test_the_viewer_rebuilds_a_missing_rrd_once(pair: tuple[Path, Path, Path], tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    mcap, _, _ = pair
    monkeypatch.setenv("INTERSECT_CACHE", str(tmp_path / "cache"))
    alone = tmp_path / "run" / "ep-00000.mcap"
    alone.parent.mkdir()
    alone.write_bytes(mcap.read_bytes())
    first = rrd_for(alone)
    assert first.is_file() and first.parent == tmp_path / "cache" / "rrd"
    stamp = first.stat().st_mtime_ns
    assert rrd_for(alone) == first and first.stat().st_mtime_ns == stamp  # cached, not rebuilt
    assert rebuilt_rrd(alone) == first
    assert not (tmp_path / "run" / "ep-00000.rrd").exists()  # the run directory is left as it was


def test_an_unfinished_mcap_is_refused_naming_it(pair: tuple[Path, Path, Path], tmp_path: Path) -> None:
    mcap, _, _ = pair
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(RecordingError, match="cut.mcap"):
        rebuild_rrd(cut, tmp_path / "cut.rrd")
    assert not (tmp_path / "cut.rrd").exists() and not list(tmp_path.glob("cut.rrd*.part"))
