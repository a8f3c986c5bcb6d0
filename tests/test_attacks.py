"""Inputs and states of the disk found by an attack on the CLI, each refused at its cause: one
`error:` line naming what is wrong, the right exit code, and nothing written where it must not be."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from intersect.config import EpisodeConfig, with_overrides
from intersect.env import IntersectionEnv
from intersect.policies import Decision
from intersect.policies.registry import checked_decision
from recordings.format.history import read_history
from recordings.rerun.rrd_reader import read_rrd

runner = CliRunner()
QUICK_RRD = ["--set", "world.warmup=2", "--set", "world.timeout=4", "--quiet"]
QUICK = [*QUICK_RRD, "--no-rrd"]
USER = 2


def snapshot(root: Path) -> dict[str, str]:
    """Every path under root with its content's hash (directories: "dir")."""
    return {str(p.relative_to(root)): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))}


def invoke(args: list[str]) -> tuple[int, list[str]]:
    result = runner.invoke(app, args)
    return result.exit_code, [line for line in result.stderr.splitlines() if line.strip()]


@pytest.mark.parametrize("target", ["a file", "nothing"])
def test_a_lock_file_planted_as_a_symbolic_link_is_refused_and_its_target_untouched(tmp_path: Path,
                                                                                     target: str) -> None:
    """The writer's lock never follows a link: the file it points to is neither truncated nor made."""
    out, victim = tmp_path / "run", tmp_path / "victim"
    out.mkdir()
    if target == "a file":
        victim.write_text("precious")
    (out / ".intersect.lock").symlink_to(victim)
    code, lines = invoke(["run", "--policy", "ttc", "--episodes", "1", "--out", str(out), *QUICK])
    assert code == USER
    assert len(lines) == 1 and lines[0].startswith("error: ") and ".intersect.lock is a symbolic link" in lines[0]
    assert (victim.read_text() == "precious") if target == "a file" else not victim.exists()
    assert sorted(p.name for p in out.iterdir()) == [".intersect.lock"]


@pytest.mark.parametrize("resume", [False, True])
def test_a_run_without_its_manifest_is_not_taken_over_by_a_new_run(ttc_run: Path, tmp_path: Path,
                                                                   resume: bool) -> None:
    """Episode files whose manifest is gone belong to a run nobody can name: a new run (or its
    --resume) there would count them as its own by their file names alone."""
    out = tmp_path / "run"
    shutil.copytree(ttc_run, out, ignore=shutil.ignore_patterns(".intersect.lock"))
    (out / "manifest.json").unlink()
    before = snapshot(out)
    code, lines = invoke(["run", "--policy", "ttc", "--seed", "99", "--episodes", "3", "--out", str(out), *QUICK,
                          *(["--resume"] if resume else [])])
    assert code == USER
    assert len(lines) == 1 and lines[0].startswith("error: ") and "has no manifest.json" in lines[0]
    assert "ep-00000.mcap" in lines[0]
    assert snapshot(out) == before


def test_a_full_disk_leaves_no_damaged_file_under_a_final_name_and_the_line_names_the_file(
        small_disk: Callable[[str], Path]) -> None:
    """Rerun's file sink only logs a failed write: a cut .rrd must not be renamed into place."""
    out = small_disk("size=256k") / "run"  # the manifest and a few files fit, not five episodes with .rrd
    result = subprocess.run([sys.executable, "-m", "cli.main", "run", "--policy", "ttc", "--episodes", "5", "--out",
                             str(out), *QUICK_RRD], capture_output=True, text=True, timeout=600,
                            env={**os.environ, "PYTHONWARNINGS": "ignore"})
    lines = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert result.returncode == 1 and len(lines) == 1
    assert "No space left on device" in lines[0] and "/episodes/ep-0000" in lines[0]
    assert not list(out.rglob("*.part"))
    for rrd in out.rglob("*.rrd"):
        read_rrd(rrd)  # whole, or it would not be under its final name
    for mcap in out.rglob("*.mcap"):
        read_history(mcap)


def test_a_policy_that_fails_in_its_first_episode_leaves_nothing_that_blocks_the_corrected_command(
        tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["run", "--policy", "examples.linear_agent:LinearAgent", "--episodes", "1", "--out", str(out), *QUICK]
    code, lines = invoke([*args, "--set", "policy_config.weights=[1,2]"])  # three features: a wrong length
    assert code == USER and len(lines) == 1 and "policy_config.weights holds 2 values" in lines[0]
    assert not (out / "manifest.json").exists() and not (out / "episodes").exists()
    code, lines = invoke([*args, "--set", "policy_config.weights=[1,2,3]"])
    assert code == 0, lines
    assert len(list((out / "episodes").glob("*.mcap"))) == 1


@pytest.mark.parametrize(("case", "says"), [
    ("itself", "are the same run"),
    ("denser", "world.density is 0.2 in A and 0.5 in B"),
])
def test_compare_refuses_pairs_that_are_not_the_same_traffic(ttc_run: Path, tmp_path: Path, case: str,
                                                             says: str) -> None:
    a = tmp_path / "a"
    shutil.copytree(ttc_run, a, ignore=shutil.ignore_patterns(".intersect.lock", ".cache"))
    b = a
    if case == "denser":
        b = tmp_path / "b"
        shutil.copytree(a, b)
        for run, density in ((a, 0.2), (b, 0.5)):  # the manifests say what each was run with
            manifest = json.loads((run / "manifest.json").read_text())
            manifest["config"]["world"]["density"] = density
            (run / "manifest.json").write_text(json.dumps(manifest))
    code, lines = invoke(["compare", str(a), str(b)])
    assert code == USER and len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0]


@pytest.mark.parametrize(("args", "says"), [
    (["fit-model", "{run}", "--holdout", "{run}", "--out", "{tmp}/m.json"], "is also a training recording"),
    (["fit-belief", "{run}", "--holdout", "{run}"], "is also a training recording"),
    (["fit-model", "{run}", "--rounds", str(10**12), "--out", "{tmp}/m.json"], "--rounds 1000000000000: give 1 to"),
    (["fit-model", "{run}", "--out", "{tmp}/missing/m.json"], "does not exist"),
    (["fit-model", "{run}", "--out", "{tmp}/dir.json"], "is a directory"),
])
def test_fits_refuse_what_they_cannot_honour_before_fitting(ttc_run: Path, tmp_path: Path, args: list[str],
                                                            says: str) -> None:
    (tmp_path / "dir.json").mkdir()
    before = snapshot(tmp_path)
    code, lines = invoke([a.format(run=ttc_run, tmp=tmp_path) for a in args])
    assert code == USER and len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], lines
    assert snapshot(tmp_path) == before


@pytest.fixture(scope="module")
def env() -> Iterator[IntersectionEnv]:
    short = {"policy": "agent", "world.warmup": 2.0, "world.timeout": 4.0}
    environment = IntersectionEnv(with_overrides(EpisodeConfig(), short))
    environment.reset(seed=1)
    yield environment
    environment.close()


@pytest.mark.parametrize(("call", "says"), [
    pytest.param(lambda env: env.step_decision(Decision(math.nan)), "not a finite number", id="nan-accel"),
    pytest.param(lambda env: env.step_decision(Decision("2")), "not a finite number", id="str-accel"),
    pytest.param(lambda env: env.step_decision(Decision(0.0, info=[1])), "not a dict", id="list-info"),
    pytest.param(lambda env: env.reset(seed=2**64), "seed=18446744073709551616: give an integer from 0 to",
                 id="seed-2^64"),
    pytest.param(lambda env: env.reset(seed=-1), "seed=-1: give an integer from 0 to", id="negative-seed"),
    pytest.param(lambda env: IntersectionEnv(cars=-1), "cars=-1", id="negative-cars"),
    pytest.param(lambda env: IntersectionEnv(cars=10**9), "cars=1000000000", id="huge-cars"),
])
def test_the_gymnasium_env_refuses_what_a_run_refuses(env: IntersectionEnv, call: Callable[[IntersectionEnv], object],
                                                      says: str) -> None:
    with pytest.raises(ValueError, match=re.escape(says)):
        call(env)


def test_a_numpy_integer_acceleration_is_a_number() -> None:
    assert checked_decision("p", Decision(np.int64(-2))).accel == -2.0  # type: ignore[arg-type]
    assert type(checked_decision("p", Decision(np.int64(-2))).accel) is float  # type: ignore[arg-type]


@pytest.mark.parametrize(("args", "says"), [
    (["bench", "planner", "--queries", str(10**9)], "--queries 1000000000: give 1 to 100000"),
    (["bench", "planner", "--repeats", str(10**9)], "--repeats 1000000000: give 1 to 10000"),
    (["bench", "recording", "--repeats", str(10**9)], "--repeats 1000000000: give 1 to 1000"),
    (["bench", "recording", "--episodes", str(10**9)], "--episodes 1000000000: give 2 to 10000"),
    (["replan", "{episode}", "--at", "1", "--repeats", str(10**9)], "--repeats 1000000000: give 1 to 10000"),
])
def test_numeric_options_are_bounded_up_front(ttc_run: Path, args: list[str], says: str) -> None:
    code, lines = invoke([a.format(episode=ttc_run / "episodes" / "ep-00000.mcap") for a in args])
    assert code == USER and len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], lines
