"""Bad inputs and faults against the real CLI, table-driven: each is refused with its exit code and a
single `error:` line on stderr (no traceback), and nothing is written or lost: the whole workspace
(fixture runs, configs, experiment files) is byte-for-byte as before, and no --out appears."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from cli.main import app
from tests.mcap_edit import rewrite_mcap

runner = CliRunner()
QUICK = ["--set", "world.warmup=2", "--set", "world.timeout=4", "--quiet", "--no-rrd"]
USER, ENVIRONMENT = 2, 1


def snapshot(root: Path) -> dict[str, str]:
    """Every path under root with its content's hash (directories: "dir")."""
    out = {}
    for path in sorted(root.rglob("*")):
        key = str(path.relative_to(root))
        out[key] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def invoke(args: list[str]) -> tuple[int, list[str], str]:
    result = runner.invoke(app, args)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    return result.exit_code, lines, result.output


def flip_a_chunk_bit(path: Path) -> None:
    """One bit flipped in the middle of the file's largest compressed chunk."""
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    chunk = max(chunks, key=lambda c: c.chunk_length)
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x08
    path.write_bytes(bytes(data))


def damaged_run(good: Path, target: Path, damage: str) -> Path:
    shutil.copytree(good, target, ignore=shutil.ignore_patterns(".cache", ".intersect.lock"))
    episode = target / "episodes" / "ep-00000.mcap"
    if damage == "header":
        rewrite_mcap(good / "episodes" / "ep-00000.mcap", episode, header={"config": "{not json"})
    elif damage == "no-episode":
        rewrite_mcap(good / "episodes" / "ep-00000.mcap", episode, drop_topic="/episode")
    elif damage == "bit":
        flip_a_chunk_bit(episode)
    elif damage == "manifest-incomplete":
        manifest = json.loads((target / "manifest.json").read_text())
        del manifest["episodes"]
        (target / "manifest.json").write_text(json.dumps(manifest))
    elif damage == "manifest-not-json":
        (target / "manifest.json").write_text('{"format": "intersect-run/1", ')
    return target


EXPERIMENT = 'name = "x"\nseed = 1\nepisodes = 1\n[base]\n"world.warmup" = 2.0\n"world.timeout" = 4.0\n'


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The workspace every case runs in: real runs (TTC with .rrd, POMCP), damaged copies, files."""
    root = tmp_path_factory.mktemp("refusals")
    for args in (["--policy", "ttc", "--episodes", "2", "--rrd", "--out", str(root / "good")],
                 ["--policy", "pomcp", "--set", "planner.queries=50", "--episodes", "1", "--out", str(root / "pomcp")]):
        result = runner.invoke(app, ["run", "--seed", "3", "--set", "world.warmup=2", "--set", "world.timeout=4",
                                     "--quiet", *args])
        assert result.exit_code == 0, result.output
    for damage in ("header", "no-episode", "bit", "manifest-incomplete", "manifest-not-json"):
        damaged_run(root / "good", root / f"damaged-{damage}", damage)
    (root / "a-file").write_text("not a directory\n")
    (root / "latin1.toml").write_bytes('policy = "p\xe9"\n'.encode("latin-1"))
    (root / "broken.toml").write_text("policy = \n")
    (root / "negative-sigma.toml").write_text("[sensor]\nsigma_p = -1\n")
    (root / "dir.toml").mkdir()
    for name, text in {"dotdot": '[[points]]\nname = ".."\n', "dot": '[[points]]\nname = "."\n',
                       "bad-base": '[[points]]\nname = "p"\n"world.timeout" = 0\n'}.items():
        (root / f"exp-{name}.toml").write_text(EXPERIMENT + text)
    (root / "exp-episodes.toml").write_text(EXPERIMENT.replace("episodes = 1", "episodes = -1"))
    (root / "exp-latin1.toml").write_bytes(EXPERIMENT.encode() + b"# caf\xe9\n")
    (root / "sweep-damaged").mkdir()
    (root / "sweep-damaged" / ".sweep.json").write_text("{")
    (root / "exp-ok.toml").write_text(EXPERIMENT)
    for run in ("good", "pomcp"):
        shutil.rmtree(root / run / ".cache", ignore_errors=True)
    return root


def run_case(*extra: str) -> list[str]:
    return ["run", "--out", "new-run", *QUICK, *extra]


# (case id, arguments, exit code, words the one line must hold)
CASES = [
    ("timeout-zero", run_case("--set", "world.timeout=0"), USER, "world.timeout=0.0 is outside"),
    ("timeout-negative", run_case("--set", "world.timeout=-5"), USER, "world.timeout=-5.0"),
    ("timeout-inf", run_case("--set", "world.timeout=inf"), USER, "world.timeout=inf is not a finite number"),
    ("threshold-nan", run_case("--set", "ttc.threshold=nan"), USER, "ttc.threshold=nan"),
    ("sigma-negative", run_case("--set", "sensor.sigma_p=-0.1"), USER, "sensor.sigma_p=-0.1"),
    ("horizons-zero", run_case("--set", "belief.horizons=0"), USER, "belief.horizons=0"),
    ("consecutive-negative", run_case("--set", "ttc.consecutive=-1"), USER, "ttc.consecutive=-1"),
    ("actions-empty", run_case("--set", "actions=[]"), USER, "actions=[] is empty"),
    ("actions-repeated", run_case("--set", "actions=[2.0, 2.0]"), USER, "repeats a value"),
    ("actions-nan", run_case("--set", "actions=[nan, 2.0]"), USER, "actions=nan"),
    ("step-negative", run_case("--set", "world.step_length=-0.05"), USER, "world.step_length=-0.05"),
    ("step-zero", run_case("--set", "world.step_length=0"), USER, "world.step_length=0.0"),
    ("car-length-zero", run_case("--set", "world.idm.length=0"), USER, "world.idm.length=0.0"),
    ("road-length-zero", run_case("--set", "world.main_road_length=0"), USER, "world.main_road_length=0.0"),
    ("prediction-dt-zero", run_case("--set", "belief.prediction_dt=0"), USER, "belief.prediction_dt=0.0"),
    ("queries-zero", run_case("--set", "planner.queries=0"), USER, "planner.queries=0"),
    ("discount-above-one", run_case("--set", "planner.discount=1.5"), USER, "planner.discount=1.5"),
    ("density-zero", run_case("--density", "0"), USER, "world.density=0.0"),
    ("period-not-multiple", run_case("--set", "ttc.period=0.07"), USER, "multiple of world.step_length"),
    ("decel-relation", run_case("--set", "world.idm.emergency_decel=1"), USER, "below world.idm.decel"),
    ("queries-not-integer", run_case("--set", "planner.queries=1.5"), USER, "must be an integer"),
    ("timeout-a-word", run_case("--set", "world.timeout=long"), USER, "must be a number"),
    ("unknown-key", run_case("--set", "world.nothing=1"), USER, "unknown config key"),
    ("set-without-equals", run_case("--set", "world.timeout"), USER, "key=value"),
    ("seed-negative", run_case("--seed", "-1"), USER, "--seed -1"),
    ("seed-not-integer", run_case("--seed", "x"), USER, "'--seed'"),
    ("episodes-zero", run_case("--episodes", "0"), USER, "--episodes 0"),
    ("episodes-a-billion", run_case("--episodes", "1000000000"), USER, "--episodes 1000000000"),
    ("episodes-not-integer", run_case("--episodes", "abc"), USER, "'--episodes'"),
    ("workers-zero", run_case("--workers", "0"), USER, "--workers 0"),
    ("unknown-option", run_case("--bogus"), USER, "No such option"),
    ("unknown-policy", run_case("--policy", "nope"), USER, "unknown policy"),
    ("unknown-scenario", run_case("--scenario", "up"), USER, "unknown scenario"),
    ("config-missing", run_case("--config", "missing.toml"), USER, "does not exist"),
    ("config-a-directory", run_case("--config", "dir.toml"), USER, "is a directory"),
    ("config-not-utf8", run_case("--config", "latin1.toml"), USER, "not UTF-8"),
    ("config-not-toml", run_case("--config", "broken.toml"), USER, "not valid TOML"),
    ("config-bad-value", run_case("--config", "negative-sigma.toml"), USER, "sensor.sigma_p=-1.0"),
    ("out-under-a-file", ["run", "--out", "a-file/run", *QUICK], USER, "a-file is a file"),
    ("out-is-a-file", ["run", "--out", "a-file", *QUICK], USER, "a-file is a file"),
    ("resume-without-run", run_case("--resume"), USER, "holds no run to finish"),
    ("run-over-a-run", ["run", "--out", "good", "--seed", "3", "--episodes", "2", *QUICK], USER, "already holds a run"),
    ("resume-other-settings", ["run", "--out", "good", "--resume", "--episodes", "5", *QUICK], USER,
     "was run with other settings"),
    ("resume-incomplete-manifest", ["run", "--out", "damaged-manifest-incomplete", "--resume", *QUICK], USER,
     "incomplete: it has no 'episodes'"),
    ("resume-manifest-not-json", ["run", "--out", "damaged-manifest-not-json", "--resume", *QUICK], USER,
     "is not valid JSON"),
    ("metrics-missing-dir", ["metrics", "missing"], USER, "not a directory"),
    ("metrics-not-a-run", ["metrics", "dir.toml"], USER, "holds no run"),
    ("metrics-format", ["metrics", "good", "--format", "xml"], USER, "--format xml"),
    ("metrics-header-not-json", ["metrics", "damaged-header"], USER, "'config' is not JSON"),
    ("metrics-no-episode-message", ["metrics", "damaged-no-episode"], USER, "/episode summary"),
    ("metrics-flipped-bit", ["metrics", "damaged-bit"], USER, "damaged"),
    ("metrics-incomplete-manifest", ["metrics", "damaged-manifest-incomplete"], USER, "incomplete"),
    ("failures-kind", ["failures", "good", "--kind", "nope"], USER, "--kind nope"),
    ("replan-past-the-end", ["replan", "pomcp/episodes/ep-00000.mcap", "--at", "500"], USER, "past the episode's end"),
    ("replan-negative-at", ["replan", "pomcp/episodes/ep-00000.mcap", "--at", "-1"], USER, "--at -1"),
    ("replan-no-actions", ["replan", "pomcp/episodes/ep-00000.mcap", "--at", "1", "--set", "actions=[]"], USER,
     "actions=[] is empty"),
    ("replan-missing-file", ["replan", "missing.mcap", "--at", "1"], USER, "missing.mcap"),
    ("replan-damaged-header", ["replan", "damaged-header/episodes/ep-00000.mcap", "--at", "1"], USER, "not JSON"),
    ("replan-without-at", ["replan", "pomcp/episodes/ep-00000.mcap"], USER, "Missing option '--at'"),
    ("view-negative-at", ["view", "good/episodes/ep-00000.rrd", "--at", "-5"], USER, "--at -5"),
    ("view-missing-file", ["view", "missing.rrd", "--screenshot", "shot.png"], USER, "missing"),
    ("sweep-point-dotdot", ["sweep", "exp-dotdot.toml", "--out", "new-sweep", "--quiet"], USER, "point name '..'"),
    ("sweep-point-dot", ["sweep", "exp-dot.toml", "--out", "new-sweep", "--quiet"], USER, "point name '.'"),
    ("sweep-bad-value", ["sweep", "exp-bad-base.toml", "--out", "new-sweep", "--quiet"], USER, "world.timeout=0.0"),
    ("sweep-episodes-negative", ["sweep", "exp-episodes.toml", "--out", "new-sweep"], USER, "episodes must be"),
    ("sweep-not-utf8", ["sweep", "exp-latin1.toml", "--out", "new-sweep"], USER, "not UTF-8"),
    ("sweep-a-directory", ["sweep", "dir.toml", "--out", "new-sweep"], USER, "is a directory"),
    ("sweep-resume-without-sweep", ["sweep", "exp-ok.toml", "--out", "new-sweep", "--resume"], USER,
     "holds no sweep to finish"),
    ("sweep-damaged-plan", ["sweep", "exp-ok.toml", "--out", "sweep-damaged", "--resume"], USER, "is damaged"),
    ("sweep-allow-remote-local", ["sweep", "exp-ok.toml", "--out", "new-sweep", "--allow-remote"], USER,
     "--allow-remote is for --backend ray"),
    ("sweep-episodes-a-billion", ["sweep", "exp-ok.toml", "--out", "new-sweep", "--episodes", "1000000000"], USER,
     "--episodes 1000000000"),
]


def test_there_are_at_least_40_cases() -> None:
    assert len(CASES) >= 40 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("args, code, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_refused_in_one_line_and_nothing_written(work: Path, monkeypatch: pytest.MonkeyPatch, args: list[str],
                                                 code: int, words: str) -> None:
    monkeypatch.chdir(work)
    before = snapshot(work)
    exit_code, lines, output = invoke(args)
    assert exit_code == code, output
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], lines
    assert "Traceback" not in output
    assert snapshot(work) == before  # nothing written, nothing lost
