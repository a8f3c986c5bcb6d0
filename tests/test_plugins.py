"""Policies from outside the toolkit: `package.module:Name`, an installed entry point, their
policy_config, and the one-line refusals of broken plugins (real CLI, real SUMO, real recordings)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from cli.main import app
from intersect.config import BUILT_IN, ConfigError, EpisodeConfig, with_overrides
from intersect.policies import make_policy
from intersect.policies.registry import PolicyError, settle
from recordings.format.schema import META_HEADER

ROOT = Path(__file__).resolve().parent.parent
CREEP = "examples.creep_policy:CreepPolicy"
QUICK = ["--set", "world.warmup=2", "--set", "world.timeout=6", "--quiet"]
runner = CliRunner()


def invoke(args: list[str]) -> tuple[int, list[str], str]:
    result = runner.invoke(app, args)
    return result.exit_code, [line for line in result.stderr.splitlines() if line.strip()], result.stdout


def header_config(mcap: Path) -> dict:
    with open(mcap, "rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return json.loads(metadata[META_HEADER]["config"])


def install_package(site: Path, name: str, module: str, source: str, entry_points: str) -> None:
    """A package as pip would leave it in site-packages: its module and a dist-info with entry points."""
    (site / module).mkdir(parents=True)
    (site / module / "__init__.py").write_text(source)
    info = site / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[intersect.policies]\n{entry_points}\n")


@pytest.fixture(scope="module")
def creep_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("creep") / "run"
    code, errors, _ = invoke(["run", "--policy", CREEP, "--episodes", "2", "--seed", "3", "--out", str(out),
                              "--set", "policy_config.gap=3.5", *QUICK])
    assert code == 0, errors
    return out


def test_the_example_policy_runs_and_its_config_is_recorded(creep_run: Path) -> None:
    config = header_config(creep_run / "episodes" / "ep-00000.mcap")
    assert config["policy"] == CREEP
    assert config["policy_config"] == {"period": 0.1, "sight_line": 2.0, "creep_speed": 1.5, "gap": 3.5,
                                       "consecutive": 2}
    assert json.loads((creep_run / "manifest.json").read_text())["config"] == config


def test_metrics_failures_and_reproduce_read_the_example_policy(creep_run: Path) -> None:
    code, errors, out = invoke(["metrics", str(creep_run), "--format", "json", "--by", "policy,policy_config.gap"])
    assert code == 0, errors
    (row,) = [json.loads(line) for line in out.splitlines()]
    assert row["policy"] == CREEP and row["policy_config.gap"] == 3.5 and row["episodes"] == 2
    code, errors, out = invoke(["failures", str(creep_run), "--format", "json"])
    assert code == 0, errors
    code, errors, out = invoke(["reproduce", str(creep_run / "episodes" / "ep-00001.mcap")])
    assert code == 0 and "identical" in out, (errors, out)


def test_replan_says_it_cannot_replan_an_external_policy(creep_run: Path) -> None:
    code, errors, _ = invoke(["replan", str(creep_run / "episodes" / "ep-00000.mcap"), "--at", "1.0"])
    assert code == 2 and len(errors) == 1
    assert CREEP in errors[0] and "cannot be re-planned" in errors[0] and "reproduce" in errors[0]


def test_the_view_screenshot_of_the_example_policy(creep_run: Path, tmp_path: Path) -> None:
    from recordings.rerun.viewer import vulkan_missing

    if vulkan_missing() is not None:
        pytest.skip(f"headless viewer: {vulkan_missing()}")
    shot = tmp_path / "creep.png"
    code, errors, _ = invoke(["view", str(creep_run / "episodes" / "ep-00000.rrd"), "--screenshot", str(shot),
                              "--at", "1.0"])
    assert code == 0, errors
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000


@pytest.mark.parametrize(("override", "expected"), [
    ({"policy_config.gap": 0.0}, "policy_config.gap=0.0 is outside the allowed range (0, 60] s"),
    ({"policy_config.speed": 1.0}, "unknown config key 'policy_config.speed'"),
    ({"policy_config.consecutive": 1.5}, "policy_config.consecutive must be an integer"),
    ({"policy_config.period": 0.12}, "policy_config.period=0.12 must be a positive multiple of world.step_length"),
])
def test_policy_config_is_checked_against_the_policy(override: dict, expected: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(expected)):
        settle(with_overrides(EpisodeConfig(), {"policy": CREEP, **override}))


@pytest.mark.parametrize("name", list(BUILT_IN))
def test_the_policy_table_gives_each_built_in_policy_its_class_section_and_period(name: str) -> None:
    entry = BUILT_IN[name]
    section, key = entry.period.split(".")
    config = with_overrides(EpisodeConfig(), {"policy": name, entry.period: 0.5})
    policy = make_policy(config)
    assert f"{type(policy).__module__}:{type(policy).__name__}" == entry.target
    assert policy.period == config.decision_period() == getattr(getattr(config, section), key) == 0.5
    assert entry.section is None or hasattr(getattr(config, entry.section), "__dataclass_fields__")


def test_a_builtin_policy_takes_no_policy_config() -> None:
    with pytest.raises(ConfigError, match="policy ttc takes no policy_config"):
        with_overrides(EpisodeConfig(), {"policy_config.gap": 3.0})


BROKEN = {
    "import": ("import not_a_dependency_anywhere\n", "broken_import",
               "importing broken_import failed: No module named 'not_a_dependency_anywhere'"),
    "method": ("class Policy:\n    period = 0.1\n    def reset(self, path, rng): pass\n", "broken_method",
               "Policy has no decide() method"),
    "return": ("class Policy:\n    period = 0.1\n    def __init__(self, config): pass\n"
               "    def reset(self, path, rng): pass\n    def decide(self, belief, observation): return {'accel': 1}\n",
               "broken_return", "decide() returned dict, not intersect.policies.Decision"),
}


@pytest.mark.parametrize("fault", sorted(BROKEN))
def test_a_broken_plugin_gets_one_line_naming_it(fault: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source, module, expected = BROKEN[fault]
    (tmp_path / f"{module}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    code, errors, _ = invoke(["run", "--policy", f"{module}:Policy", "--episodes", "1", "--out", str(out),
                              "--no-rrd", *QUICK])
    assert code == 2 and len(errors) == 1, errors
    assert errors[0].startswith(f"error: policy '{module}:Policy'") and expected in errors[0], errors[0]
    if fault != "return":  # refused before the run directory exists
        assert not out.exists()
    else:  # found at its first decision: no episode is left behind
        assert not list((out / "episodes").glob("*.mcap*"))


def test_an_installed_entry_point_policy_is_found_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    site = tmp_path / "site"
    source = (ROOT / "examples" / "creep_policy.py").read_text()
    install_package(site, "intersect_creep", "intersect_creep", source, "creep-test = intersect_creep:CreepPolicy")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.chdir(tmp_path)  # not the project root: found through the installed package alone
    code, _, listing = invoke(["policies"])
    assert code == 0 and "creep-test   installed (intersect_creep:CreepPolicy)" in listing
    out = tmp_path / "run"
    code, errors, _ = invoke(["run", "--policy", "creep-test", "--episodes", "1", "--out", str(out), "--no-rrd",
                              *QUICK])
    assert code == 0, errors
    assert header_config(out / "episodes" / "ep-00000.mcap")["policy"] == "creep-test"
    # where the package is not installed (a fresh process without it), a re-run says why it cannot
    elsewhere = subprocess.run([sys.executable, "-m", "cli.main", "reproduce", str(out / "episodes" / "ep-00000.mcap")],
                               cwd=tmp_path, capture_output=True, text=True, check=False,
                               env={**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "ignore"})
    errors = elsewhere.stderr.strip().splitlines()
    assert elsewhere.returncode == 2 and len(errors) == 1, elsewhere.stderr
    assert "cannot be re-run here" in errors[0] and "unknown policy 'creep-test'" in errors[0]


def test_an_unknown_name_lists_the_ways_in() -> None:
    with pytest.raises(PolicyError, match=r"unknown policy 'nosuch': use one of ttc, .*package\.module:Name"):
        settle(with_overrides(EpisodeConfig(), {"policy": "nosuch"}))


def test_the_agent_policy_is_refused_by_run(tmp_path: Path) -> None:
    code, errors, _ = invoke(["run", "--policy", "agent", "--out", str(tmp_path / "run"), *QUICK])
    assert code == 2 and len(errors) == 1 and "intersect.env.IntersectionEnv" in errors[0]
    assert not (tmp_path / "run").exists()


def test_an_experiment_file_sweeps_an_external_policy(tmp_path: Path) -> None:
    experiment = tmp_path / "creep.toml"
    experiment.write_text(f'name = "creep"\nseed = 4\nepisodes = 1\nrrd = false\n\n[base]\npolicy = "{CREEP}"\n'
                          'world.warmup = 2.0\nworld.timeout = 6.0\n\n[grid]\npolicy_config.gap = [3.0, 5.0]\n')
    code, errors, _ = invoke(["sweep", str(experiment), "--out", str(tmp_path / "sweep")])
    assert code == 0, errors
    gaps = sorted(header_config(p)["policy_config"]["gap"] for p in (tmp_path / "sweep").glob("*/episodes/*.mcap"))
    assert gaps == [3.0, 5.0]
