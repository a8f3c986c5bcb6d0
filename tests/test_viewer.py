"""A real recording in the real Rerun viewer, headless (software Vulkan): every view healthy, the
image not blank."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from intersect.config import EpisodeConfig
from intersect.episode import run_episode
from recordings.format.mcap_writer import McapRecorder
from recordings.rerun.recorder import RerunRecorder
from recordings.rerun.viewer import screenshot, vulkan_missing

pytestmark = pytest.mark.skipif(vulkan_missing() is not None, reason=f"headless viewer: {vulkan_missing()}")


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("view")
    run_episode(EpisodeConfig(scenario="right", policy="ttc").validate(), 3,
                [RerunRecorder(root / "ep.rrd"), McapRecorder(root / "ep.mcap")], episode_id="ep-view")
    return root / "ep.mcap"


def test_headless_screenshot_every_view_healthy_and_image_not_blank(episode: Path) -> None:
    from PIL import Image

    shot = screenshot(episode, at=4.0, size="1280x720")
    assert len(shot.view_reports) >= 6
    assert all(not reports for reports in shot.view_reports.values()), shot.view_reports
    image = np.asarray(Image.open(io.BytesIO(shot.png)).convert("RGB"), float)
    assert image.shape[:2] == (720, 1280)
    assert image.std() > 10 and len(np.unique(image.reshape(-1, 3)[::97], axis=0)) > 50


def test_view_command_writes_the_png(episode: Path, tmp_path: Path) -> None:
    out = tmp_path / "shot.png"
    result = CliRunner().invoke(app, ["view", str(episode), "--screenshot", str(out), "--at", "2.5"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_view_of_an_episode_without_rrd_is_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["view", str(tmp_path / "nothing.mcap"), "--screenshot", str(tmp_path / "x.png")])
    assert result.exit_code == 2 and "no recording of this episode" in result.stderr


def test_an_episode_recorded_without_rrd_is_viewed_through_its_rebuilt_rrd(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from PIL import Image

    monkeypatch.setenv("INTERSECT_CACHE", str(tmp_path / "cache"))
    mcap = tmp_path / "ep.mcap"
    run_episode(EpisodeConfig(scenario="left", policy="pomcp").validate(), 4, [McapRecorder(mcap)], episode_id="ep-m")
    shot = screenshot(mcap, at=3.0, size="1280x720")
    assert all(not reports for reports in shot.view_reports.values()), shot.view_reports
    image = np.asarray(Image.open(io.BytesIO(shot.png)).convert("RGB"), float)
    assert image.std() > 10
    assert not (tmp_path / "ep.rrd").exists() and list((tmp_path / "cache" / "rrd").glob("ep-*.rrd"))
