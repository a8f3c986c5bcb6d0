"""Inputs that must not hang, crash or half-work, against the real CLI: damaged .rrd files in
`browse` and `view`, viewer options out of range, outputs that cannot be written."""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from intersect.config import EpisodeConfig
from recordings.format.run import RunDirectory
from recordings.rerun.viewer import vulkan_missing

needs_viewer = pytest.mark.skipif(vulkan_missing() is not None, reason=f"headless viewer: {vulkan_missing()}")


def invoke(args: list[str]) -> tuple[int, list[str], str]:
    result = CliRunner().invoke(app, args)
    return result.exit_code, [line for line in result.stderr.splitlines() if line.strip()], result.stdout


def one_error(lines: list[str]) -> str:
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in lines[0], lines
    return lines[0]


@pytest.fixture(scope="module")
def no_rrd_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared TTC run's traffic (seed 7, 2 episodes) under the random policy, recorded without .rrd."""
    from recordings.runner.local import run_batch

    root = tmp_path_factory.mktemp("no-rrd")
    config = EpisodeConfig(scenario="right", policy="random").validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=7, episodes=2, rrd=False), rrd=False)
    return root


@pytest.fixture
def own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


def damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "empty":
        path.write_bytes(b"")
    elif how == "random":
        path.write_bytes(np.random.default_rng(3).bytes(len(data)))
    elif how == "truncated":
        path.write_bytes(data[: len(data) // 2])


@pytest.fixture
def damaged_run(ttc_run: Path, tmp_path: Path) -> Path:
    """The shared TTC run with two of its three .rrd files damaged (one empty, one cut in half)."""
    run = tmp_path / "damaged"
    shutil.copytree(ttc_run, run, ignore=shutil.ignore_patterns(".cache", ".intersect.lock"))
    damage(run / "episodes" / "ep-00000.rrd", "empty")
    damage(run / "episodes" / "ep-00002.rrd", "truncated")
    return run


def test_browse_names_each_damaged_rrd_on_one_line_and_skips_it(damaged_run: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(name, raising=False)  # no window: the run ends where the viewer would open
    code, lines, stdout = invoke(["browse", str(damaged_run)])
    warnings = [line for line in lines if line.startswith("warning: ")]
    assert sorted(w.split(":")[1].strip().rsplit("/", 1)[1] for w in warnings) == ["ep-00000.rrd", "ep-00002.rrd"]
    assert all("skipped" in w for w in warnings)
    assert "1 episodes at" in stdout  # the whole one alone is served
    assert code == 2 and one_error([line for line in lines if line not in warnings])


def test_browse_of_only_damaged_rrd_files_is_refused(damaged_run: Path) -> None:
    damage(damaged_run / "episodes" / "ep-00001.rrd", "random")
    code, lines, _ = invoke(["browse", str(damaged_run)])
    warnings = [line for line in lines if line.startswith("warning: ")]
    assert len(warnings) == 3
    assert code == 2 and "every matching episode's .rrd is damaged (3)" in one_error(lines[3:])


@pytest.mark.parametrize("how", ["empty", "random", "truncated"])
def test_view_refuses_a_damaged_rrd_naming_it_before_any_viewer_starts(ttc_run: Path, tmp_path: Path,
                                                                       how: str) -> None:
    rrd = tmp_path / "ep.rrd"
    shutil.copy(ttc_run / "episodes" / "ep-00000.rrd", rrd)
    damage(rrd, how)
    code, lines, _ = invoke(["view", str(rrd), "--screenshot", str(tmp_path / "shot.png")])
    line = one_error(lines)
    assert code == 2 and str(rrd) in line and "damaged Rerun recording" in line
    assert not (tmp_path / "shot.png").exists()


@pytest.mark.parametrize("at", ["1e308", "3601", "-1", "nan", "inf"])
def test_view_at_out_of_range_is_refused_with_the_range(ttc_run: Path, tmp_path: Path, at: str) -> None:
    code, lines, _ = invoke(["view", str(ttc_run / "episodes" / "ep-00000.mcap"), f"--at={at}", "--screenshot",
                             str(tmp_path / "shot.png")])
    assert code == 2 and "from 0 to 3600" in one_error(lines)


@pytest.mark.parametrize("command", ["view", "browse"])
def test_a_screenshot_under_a_regular_file_is_refused_before_rendering(ttc_run: Path, tmp_path: Path,
                                                                       command: str) -> None:
    (tmp_path / "file").write_text("x")
    target = ttc_run / "episodes" / "ep-00000.rrd" if command == "view" else ttc_run
    for out, why in ((tmp_path / "file" / "shot.png", "is a file, not a directory"),
                     (tmp_path / "file" / "sub" / "shot.png", "is a file, not a directory"),
                     (tmp_path, "is a directory")):
        code, lines, _ = invoke([command, str(target), "--screenshot", str(out)])
        assert code == 2 and why in one_error(lines) and "--screenshot" in lines[0]
    assert sorted(os.listdir(tmp_path)) == ["file"]


def test_the_ghost_of_a_no_rrd_episode_finds_its_mcap(ttc_run: Path, no_rrd_run: Path, own_cache: None) -> None:
    from recordings.rerun.rrd_reader import read_rrd
    from recordings.rerun.viewer import ghost_rrd_for

    a, b = no_rrd_run / "episodes" / "ep-00001.mcap", ttc_run / "episodes" / "ep-00001.mcap"
    ghost = read_rrd(ghost_rrd_for(a, b))
    assert ghost.entity("/world/ghost/ego").height > 0 and ghost.entity("/world/ego").height > 0


@needs_viewer
def test_view_a_b_where_a_is_a_no_rrd_episode(ttc_run: Path, no_rrd_run: Path, tmp_path: Path,
                                               own_cache: None) -> None:
    from PIL import Image

    out = tmp_path / "two.png"
    code, lines, stdout = invoke(["view", str(no_rrd_run / "episodes" / "ep-00001.mcap"),
                                  str(ttc_run / "episodes" / "ep-00001.mcap"), "--at", "3", "--screenshot", str(out)])
    assert code == 0, lines
    assert "0 with reports" in stdout
    assert Image.open(io.BytesIO(out.read_bytes())).size == (1600, 900)
