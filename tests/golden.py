"""The golden set: a fixed batch of episodes (every policy, both turns) whose analysis outputs and
recording content are committed under tests/golden/. A change that is meant to preserve behaviour
(a refactor, a faster kernel) must reproduce them byte for byte; a change that is meant to alter
behaviour regenerates them in a commit of its own that says why:

    .venv/bin/python -m tests.golden --write

A change that only adds recorded fields (a config field whose default keeps the behaviour) is
checked first with the new keys left out, then regenerated:

    .venv/bin/python -m tests.golden --check desired_cap,yield_rule

Content digests leave out what a clock or the checkout decides: the start and end stamps, the wall
time an episode took, each decision's planning time (plan_ms), and the git commit. Everything else
(every message of every topic, every recording property, every Rerun column at every step) counts.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).resolve().parent / "golden"
POLICIES = ("pomcp", "pomcpow", "ttc", "random")
SCENARIOS = ("left", "right")
EPISODES = 2
SEED = 11
DENSITY = 0.3  # enough traffic that the planners meet cars and the TTC rule waits
WALL_CLOCK = frozenset({"started_at", "ended_at", "wall_time", "git_commit", "commit", "plan_ms"})
PLAN_MS_TEXT = re.compile(r"plan_ms[^-+0-9]{0,4}[-+0-9.e]+")  # "plan_ms 37.14" and "plan_ms":37.14 in texts


def run_name(policy: str, scenario: str) -> str:
    return f"{policy}-{scenario}"


def intersect(*args: str, cwd: Path) -> str:
    out = subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=cwd, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "ignore",
                              "XDG_CONFIG_HOME": "/tmp/intersect-test-config"},
                         check=False)
    if out.returncode != 0:
        raise RuntimeError(f"intersect {' '.join(args)} failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    return out.stdout


def record(root: Path) -> list[str]:
    """Record the golden runs under `root` (relative names: outputs must not carry a temp path)."""
    names = []
    for policy in POLICIES:
        for scenario in SCENARIOS:
            name = run_name(policy, scenario)
            intersect("run", "--policy", policy, "--scenario", scenario, "--episodes", str(EPISODES),
                      "--seed", str(SEED), "--set", f"world.density={DENSITY}", "--workers", "1",
                      "--out", name, "--quiet", cwd=root)
            names.append(name)
    return names


def analyses(root: Path, names: list[str]) -> dict[str, str]:
    """The analysis outputs the golden test holds fixed, by file name."""
    return {
        "metrics.json": intersect("metrics", *names, "--format", "json", cwd=root),
        "failures.json": intersect("failures", *names, "--format", "json", cwd=root),
        "prediction.json": intersect("prediction", *names, "--format", "json", cwd=root),
        "prediction_by_model.json": intersect("prediction", *names, "--format", "json", "--by", "model", cwd=root),
        "compare.json": intersect("compare", run_name("pomcpow", "left"), run_name("ttc", "left"), "--format", "json",
                                  cwd=root),
    }


def _without_clock(value: Any, left_out: frozenset[str] = WALL_CLOCK) -> Any:
    if isinstance(value, dict):
        return {k: _without_clock(v, left_out) for k, v in value.items() if k not in left_out}
    if isinstance(value, list):
        return [_without_clock(v, left_out) for v in value]
    if isinstance(value, str) and value[:1] in "{[":
        try:
            return _without_clock(json.loads(value), left_out)
        except ValueError:
            return value
    return value


def mcap_content(path: Path, left_out: frozenset[str] = WALL_CLOCK) -> str:
    """Every message (topic, stamps, decoded body) and every metadata record, clock fields removed."""
    from mcap.reader import make_reader

    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            body = _without_clock(json.loads(message.data), left_out)
            line = [channel.topic, schema.name if schema else "", message.log_time, message.publish_time, body]
            digest.update(json.dumps(line, sort_keys=True).encode())
        for metadata in reader.iter_metadata():
            digest.update(json.dumps([metadata.name, _without_clock(dict(metadata.metadata), left_out)],
                                     sort_keys=True).encode())
    return digest.hexdigest()


def rrd_content(path: Path, left_out: frozenset[str] = WALL_CLOCK) -> str:
    """Every entity column at every step, the static data and the recording properties, clock
    fields removed (Rerun's own row ids and log_time are wall-clock and not part of the content)."""
    import polars as pl
    import rerun as rr

    store = rr.chunk.RrdReader(path).stream().collect()
    digest = hashlib.sha256()
    for index in ("step", None):
        frame = pl.from_arrow(store.reader(index=index, contents="/**").to_arrow_table())
        assert isinstance(frame, pl.DataFrame)
        frame = frame.select(sorted(c for c in frame.columns
                                    if c not in ("log_time", "log_tick") and "plan_ms" not in c))
        text = json.dumps(frame.to_dicts(), sort_keys=True, default=str)
        digest.update(PLAN_MS_TEXT.sub("plan_ms ?", text).encode())
    properties = pl.from_arrow(store.reader(index=None, contents="/__properties/**").to_arrow_table())
    assert isinstance(properties, pl.DataFrame)
    kept = {c: properties[c].to_list() for c in sorted(properties.columns)
            if not any(c.endswith(f".{field}") or c.endswith(f":{field}") for field in left_out)}
    digest.update(json.dumps(_without_clock(kept, left_out), sort_keys=True, default=str).encode())
    return digest.hexdigest()


def contents(root: Path, names: list[str], left_out: frozenset[str] = WALL_CLOCK) -> dict[str, str]:
    """Content digests of every recording, keyed by run/episodes/file."""
    out = {}
    for name in names:
        for path in sorted((root / name / "episodes").iterdir()):
            if path.suffix == ".mcap":
                out[f"{name}/{path.name}"] = mcap_content(path, left_out)
            elif path.suffix == ".rrd":
                out[f"{name}/{path.name}"] = rrd_content(path, left_out)
    return out


def produce(root: Path) -> dict[str, str]:
    """Everything the golden set holds, by file name under tests/golden/."""
    names = record(root)
    files = analyses(root, names)
    files["content.json"] = json.dumps(contents(root, names), indent=1, sort_keys=True) + "\n"
    return files


def check(ignored: set[str]) -> bool:
    """Does this checkout reproduce tests/golden/, with the keys `ignored` (config fields just added,
    say) left out of the recordings' content? Prints each file's verdict; True when all agree."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        names = record(root)
        files = analyses(root, names)
        digests = contents(root, names, WALL_CLOCK | ignored)
    same = True
    committed = json.loads((GOLDEN / "content.json").read_text())
    for name in sorted(committed):
        agrees = digests.get(name) == committed[name]
        same &= agrees
        print(f"{name}: {'same' if agrees else 'DIFFERENT'}")
    for name, text in files.items():
        agrees = text == (GOLDEN / name).read_text()
        same &= agrees
        print(f"{name}: {'same' if agrees else 'DIFFERENT'}")
    return same


USAGE = """usage: python -m tests.golden --write              (regenerates tests/golden/ from this checkout)
       python -m tests.golden --check [KEY,...]      (compares, leaving the keys out of the recordings)"""


def main() -> None:
    args = sys.argv[1:]
    if args[:1] == ["--check"] and len(args) <= 2:
        ignored = set(args[1].split(",")) if len(args) == 2 else set()
        sys.exit(0 if check(ignored) else 1)
    if args != ["--write"]:
        sys.exit(USAGE)
    with tempfile.TemporaryDirectory() as tmp:
        files = produce(Path(tmp))
    GOLDEN.mkdir(exist_ok=True)
    for name, text in files.items():
        (GOLDEN / name).write_text(text)
        print(f"wrote {GOLDEN / name} ({len(text)} bytes)")


if __name__ == "__main__":
    main()
