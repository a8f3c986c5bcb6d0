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
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from intersect import interrupts

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONFAULTHANDLER": "1"}
EPISODES = 3
RUN = ["run", "--policy", "pomcpow", "--episodes", str(EPISODES), "--seed", "5", "--quiet", "--set", "world.timeout=20"]


@pytest.fixture(autouse=True)
def pythons_own_handlers() -> Iterator[None]:
    """Each test starts from Python's own handlers, whatever an earlier test in this process left
    (a Ray driver, started in-process by the sweep tests, installs its own)."""
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for s, h in previous.items():
        signal.signal(s, h)


def test_a_signal_inside_a_compiled_decision_waits_for_it_to_return() -> None:
    finished = []

    @interrupts.compiled_decision
    def decision() -> None:
        signal.raise_signal(signal.SIGINT)  # to this thread: handled before the next bytecode
        for _ in range(1000):  # bytecode runs: an undeferred handler would raise here
            pass
        finished.append(True)

    with pytest.raises(KeyboardInterrupt):
        decision()
    assert finished == [True]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Python's handler given back


def test_a_signal_while_numba_compiles_a_decision_stops_the_compilation() -> None:
    """Compiling is Python throughout: a signal then is not held for the minutes it can take."""
    from numba import njit
    from numba.core import event

    class SignalOnCompile(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            signal.raise_signal(signal.SIGINT)  # to this thread: handled before the next bytecode

        def on_end(self, ev: event.Event) -> None:
            pass

    @njit  # not cached: compiled in this test
    def doubled(x: float) -> float:
        return 2.0 * x

    after_compiled = []
    with interrupts.deferred():  # its count of compilations listens first: the test's signal comes after it
        pass

    @interrupts.compiled_decision
    def decision() -> None:
        doubled(1.0)
        after_compiled.append(True)

    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    try:
        with event.install_listener("numba:compile", SignalOnCompile()), pytest.raises(KeyboardInterrupt):
            decision()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    assert after_compiled == []  # the compilation was stopped, not waited for


def test_outside_a_decision_the_handler_raises_at_once() -> None:
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGTERM)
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


def guarded(process: subprocess.Popen[str]) -> Callable[[], bool]:
    """Whether the program's first line has run: it holds SIGTERM back (blocked) or has its handler
    (the interpreter's own start-up, before the program's first line, is not the program's to guard)."""
    def holds() -> bool:
        try:
            status = Path(f"/proc/{process.pid}/status").read_text()
        except OSError:
            return False
        masks = {line.split(":")[0]: int(line.split()[1], 16) for line in status.splitlines()
                 if line.startswith(("SigBlk:", "SigCgt:"))}
        return any(mask & (1 << (signal.SIGTERM - 1)) for mask in masks.values())

    return holds


def finished(out: Path) -> Callable[[], bool]:
    return lambda: len(list((out / "episodes").glob("*.mcap"))) == EPISODES


def after(process: subprocess.Popen[str], condition: Callable[[], bool], delay: float, limit: float = 120,
          since: float | None = None) -> None:
    """Wait until the condition holds (or the process ends), then `delay` seconds more (counted from
    `since` when given, but never before the condition)."""
    deadline = time.monotonic() + limit
    while not condition() and process.poll() is None:
        assert time.monotonic() < deadline, "the run never reached the instant"
        time.sleep(0.002)
    time.sleep(max(0.0, delay - (time.monotonic() - since)) if since is not None else delay)


# (what to wait for, then how long): from spawn, once the program's first line has run (while the
# modules load); the moment the lock is taken (the manifest is written next); during an episode's
# decisions (its .mcap is being written); while an episode's .rrd is written out; and once the
# last episode's .mcap is in place (the run's end: its metrics, the program's exit). Before each
# of the last, the last episode is taken away again so that --resume runs it anew.
STARTUP = [("spawn", d) for d in (0.0, 0.2, 0.5, 1.0, 1.5)]
BEGIN = [("lock", d) for d in (0.0, 0.01)]
DECISIONS = [("mcap", d) for d in (0.0, 0.1, 0.3, 0.6, 1.0, 1.5, 2.5)]
WRITING = [("rrd", d) for d in (0.0, 0.002, 0.01, 0.05, 0.1)]
END = [("end", d) for d in (0.0, 0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3)]


@pytest.mark.parametrize("instants", [STARTUP + BEGIN + DECISIONS + WRITING + END])
def test_a_pomcpow_run_interrupted_at_29_instants_stops_cleanly_and_resumes(
        tmp_path: Path, instants: list[tuple[str, float]]) -> None:
    out = tmp_path / "run"
    interrupted, missed = 0, []
    for k, (event, delay) in enumerate(instants):
        if event == "end" and finished(out)():
            for last in (out / "episodes").glob(f"ep-{EPISODES - 1:05d}.*"):
                last.unlink()
        spawned = time.monotonic()
        process = start(out, resume=(out / "manifest.json").exists())
        wait = {"spawn": guarded(process), "lock": locked_by(out, process),
                "mcap": parts(out, "mcap"), "rrd": parts(out, "rrd"), "end": finished(out)}[event]
        after(process, wait, delay, limit=900 if event == "end" else 120, since=spawned if event == "spawn" else None)
        process.send_signal(signal.SIGINT if k % 2 else signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=120)
        where = f"instant {k} ({event} + {delay} s)"
        if process.returncode == 0:  # the run finished before the signal
            missed.append((event, delay))
            continue
        interrupted += 1
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert process.returncode == 130, f"{where}: exit {process.returncode}: {stderr[-2000:]}"
        assert len(lines) == 1 and lines[0].startswith("error: interrupted") and "Traceback" not in stderr, \
            f"{where}: {stderr}"
        line, had_finished = lines[0], "the command had finished" in lines[0]
        assert had_finished or not stdout.strip(), f"{where}: {stdout}"  # a finished run printed its metrics
        assert not list(out.glob("episodes/*.part")), f"{where}: partial files left"
        resumable = (out / "manifest.json").exists() and not had_finished
        assert ("--resume" in line) == resumable, f"{where}: {line}"
        assert ("nothing was written" in line) == (not (out / "manifest.json").exists() or "starting" in line), \
            f"{where}: {line}"
    # How many instants land before the exit depends on the machine's speed (a run's last episode
    # and its end take less time on a faster one); most must.
    assert interrupted >= len(instants) - 6, \
        f"only {interrupted} of {len(instants)} instants came before the exit; missed: {missed}"
    assert not list(ROOT.glob("core*")) and not list(tmp_path.glob("**/core*"))
    resumed = subprocess.run([sys.executable, "-m", "cli.main", *RUN, "--out", str(out), "--resume"], cwd=ROOT,
                             env=ENV, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    whole = tmp_path / "whole"
    subprocess.run([sys.executable, "-m", "cli.main", *RUN, "--out", str(whole)], cwd=ROOT, env=ENV, check=True,
                   capture_output=True, timeout=600)
    assert outcomes(out) == outcomes(whole)  # the interrupted run, finished, is the run never interrupted


def locked_by(out: Path, process: subprocess.Popen[str]) -> Callable[[], bool]:
    """Whether the process has taken the run directory (its lock file names it)."""
    def holds() -> bool:
        try:
            return json.loads((out / ".intersect.lock").read_text() or "{}").get("pid") == process.pid
        except (OSError, ValueError):
            return False

    return holds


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


def cpu_seconds(process: subprocess.Popen[str]) -> float:
    """The CPU time the process has used (a clock that the machine's load does not stretch)."""
    try:
        fields = Path(f"/proc/{process.pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def used(process: subprocess.Popen[str], cpu: float) -> Callable[[], bool]:
    return lambda: cpu_seconds(process) >= cpu


@pytest.mark.parametrize("policy", ["pomcp", "pomcpow"])
def test_bench_planner_interrupted_in_its_search_loop_stops_in_one_line(policy: str) -> None:
    """`bench planner` calls the compiled search itself, decision after decision: a signal waits for
    the call to return, as in a policy's decision."""
    command = [sys.executable, "-m", "cli.main", "bench", "planner", "--policy", policy, "--repeats", "10000",
               "--no-cold", "--format", "json"]
    for k, cpu in enumerate((4.0, 6.0, 8.0)):  # from loading the compiled search into the timed loop
        process = subprocess.Popen(command, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, start_new_session=True)
        after(process, used(process, cpu), 0.0, limit=600)
        process.send_signal(signal.SIGINT if k % 2 else signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=120)
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert process.returncode == 130, f"{cpu} s: exit {process.returncode}: {stderr[-2000:]}"
        assert len(lines) == 1 and lines[0].startswith("error: interrupted") and not stdout.strip(), stderr


class Finalized:
    """An object whose finalizer is where the signal lands (as llvmlite's do, run by the collector)."""

    def __init__(self, ran: list[bool]) -> None:
        self.ran = ran

    def __del__(self) -> None:
        signal.raise_signal(signal.SIGTERM)
        for _ in range(1000):  # bytecode inside the finalizer: the handler raises here
            pass
        self.ran.append(True)


def test_a_signal_that_lands_in_a_finalizer_is_answered_after_it(capsys: pytest.CaptureFixture[str]) -> None:
    """Python swallows an exception raised in a finalizer ("Exception ignored"): the signal is then
    delivered again and raised outside it, and nothing is printed."""
    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    ran: list[bool] = []
    deleted = stopped = 0.0
    try:
        with pytest.raises(KeyboardInterrupt):
            obj = Finalized(ran)
            del obj
            deleted = time.monotonic()
            while time.monotonic() < deleted + 30:  # the code after it runs until the signal comes again
                stopped = time.monotonic()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    assert ran == [] and deleted > 0.0  # the finalizer stopped; the code after it ran, then stopped
    assert stopped < deleted + 10  # within moments (a millisecond, unloaded), not the loop's 30 s
    assert "Exception ignored" not in capsys.readouterr().err


def test_an_error_raised_while_a_signal_cuts_code_short_is_the_interruption(
        capsys: pytest.CaptureFixture[str]) -> None:
    """Code stopped midway by the signal can raise its own error instead of the KeyboardInterrupt
    (numba's compiler: "no compiled object yet"): the command answers it as the interruption,
    exit 130 and one line, not as an unexpected error."""
    import typer

    from cli.errors import user_errors

    interrupts.install()
    with pytest.raises(typer.Exit) as ended, user_errors():
        try:
            signal.raise_signal(signal.SIGTERM)
            for _ in range(1000):
                pass
        except KeyboardInterrupt:
            raise RuntimeError("no compiled object yet") from None  # as a library cut short would
    assert ended.value.exit_code == 130
    assert capsys.readouterr().err.startswith("error: interrupted")
    interrupts.install()  # no signal since: the same error is a bug, reported as such
    with pytest.raises(typer.Exit) as bug, user_errors():
        raise RuntimeError("no compiled object yet")
    assert bug.value.exit_code == 1 and "unexpected RuntimeError" in capsys.readouterr().err


@pytest.mark.parametrize(("where", "line", "printed"), [
    ("parse_args", "error: interrupted while starting: nothing was written; run the command again", False),
    ("invoke", "error: interrupted while exiting: the command had finished", True),
])
def test_a_signal_outside_the_command_itself_gets_its_one_line(
        monkeypatch: pytest.MonkeyPatch, where: str, line: str, printed: bool) -> None:
    """Typer answers a KeyboardInterrupt raised outside the command's code (while it parses the
    options, which imports pydantic for a second on first use, or once the command has returned)
    with a bare exit 130: the program still says one line, the right one."""
    from typer.core import TyperGroup
    from typer.testing import CliRunner

    from cli.errors import OneLineGroup
    from cli.main import app

    def signalled(self: OneLineGroup, *args: object) -> object:
        if where == "parse_args":
            signal.raise_signal(signal.SIGTERM)
        result = getattr(TyperGroup, where)(self, *args)
        signal.raise_signal(signal.SIGTERM)  # invoke: once the command has returned
        return result

    monkeypatch.setattr(OneLineGroup, where, signalled)
    result = CliRunner().invoke(app, ["config", "--format", "json"])
    assert result.exit_code == 130
    assert result.stderr.splitlines() == [line]
    assert bool(result.stdout.strip()) == printed  # the finished command's output is whole
    if printed:
        assert json.loads(result.stdout)["policy"]
