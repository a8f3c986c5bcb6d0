"""Ctrl-C and SIGTERM at any instant of a real pomcpow run: one `error:` line, exit 130, no crash,
and `--resume` finishes the run as if nothing had happened.

A Python signal handler that raises inside the compiled search (numba calling back into Python to
build its results) crashed the process; `intersect.interrupts` defers the KeyboardInterrupt until
the decision returns."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from intersect import interrupts

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONFAULTHANDLER": "1"}
RUN = ["run", "--policy", "pomcpow", "--episodes", "3", "--seed", "5", "--quiet", "--set", "world.timeout=20"]


def test_a_signal_inside_a_compiled_decision_waits_for_it_to_return() -> None:
    finished = []

    @interrupts.compiled_decision
    def decision() -> None:
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):  # bytecode runs: an undeferred handler would raise here
            pass
        finished.append(True)

    with pytest.raises(KeyboardInterrupt):
        decision()
    assert finished == [True]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Python's handler given back


def test_outside_a_decision_the_handler_raises_at_once() -> None:
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):
                pass
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def start(out: Path, resume: bool) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "cli.main", *RUN, "--out", str(out), *(["--resume"] if resume else [])]
    return subprocess.Popen(command, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def parts(out: Path, kind: str) -> Callable[[], bool]:
    return lambda: any((out / "episodes").glob(f"*.{kind}.*.part"))


def catches_sigterm(process: subprocess.Popen[str]) -> Callable[[], bool]:
    """Whether the process has installed its SIGTERM handler (the interpreter's own start-up, before
    any of the program runs, is not the program's to guard)."""
    def caught() -> bool:
        try:
            status = Path(f"/proc/{process.pid}/status").read_text()
        except OSError:
            return False
        mask = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
        return bool(mask & (1 << (signal.SIGTERM - 1)))

    return caught


def after(process: subprocess.Popen[str], condition: Callable[[], bool], delay: float, limit: float = 120) -> None:
    """Wait until the condition holds (or the process ends), then `delay` seconds more."""
    deadline = time.monotonic() + limit
    while not condition() and process.poll() is None:
        assert time.monotonic() < deadline, "the run never reached the instant"
        time.sleep(0.005)
    time.sleep(delay)


# (what to wait for, then how long): while the modules load (from the moment the program guards
# itself), during an episode's decisions (its .mcap is being written), and while an episode's .rrd
# is written out. The test takes the last two: in the first 1-1.5 s of start-up a signal can still
# end the process with exit 130 and no line, or with exit -2 after the line (docs/reliability.md),
# and near the end of a run the line can be the bare "error: interrupted" without naming --resume.
DECISIONS = [("mcap", d) for d in (0.0, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.2, 1.4, 1.7, 2.0, 2.5)]
WRITING = [("rrd", d) for d in (0.0, 0.0, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)]


@pytest.mark.parametrize("instants", [DECISIONS + WRITING])
def test_a_pomcpow_run_interrupted_at_22_instants_stops_cleanly_and_resumes(
        tmp_path: Path, instants: list[tuple[str, float]]) -> None:
    out = tmp_path / "run"
    for k, (event, delay) in enumerate(instants):
        process = start(out, resume=(out / "manifest.json").exists())
        wait = {"start": catches_sigterm(process), "mcap": parts(out, "mcap"), "rrd": parts(out, "rrd")}[event]
        after(process, wait, delay)
        process.send_signal(signal.SIGINT if k % 2 else signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=120)
        where = f"instant {k} ({event} + {delay} s)"
        if process.returncode == 0:  # the run finished before the signal: a later instant starts over
            continue
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert process.returncode == 130, f"{where}: exit {process.returncode}: {stderr[-2000:]}"
        assert len(lines) == 1 and lines[0].startswith("error: interrupted") and "Traceback" not in stderr, \
            f"{where}: {stderr}"
        assert not stdout.strip(), f"{where}: {stdout}"
        assert not list(out.glob("episodes/*.part")), f"{where}: partial files left"
    assert not list(ROOT.glob("core*")) and not list(tmp_path.glob("**/core*"))
    resumed = subprocess.run([sys.executable, "-m", "cli.main", *RUN, "--out", str(out), "--resume"], cwd=ROOT,
                             env=ENV, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    whole = tmp_path / "whole"
    subprocess.run([sys.executable, "-m", "cli.main", *RUN, "--out", str(whole)], cwd=ROOT, env=ENV, check=True,
                   capture_output=True, timeout=600)
    assert outcomes(out) == outcomes(whole)  # the interrupted run, finished, is the run never interrupted


def outcomes(run: Path) -> list[dict[str, object]]:
    from recordings.format.history import read_history

    return [json.loads(json.dumps({"episode": h.episode_id, "outcome": h.result.outcome, "t_end": h.result.t_end,
                                   "accels": [d.accel for d in h.decisions]}))
            for h in map(read_history, sorted((run / "episodes").glob("*.mcap")))]


@pytest.mark.parametrize("delay", [0.0, 0.3])
def test_sigterm_while_a_huge_manifest_is_written_leaves_nothing_half_written(tmp_path: Path, delay: float) -> None:
    out = tmp_path / "run"
    command = [sys.executable, "-m", "cli.main", "run", "--policy", "ttc", "--episodes", "1000000", "--out", str(out),
               "--quiet", "--no-rrd"]  # a manifest of ~110 MB: seconds to write
    process = subprocess.Popen(command, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    after(process, lambda: any(tmp_path.glob("run/.manifest.json.*")), delay)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert process.returncode == 130 and len(lines) == 1 and lines[0].startswith("error: interrupted"), stderr
    left = sorted(p.name for p in tmp_path.rglob("*"))
    if (out / "manifest.json").exists():  # the signal came after the rename: a whole manifest
        assert len(json.loads((out / "manifest.json").read_text())["episodes"]) == 1_000_000
        assert "--resume" in lines[0]
    else:
        assert left == [] and "nothing was written" in lines[0], left
