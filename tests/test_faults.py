"""Faults against the real CLI in subprocesses: a second writer, SIGTERM, a killed worker, a
read-only or full disk. Each ends in one `error:` line with its exit code and leaves a run that
`--resume` finishes (or nothing at all)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parent.parent
QUICK = ["--policy", "random", "--set", "world.warmup=2", "--set", "world.timeout=3", "--quiet", "--no-rrd"]
ENV = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONFAULTHANDLER": "1"}  # SIGABRT dumps every stack


def intersect(*args: str) -> list[str]:
    return [sys.executable, "-m", "cli.main", *args]


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(intersect(*args), cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout)


def start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(intersect(*args), cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def ended(process: subprocess.Popen[str], seconds: float = 60) -> str:
    """The process's stderr once it has exited; one still running after `seconds` is aborted and
    the test fails with the stack of each of its threads (the fault handler's dump)."""
    try:
        return process.communicate(timeout=seconds)[1]
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGABRT)
        stderr = process.communicate(timeout=30)[1]
        raise AssertionError(f"still running {seconds} s after the signal:\n{stderr[-6000:]}") from None


def wait_for(condition: Callable[[], bool], seconds: float = 120) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def finished(out: Path) -> list[Path]:
    return sorted((out / "episodes").glob("*.mcap"))


def one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in stderr, stderr
    return lines[0]


def test_a_second_writer_is_refused_naming_the_first_and_a_dead_ones_lock_is_stale(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["run", "--out", str(out), "--episodes", "5000", *QUICK]  # still running when the second comes
    first = start(*args)
    try:
        wait_for(lambda: len(finished(out)) >= 1)
        for extra in ([], ["--resume"]):  # the identical command, and a resume of the same run
            second = cli(*args, *extra)
            assert second.returncode == 2
            line = one_error_line(second.stderr)
            assert f"is in use by pid {first.pid}" in line and "one writer at a time" in line
        os.killpg(first.pid, signal.SIGKILL)  # dies holding the lock
        first.wait(30)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    assert json.loads((out / ".intersect.lock").read_text())["pid"] == first.pid  # its note stays behind
    before = len(finished(out))
    resumed = start(*args, "--resume")  # the dead process's lock does not hold it back
    wait_for(lambda: len(finished(out)) > before + 1)
    resumed.send_signal(signal.SIGTERM)
    stderr = ended(resumed)
    assert resumed.returncode == 130, stderr
    assert "interrupted" in one_error_line(stderr)
    assert not list((out / "episodes").glob("*.part"))


@pytest.mark.parametrize("gap", [0.0, 0.002, 0.01, 0.05, 0.2])
def test_two_signals_in_a_row_end_the_run_with_one_line(tmp_path: Path, gap: float) -> None:
    """A second Ctrl-C or SIGTERM while the run answers the first ends it at once: still one line,
    exit 130, and the episodes it finished are whole."""
    out = tmp_path / "run"
    args = ["run", "--out", str(out), "--episodes", "5000", *QUICK]
    process = start(*args)
    wait_for(lambda: len(finished(out)) >= 1)
    process.send_signal(signal.SIGTERM)
    time.sleep(gap)
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    stderr = ended(process)
    assert process.returncode == 130, stderr
    line = one_error_line(stderr)
    assert line.startswith("error: interrupted") and "--resume" in line, line
    assert cli("metrics", str(out)).returncode == 0  # every finished episode is whole


def test_a_second_sweep_on_the_same_directory_is_refused(tmp_path: Path) -> None:
    experiment = tmp_path / "exp.toml"
    # 5000 episodes: the first sweep must still hold its point when the two refusals are tried,
    # however slowly a loaded machine starts their interpreters
    experiment.write_text('name = "two"\nseed = 2\nepisodes = 5000\n[base]\npolicy = "random"\n'
                          '"world.warmup" = 2.0\n"world.timeout" = 3.0\n')
    out = tmp_path / "sweep"
    first = start("sweep", str(experiment), "--out", str(out), "--workers", "1", "--quiet")
    try:
        wait_for(lambda: len(finished(out / "base")) >= 1)
        second = cli("sweep", str(experiment), "--out", str(out), "--workers", "1", "--quiet", "--resume")
        assert second.returncode == 2 and f"in use by pid {first.pid}" in one_error_line(second.stderr)
        point = cli("run", "--out", str(out / "base"), "--episodes", "5000", "--resume", *QUICK)
        assert point.returncode == 2 and f"in use by pid {first.pid}" in one_error_line(point.stderr)
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(30)


def workers_of(process: subprocess.Popen[str]) -> list[psutil.Process]:
    """The run's pool workers (multiprocessing's spawned children, not its resource tracker); a
    child that exits while it is being looked at (a zombie, or gone) is not a worker."""
    return [p for p in psutil.Process(process.pid).children(recursive=True) if _is_worker(p)]


def _is_worker(child: psutil.Process) -> bool:
    try:
        return any("spawn_main" in part for part in child.cmdline())
    except (psutil.ZombieProcess, psutil.NoSuchProcess):
        return False


def test_sigterm_stops_the_workers_and_leaves_a_resumable_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["run", "--out", str(out), "--episodes", "40", "--workers", "2", *QUICK]
    process = start(*args)
    wait_for(lambda: len(finished(out)) >= 2)
    workers = workers_of(process)
    assert len(workers) >= 2
    process.send_signal(signal.SIGTERM)  # to the parent only, as `kill PID` does
    stderr = ended(process)
    assert process.returncode == 130, stderr
    assert "interrupted" in one_error_line(stderr) and "--resume" in stderr
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"workers still running after SIGTERM: {alive}"
    done = len(finished(out))
    assert 2 <= done < 40 and not list((out / "episodes").glob("*.part"))
    resumed = cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert len(finished(out)) == 40


def test_a_killed_worker_is_one_line_and_the_run_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["run", "--out", str(out), "--episodes", "40", "--workers", "2", *QUICK]
    process = start(*args)
    wait_for(lambda: len(finished(out)) >= 1)
    workers_of(process)[0].kill()  # as the kernel's out-of-memory killer would
    stderr = ended(process)
    assert process.returncode == 1, stderr
    assert "a worker process died" in one_error_line(stderr)
    assert not [p for p in psutil.process_iter(["ppid"]) if p.info["ppid"] == process.pid]
    resumed = cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert len(finished(out)) == 40


def test_a_read_only_disk_is_one_line_exit_1(small_disk: Callable[[str], Path]) -> None:
    disk = small_disk("ro,size=1m")
    result = cli("run", "--out", str(disk / "run"), "--episodes", "1", *QUICK)
    assert result.returncode == 1
    assert "Read-only file system" in one_error_line(result.stderr)
    assert not (disk / "run").exists()


def test_a_full_disk_is_one_line_exit_1_and_leaves_nothing_half_written(small_disk: Callable[[str], Path]) -> None:
    tiny = small_disk("size=4k")  # not even the manifest fits
    result = cli("run", "--out", str(tiny / "run"), "--episodes", "1", *QUICK)
    assert result.returncode == 1
    assert "No space left on device" in one_error_line(result.stderr)
    assert list(tiny.iterdir()) == []  # no run directory, no temporary manifest
    small = small_disk("size=64k")  # the manifest fits, the episodes do not
    out = small / "run"
    result = cli("run", "--out", str(out), "--episodes", "5", *QUICK)
    assert result.returncode == 1
    assert "No space left on device" in one_error_line(result.stderr)
    assert not list(out.rglob("*.part")) and not list(out.rglob(".manifest.json.*"))
    assert (out / "manifest.json").exists()  # a run that --resume finishes on a bigger disk


def sleep_then_return(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_stopping_a_pool_leaves_no_thread_for_the_exit_hook_to_wake() -> None:
    """The CI failure of stop 16: Python 3.11's exit hook wrote to the wakeup pipe of a manager
    thread that was still closing it ("Bad file descriptor" after the one error line)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from recordings.runner.local import stop_pool

    pool = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"))
    futures = [pool.submit(sleep_then_return, 30.0) for _ in range(4)]
    wait_for(lambda: len(getattr(pool, "_processes", {})) == 2, seconds=60)
    manager = pool._executor_manager_thread  # type: ignore[attr-defined]
    wakeup = pool._executor_manager_thread_wakeup  # type: ignore[attr-defined]
    stop_pool(pool)
    assert not manager.is_alive() and wakeup._closed
    assert all(f.done() for f in futures)


def test_the_start_up_line_names_the_run_or_sweep_to_resume(tmp_path: Path) -> None:
    from cli.startup import resumable_run

    run, sweep = tmp_path / "run", tmp_path / "sweep"
    (run).mkdir()
    (sweep / "policy=ttc").mkdir(parents=True)
    experiment = tmp_path / "exp.toml"
    experiment.write_text('name = "named"\nseed = 1\nepisodes = 2\n[base]\npolicy = "ttc"\n')
    assert resumable_run(["run", "--out", str(run)]) is None  # no manifest yet
    assert resumable_run(["sweep", str(experiment), "--out", str(sweep)]) is None
    (run / "manifest.json").write_text("{}")
    (sweep / "policy=ttc" / "manifest.json").write_text("{}")
    assert resumable_run(["run", f"--out={run}"]) == str(run)
    assert resumable_run(["sweep", str(experiment), "--out", str(sweep)]) == str(sweep)
    assert resumable_run(["sweep", str(experiment)]) is None  # runs/named does not exist here
    assert resumable_run(["metrics", str(run)]) is None
