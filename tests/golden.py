"""The golden set: a fixed batch of episodes (every policy, both turns) whose analysis outputs and
recording content are committed under tests/golden/. A change that is meant to preserve behaviour
(a refactor, a faster kernel) must reproduce them: the analysis outputs byte for byte, and each
recording's content record (`Content`): everything exact but the floats that come out of the IMM
belief (TOLERANT_PATHS), which agree to FLOAT_TOLERANCE, because another OpenBLAS kernel moves
their last bits. A change that is meant to alter behaviour regenerates the set in a commit of its
own that says why:

    .venv/bin/python -m tests.golden --write

A change that only adds recorded fields (a config field whose default keeps the behaviour) is
checked first with the new keys left out, then regenerated:

    .venv/bin/python -m tests.golden --check desired_cap,yield_rule

Content records leave out what a clock or the checkout decides: the start and end stamps, the wall
time an episode took, each decision's planning time (plan_ms), and the git commit. Everything else
(every message of every topic, every recording property, every Rerun column at every step) counts.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable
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
# The recorded floats that come out of the IMM belief: another OpenBLAS kernel (OPENBLAS_CORETYPE)
# moves their last bits (by at most 1e-13 of their scale on the golden episodes), so they are
# compared to FLOAT_TOLERANCE. Every other float (truth, measurements, the accelerations decided,
# outcomes, config) is compared exactly, as is everything that is not a float.
DECISION_LOG = re.compile(r"(?P<head>decision \d+: accel \S+ m/s\^2 )(?P<info>\{.*\})")  # the Rerun log's line
TOLERANT_PATHS = (
    "/belief.tracks", "/prediction.tracks", "/prediction_error.errors", "/decision.info",  # MCAP topics
    "/world/tracks/", "/plots/mu_ca/", "/plots/prediction_error:", "/plots/ttc/", "/plots/decision/q:",
    "/plots/decision/min_ttc:", "/plots/planner/", "/log:TextLog:text[][].info",  # the Rerun entities drawn from them
)
FLOAT_TOLERANCE = 1e-9  # relative to the sum of |x| of a field path's floats


def run_name(policy: str, scenario: str) -> str:
    return f"{policy}-{scenario}"


# The OpenBLAS kernels the golden check runs under, as environment changes of its child processes
# (None: the variable unset, so OpenBLAS picks the kernel for this CPU). The suite's own environment
# is never changed.
Env = dict[str, str | None]
KERNELS: dict[str, Env] = {"default": {"OPENBLAS_CORETYPE": None}, "Haswell": {"OPENBLAS_CORETYPE": "Haswell"}}
BLAS_INFO = ("import json, numpy, threadpoolctl; print(json.dumps([(i['internal_api'], i['version'], "
             "i.get('architecture')) for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas']))")


def child_env(changes: Env | None = None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "ignore",
           "XDG_CONFIG_HOME": "/tmp/intersect-test-config"}
    for key, value in (changes or {}).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def blas_kernel(changes: Env | None = None) -> str:
    """The BLAS library and kernel numpy uses in a child process with these environment changes
    (threadpoolctl's reading of numpy's own library), e.g. 'openblas 0.3.31 Haswell'."""
    out = subprocess.run([sys.executable, "-c", BLAS_INFO], capture_output=True, text=True, env=child_env(changes),
                         check=True)
    return "; ".join(" ".join(str(part) for part in lib) for lib in json.loads(out.stdout))


def intersect(*args: str, cwd: Path, env: Env | None = None) -> str:
    out = subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=cwd, capture_output=True, text=True,
                         env=child_env(env), check=False)
    if out.returncode != 0:
        raise RuntimeError(f"intersect {' '.join(args)} failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    return out.stdout


def record(root: Path, env: Env | None = None) -> list[str]:
    """Record the golden runs under `root` (relative names: outputs must not carry a temp path)."""
    names = []
    for policy in POLICIES:
        for scenario in SCENARIOS:
            name = run_name(policy, scenario)
            intersect("run", "--policy", policy, "--scenario", scenario, "--episodes", str(EPISODES),
                      "--seed", str(SEED), "--set", f"world.density={DENSITY}", "--workers", "1",
                      "--out", name, "--quiet", cwd=root, env=env)
            names.append(name)
    return names


def analyses(root: Path, names: list[str], env: Env | None = None) -> dict[str, str]:
    """The analysis outputs the golden test holds fixed, by file name."""
    def run(*args: str) -> str:
        return intersect(*args, cwd=root, env=env)

    return {
        "metrics.json": run("metrics", *names, "--format", "json"),
        "failures.json": run("failures", *names, "--format", "json"),
        "prediction.json": run("prediction", *names, "--format", "json"),
        "prediction_by_model.json": run("prediction", *names, "--format", "json", "--by", "model"),
        "compare.json": run("compare", run_name("pomcpow", "left"), run_name("ttc", "left"), "--format", "json"),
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


class Content:
    """One recording's content: a digest of everything exact (topics, stamps, keys, strings,
    integers, booleans, the structure, each float's place, and the floats of the exact fields),
    and per field path of the other floats their fingerprint: count, sum, sum of |x|, and the
    index-weighted sums of x and |x| (order counts). Which floats are exact is `exact(path)`."""

    def __init__(self, exact: Callable[[str], bool], left_out: frozenset[str] = WALL_CLOCK) -> None:
        self.digest = hashlib.sha256()
        self.exact = exact
        self.left_out = left_out
        self.floats: dict[str, list[float]] = {}

    def add(self, path: str, value: Any) -> None:
        """Feed `value`, found at `path` (a topic or column, then its keys; list items add `[]`)."""
        self.digest.update(json.dumps(self._placed(path, value), sort_keys=True, default=str).encode())

    def _placed(self, path: str, value: Any) -> Any:
        if isinstance(value, dict):
            return {k: self._placed(f"{path}.{k}", v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [self._placed(f"{path}[]", v) for v in value]
        if isinstance(value, str) and (logged := DECISION_LOG.fullmatch(value)):
            return [logged["head"], self._placed(f"{path}.info", _without_clock(json.loads(logged["info"]),
                                                                                self.left_out))]
        if isinstance(value, str):
            return PLAN_MS_TEXT.sub("plan_ms ?", value)
        if isinstance(value, float) and math.isfinite(value) and not self.exact(path):
            self.floats.setdefault(path, []).append(value)
            return "<float>"
        return value

    def summary(self) -> dict[str, Any]:
        return {"exact": self.digest.hexdigest(),
                "floats": {path: fingerprint(values) for path, values in sorted(self.floats.items())}}


def fingerprint(values: list[float]) -> list[float]:
    """count, sum, sum |x|, sum (i+1) x_i, sum (i+1) |x_i|: exactly rounded (math.fsum), so they
    do not depend on the order of summation or on numpy."""
    return [len(values), math.fsum(values), math.fsum(abs(v) for v in values),
            math.fsum((i + 1) * v for i, v in enumerate(values)),
            math.fsum((i + 1) * abs(v) for i, v in enumerate(values))]


def same_floats(a: list[float], b: list[float], tolerance: float = FLOAT_TOLERANCE) -> bool:
    """Two fingerprints agree: the same count, and each sum within `tolerance` of the scale of its
    terms (sum |x| for the plain sums, sum (i+1)|x_i| for the weighted ones)."""
    if a[0] != b[0]:
        return False
    plain, weighted = max(a[2], b[2]), max(a[4], b[4])
    return all(abs(x - y) <= tolerance * scale
               for x, y, scale in zip(a[1:], b[1:], (plain, plain, weighted, weighted), strict=True))


def differences(expected: dict[str, Any], got: dict[str, Any], tolerance: float = FLOAT_TOLERANCE) -> list[str]:
    """What differs between two recordings' content records: 'exact' (something not a float of the
    tolerant fields changed), or the field paths whose floats moved beyond the tolerance."""
    out = [] if expected["exact"] == got["exact"] else ["exact"]
    paths = sorted(set(expected["floats"]) | set(got["floats"]))
    return out + [p for p in paths if p not in expected["floats"] or p not in got["floats"]
                  or not same_floats(expected["floats"][p], got["floats"][p], tolerance)]


def imm_floats(path: str) -> bool:
    """Is this (MCAP topic or Rerun column) path one whose floats come out of the IMM belief, and
    so may differ in their last bits between BLAS kernels?"""
    return path.startswith(TOLERANT_PATHS)


def exact_path(path: str) -> bool:
    return not imm_floats(path)


def mcap_content(path: Path, left_out: frozenset[str] = WALL_CLOCK) -> dict[str, Any]:
    """Every message (topic, stamps, decoded body) and every metadata record, clock fields removed."""
    from mcap.reader import make_reader

    content = Content(exact_path, left_out)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            body = _without_clock(json.loads(message.data), left_out)
            content.add("", [channel.topic, schema.name if schema else "", message.log_time, message.publish_time])
            content.add(channel.topic, body)
        for metadata in reader.iter_metadata():
            content.add(f"metadata:{metadata.name}", _without_clock(dict(metadata.metadata), left_out))
    return content.summary()


def rrd_content(path: Path, left_out: frozenset[str] = WALL_CLOCK) -> dict[str, Any]:
    """Every entity column at every step, the static data and the recording properties, clock
    fields removed (Rerun's own row ids and log_time are wall-clock and not part of the content)."""
    import polars as pl
    import rerun as rr

    store = rr.chunk.RrdReader(path).stream().collect()
    content = Content(exact_path, left_out)
    for index in ("step", None):
        frame = pl.from_arrow(store.reader(index=index, contents="/**").to_arrow_table())
        assert isinstance(frame, pl.DataFrame)
        for column in sorted(c for c in frame.columns if c not in ("log_time", "log_tick") and "plan_ms" not in c):
            values = frame[column].to_list()
            content.add(column, json.loads(json.dumps(values, default=str)))
    properties = pl.from_arrow(store.reader(index=None, contents="/__properties/**").to_arrow_table())
    assert isinstance(properties, pl.DataFrame)
    kept = {c: properties[c].to_list() for c in sorted(properties.columns)
            if not any(c.endswith(f".{field}") or c.endswith(f":{field}") for field in left_out)}
    content.add("properties", _without_clock(kept, left_out))
    return content.summary()


def contents(root: Path, names: list[str], left_out: frozenset[str] = WALL_CLOCK) -> dict[str, dict[str, Any]]:
    """Content records of every recording, keyed by run/episodes/file."""
    out = {}
    for name in names:
        for path in sorted((root / name / "episodes").iterdir()):
            if path.suffix == ".mcap":
                out[f"{name}/{path.name}"] = mcap_content(path, left_out)
            elif path.suffix == ".rrd":
                out[f"{name}/{path.name}"] = rrd_content(path, left_out)
    return out


def produce(root: Path, env: Env | None = None) -> tuple[dict[str, str], dict[str, dict[str, Any]]]:
    """Everything the golden set holds: the analysis outputs by file name under tests/golden/, and
    the recordings' content records (tests/golden/content.json)."""
    names = record(root, env)
    return analyses(root, names, env), contents(root, names)


def content_text(records: dict[str, dict[str, Any]]) -> str:
    """content.json: one line per recording, its float fingerprints one line per field path."""
    lines = []
    for name, rec in sorted(records.items()):
        floats = ",\n".join(f"  {json.dumps(path)}: {json.dumps(fp)}" for path, fp in rec["floats"].items())
        lines.append(f"{json.dumps(name)}: {{\"exact\": {json.dumps(rec['exact'])}, \"floats\": {{\n{floats}\n }}}}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def check(ignored: set[str], env: dict[str, str] | None = None) -> bool:
    """Does this checkout reproduce tests/golden/, with the keys `ignored` (config fields just added,
    say) left out of the recordings' content? Prints each file's verdict; True when all agree."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        names = record(root, env)
        files = analyses(root, names, env)
        records = contents(root, names, WALL_CLOCK | ignored)
    verdicts = compare(files, records)
    for name, verdict in verdicts.items():
        print(f"{name}: {verdict or 'same'}")
    return not any(verdicts.values())


def compare(files: dict[str, str], records: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Each golden file's and each recording's verdict against tests/golden/: '' when it agrees,
    else what differs (analysis outputs byte for byte; recordings by `differences`)."""
    verdicts = {}
    committed = json.loads((GOLDEN / "content.json").read_text())
    for name in sorted(set(committed) | set(records)):
        if name not in records or name not in committed:
            verdicts[name] = "DIFFERENT: " + ("not recorded" if name not in records else "not in the golden set")
            continue
        moved = differences(committed[name], records[name])
        verdicts[name] = f"DIFFERENT: {', '.join(moved)}" if moved else ""
    for name, text in files.items():
        verdicts[name] = "" if text == (GOLDEN / name).read_text() else "DIFFERENT"
    return verdicts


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
        files, records = produce(Path(tmp))
    files["content.json"] = content_text(records)
    GOLDEN.mkdir(exist_ok=True)
    for name, text in files.items():
        (GOLDEN / name).write_text(text)
        print(f"wrote {GOLDEN / name} ({len(text)} bytes)")


if __name__ == "__main__":
    main()
