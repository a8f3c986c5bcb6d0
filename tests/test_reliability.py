"""Inputs that must not hang, crash or half-work, against the real CLI: damaged .rrd files in
`browse` and `view`, viewer options out of range, outputs that cannot be written."""

from __future__ import annotations

import io
import json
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


# --- plugin policies -------------------------------------------------------------------------------

POLICY = '''
import time
from intersect.policies.base import Decision
{prelude}
class Policy:
    period = 0.1
    def __init__(self, config):
        {init}
    def reset(self, path, rng):
        pass
    def decide(self, belief, observation):
        {decide}
        return Decision(0.5, {info})
'''


def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, module: str, prelude: str = "", init: str = "pass",
           decide: str = "pass", info: str = "{}") -> str:
    (tmp_path / f"{module}.py").write_text(POLICY.format(prelude=prelude, init=init, decide=decide, info=info))
    monkeypatch.syspath_prepend(str(tmp_path))
    return f"{module}:Policy"


PLUGIN_QUICK = ["--episodes", "1", "--set", "world.warmup=2", "--set", "world.timeout=3", "--quiet", "--no-rrd"]
IMPORT_FAULTS = {
    "exit": ("import sys\nsys.exit(3)", "importing plugin_exit called sys.exit(3)"),
    "interrupt": ("raise KeyboardInterrupt", "importing plugin_interrupt raised KeyboardInterrupt"),
    "base": ("class Boom(BaseException):\n    pass\nraise Boom('no')", "importing plugin_base raised Boom: no"),
}


@pytest.mark.parametrize("fault", sorted(IMPORT_FAULTS))
def test_a_plugin_that_exits_or_raises_a_base_exception_on_import_is_one_line(
        fault: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    prelude, expected = IMPORT_FAULTS[fault]
    name = plugin(tmp_path, monkeypatch, f"plugin_{fault}", prelude=prelude)
    out = tmp_path / "run"
    code, lines, _ = invoke(["run", "--policy", name, "--out", str(out), *PLUGIN_QUICK])
    line = one_error(lines)
    assert code == 2 and line.startswith(f"error: policy '{name}'") and expected in line, line
    assert not out.exists()


@pytest.mark.parametrize("where", ["init", "decide"])
def test_a_plugin_that_exits_while_running_is_one_line_and_leaves_no_run(where: str, tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    name = plugin(tmp_path, monkeypatch, f"plugin_exit_in_{where}", prelude="import sys", **{where: "sys.exit(4)"})
    out = tmp_path / "run"
    code, lines, _ = invoke(["run", "--policy", name, "--out", str(out), *PLUGIN_QUICK])
    line = one_error(lines)
    assert code == 2 and line.startswith(f"error: policy '{name}'") and "called sys.exit(4)" in line, line
    assert not (out / "manifest.json").exists()  # the corrected command is not refused


def test_non_json_info_is_refused_naming_the_policy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    name = plugin(tmp_path, monkeypatch, "plugin_info", info="{'when': time}")
    out = tmp_path / "run"
    code, lines, _ = invoke(["run", "--policy", name, "--out", str(out), *PLUGIN_QUICK])
    line = one_error(lines)
    assert code == 2 and line.startswith(f"error: policy '{name}': decide() returned info that a recording cannot "
                                         "hold"), line
    assert "unexpected" not in line and not (out / "manifest.json").exists()


def test_a_plugin_that_prints_does_not_corrupt_json_on_stdout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    name = plugin(tmp_path, monkeypatch, "plugin_prints", prelude="print('importing')", init="print('built')",
                  decide="print('deciding')", info="{'count': 1}")
    out = tmp_path / "run"
    code, lines, _ = invoke(["run", "--policy", name, "--out", str(out), *PLUGIN_QUICK])
    assert code == 0, lines
    result = CliRunner().invoke(app, ["reproduce", str(out / "episodes" / "ep-00000.mcap"), "--format", "json"])
    assert result.exit_code == 0, result.stderr
    records = [json.loads(line) for line in result.stdout.splitlines()]  # nothing but JSON
    assert len(records) == 1 and records[0]["identical"] is True
    assert "deciding" in result.stderr and "deciding" not in result.stdout


def test_a_decide_timeout_ends_a_hung_decide_naming_the_policy(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    name = plugin(tmp_path, monkeypatch, "plugin_hangs", decide="time.sleep(600)")
    out = tmp_path / "run"
    code, lines, _ = invoke(["run", "--policy", name, "--out", str(out), "--set", "policy_config.decide_timeout=0.2",
                             *PLUGIN_QUICK])
    line = one_error(lines)
    assert code == 2 and line == (f"error: policy '{name}': decide() took longer than policy_config.decide_timeout "
                                  "= 0.2 s"), line
    for bad, why in (("0", "decide_timeout"), ("-1", "decide_timeout"), ("1e9", "decide_timeout")):
        code, lines, _ = invoke(["run", "--policy", name, "--out", str(out), "--set",
                                 f"policy_config.decide_timeout={bad}", *PLUGIN_QUICK])
        assert code == 2 and why in one_error(lines)


def test_a_decide_timeout_is_recorded_and_off_by_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from recordings.format.history import read_history

    name = plugin(tmp_path, monkeypatch, "plugin_quick")
    for timeout, run in ((None, tmp_path / "plain"), (30.0, tmp_path / "timed")):
        extra = [] if timeout is None else ["--set", f"policy_config.decide_timeout={timeout}"]
        code, lines, _ = invoke(["run", "--policy", name, "--out", str(run), *extra, *PLUGIN_QUICK])
        assert code == 0, lines
        recorded = read_history(run / "episodes" / "ep-00000.mcap").config.policy_config
        assert recorded.get("decide_timeout") == timeout


def test_an_entry_point_shadowing_a_built_in_is_named_as_ignored(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    site = tmp_path / "site"
    (site / "shadow_pkg").mkdir(parents=True)
    (site / "shadow_pkg" / "__init__.py").write_text(POLICY.format(prelude="", init="pass", decide="pass", info="{}"))
    info = site / "shadow_pkg-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: shadow_pkg\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[intersect.policies]\nttc = shadow_pkg:Policy\n")
    monkeypatch.syspath_prepend(str(site))
    code, lines, stdout = invoke(["policies"])
    assert code == 0 and lines == ["warning: the installed policy 'ttc' (shadow_pkg:Policy) is ignored: ttc is a "
                                   "built-in policy's name (run it as --policy shadow_pkg:Policy)"]
    assert "shadow_pkg" not in stdout and "ttc          built in" in stdout
