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
from recordings.rerun.viewer import vulkan_missing

needs_viewer = pytest.mark.skipif(vulkan_missing() is not None, reason=f"headless viewer: {vulkan_missing()}")


def invoke(args: list[str]) -> tuple[int, list[str], str]:
    result = CliRunner().invoke(app, args)
    return result.exit_code, [line for line in result.stderr.splitlines() if line.strip()], result.stdout


def one_error(lines: list[str]) -> str:
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in lines[0], lines
    return lines[0]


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


def test_the_ghost_of_a_no_rrd_episode_finds_its_mcap(ttc_run: Path, random_run: Path, own_cache: None) -> None:
    from recordings.rerun.rrd_reader import read_rrd
    from recordings.rerun.viewer import ghost_rrd_for

    a, b = random_run / "episodes" / "ep-00001.mcap", ttc_run / "episodes" / "ep-00001.mcap"
    ghost = read_rrd(ghost_rrd_for(a, b))
    assert ghost.entity("/world/ghost/ego").height > 0 and ghost.entity("/world/ego").height > 0


@needs_viewer
def test_view_a_b_where_a_is_a_no_rrd_episode(ttc_run: Path, random_run: Path, tmp_path: Path,
                                               own_cache: None) -> None:
    from PIL import Image

    out = tmp_path / "two.png"
    code, lines, stdout = invoke(["view", str(random_run / "episodes" / "ep-00001.mcap"),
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


# --- bounds ----------------------------------------------------------------------------------------

def test_a_sweep_grid_of_a_million_points_is_refused_even_dry(tmp_path: Path) -> None:
    axis = ", ".join(str(1.0 + i / 1000) for i in range(1000))
    experiment = tmp_path / "big.toml"
    experiment.write_text(f'name = "big"\nseed = 1\nepisodes = 1\n[base]\npolicy = "ttc"\n[grid]\n'
                          f'"ttc.threshold" = [{axis}]\n"world.density" = [{axis.replace("1.", "0.")}]\n')
    for extra in (["--dry-run"], []):
        code, lines, stdout = invoke(["sweep", str(experiment), "--out", str(tmp_path / "out"), *extra])
        assert code == 2 and "1,000,000 points (1000 x 1000)" in one_error(lines) and "at most 10,000" in lines[0]
        assert not stdout and not (tmp_path / "out").exists()


def test_sweep_failure_lines_each_start_with_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    name = plugin(tmp_path, monkeypatch, "plugin_fails_later", decide="raise ValueError('first line\\nsecond line')")
    experiment = tmp_path / "fails.toml"
    experiment.write_text(f'name = "fails"\nseed = 1\nepisodes = 2\n[base]\npolicy = "{name}"\n'
                          '"world.warmup" = 2.0\n"world.timeout" = 3.0\n')
    code, lines, _ = invoke(["sweep", str(experiment), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"])
    failures = [line for line in lines if "raised" in line or "ep-0000" in line]
    assert code == 1 and len(failures) == 3, lines  # each episode, then the summary
    assert all(line.startswith("error: ") for line in failures), failures
    assert "second line" in failures[0] and "2 episodes raised" in failures[-1]


@pytest.mark.parametrize("count", [65, 100_000])
def test_the_actions_list_is_bounded(tmp_path: Path, count: int) -> None:
    config = tmp_path / "actions.toml"
    config.write_text(f"actions = [{', '.join(str(-2.0 + i / count) for i in range(count))}]\n")
    code, lines, _ = invoke(["run", "--config", str(config), "--out", str(tmp_path / "run"), "--episodes", "1"])
    line = one_error(lines)
    assert code == 2 and line == f"error: actions has {count:,} values: give at most 64"
    assert not (tmp_path / "run").exists()


DEEP = {
    "dotted key": "a" + ".a" * 100_000 + " = 1\n",
    "arrays": "x = " + "[" * 100_000 + "]" * 100_000 + "\n",
    "inline tables": "x = " + "{a = " * 5_000 + "1" + "}" * 5_000 + "\n",
    "tables": "[" + ".".join(["t"] * 40) + "]\nx = 1\n",
}


@pytest.mark.parametrize("shape", sorted(DEEP))
@pytest.mark.parametrize("where", ["config", "experiment", "set"])
def test_deeply_nested_input_is_refused_in_one_line(tmp_path: Path, shape: str, where: str) -> None:
    path = tmp_path / "deep.toml"
    if where == "config":
        path.write_text(DEEP[shape])
        args = ["run", "--config", str(path), "--out", str(tmp_path / "out")]
    elif where == "experiment":
        path.write_text('name = "deep"\nseed = 1\nepisodes = 1\n' + DEEP[shape])
        args = ["sweep", str(path), "--out", str(tmp_path / "out"), "--dry-run"]
    else:
        if shape not in ("arrays", "inline tables"):
            pytest.skip("a --set value holds no keys")
        args = ["run", "--set", "actions=" + DEEP[shape].removeprefix("x = ").strip(), "--out", str(tmp_path / "out")]
    code, lines, _ = invoke(args)
    line = one_error(lines)
    assert code == 2 and "nests too deeply" in line and "at most 32 levels" in line and len(line) < 300, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_manifest_and_sweep_plan_respect_the_umask(tmp_path: Path, umask: int) -> None:
    experiment = tmp_path / "small.toml"
    experiment.write_text('name = "small"\nseed = 1\nepisodes = 1\n[base]\npolicy = "random"\n'
                          '"world.warmup" = 2.0\n"world.timeout" = 2.0\n')
    previous = os.umask(umask)
    try:
        code, lines, _ = invoke(["run", "--policy", "random", "--episodes", "1", "--out", str(tmp_path / "run"),
                                 "--set", "world.warmup=2", "--set", "world.timeout=2", "--quiet", "--no-rrd"])
        assert code == 0, lines
        code, lines, _ = invoke(["sweep", str(experiment), "--out", str(tmp_path / "sweep"), "--workers", "1",
                                 "--quiet"])
        assert code == 0, lines
    finally:
        os.umask(previous)
    expected = 0o666 & ~umask
    recording = (tmp_path / "run" / "episodes" / "ep-00000.mcap").stat().st_mode & 0o777
    for path in (tmp_path / "run" / "manifest.json", tmp_path / "sweep" / ".sweep.json",
                 tmp_path / "sweep" / "base" / "manifest.json"):
        assert path.stat().st_mode & 0o777 == expected == recording, oct(path.stat().st_mode)
