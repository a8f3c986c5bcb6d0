"""Ctrl-C and SIGTERM before the command runs and after it has finished: one line, exit 130.

The package's first statement (cli/__init__.py) holds both signals back; `guard_startup` then
installs a handler that ends the process at once with one line (while the modules load nothing has
been written) and lets them through: a signal that came in between is answered by it. While a
command runs, `intersect.interrupts` turns a signal into a KeyboardInterrupt, deferred out of
compiled planner code, that the command answers; a second signal while it answers the first ends
the program at once (`repeated`), and no signal adds a line to one the command has written. Typer
answers a KeyboardInterrupt outside the command's code (while it parses the options, or as the
command's context closes) with a bare exit 130; the command group then says the line
(`unanswered_line`). Once it has finished, `leave` ends the program:
the interpreter's exit hooks run, then the process exits without the interpreter's own teardown,
which first resets both handlers to the system's defaults (a signal in the seconds it then takes,
freeing every module, would end the process silently) and which ends a process whose
KeyboardInterrupt it counts as unhandled by killing it with SIGINT, after the command's line. Only
the program itself (the `intersect` script, `python -m cli.main`) does this: the app run inside
another process (a test's CliRunner) keeps that process's handlers.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable
from types import FrameType

INTERRUPTED_EXIT = 130
SIGNALS = (signal.SIGINT, signal.SIGTERM)
RUN_DIR_DEFAULT = "runs/latest"  # `intersect run --out`'s default


class _Program:
    active = False  # this process is the `intersect` program
    said = False  # the command has written its error line: a later signal ends the program without another
    finished = False  # the command's own code has returned


def is_program() -> bool:
    """Whether this process is the `intersect` program: `python -m cli.main`, or the `intersect`
    console script importing cli.main."""
    argv = getattr(sys, "orig_argv", [])
    as_module = any(a == "-m" and b == "cli.main" for a, b in zip(argv, argv[1:], strict=False))
    script = getattr(sys.modules.get("__main__"), "__file__", None) or ""
    return as_module or os.path.basename(script) == "intersect"


def _write_line(message: str) -> None:
    """The one line, written past Python's stderr buffer (the signal may have come in the middle of
    a write to it)."""
    for stream in (sys.stdout, sys.stderr):  # what the command printed comes first
        try:
            stream.flush()
        except (OSError, ValueError, RuntimeError):
            pass
    try:
        os.write(2, f"error: {message}\n".encode(errors="replace"))
    except OSError:
        pass


def _option(argv: list[str], name: str) -> str | None:
    """The value of `--name VALUE` or `--name=VALUE` on a command line (the last one given)."""
    value = None
    for k, arg in enumerate(argv):
        if arg == name and k + 1 < len(argv):
            value = argv[k + 1]
        elif arg.startswith(f"{name}="):
            value = arg.removeprefix(f"{name}=")
    return value


def _sweep_dir(argv: list[str]) -> str | None:
    """An `intersect sweep FILE` command line's sweep directory: --out, else runs/<the file's name>."""
    out = _option(argv, "--out")
    if out is not None:
        return out
    files = [a for a in argv[1:] if a.endswith(".toml")]
    try:
        import tomllib

        with open(files[0], "rb") as f:
            name = tomllib.load(f).get("name")
    except (IndexError, OSError, ValueError):
        return None
    return os.path.join("runs", name) if isinstance(name, str) and name else None


def resumable_run(argv: list[str]) -> str | None:
    """The directory of an `intersect run` or `intersect sweep` command line when it holds a run (a
    manifest), or a sweep (a point's manifest), that `--resume` finishes; None for any other command."""
    if argv[:1] == ["run"]:
        out = _option(argv, "--out") or RUN_DIR_DEFAULT
        return out if os.path.exists(os.path.join(out, "manifest.json")) else None
    if argv[:1] == ["sweep"]:
        out = _sweep_dir(argv)
        if out is None or not os.path.isdir(out):
            return None
        with os.scandir(out) as points:
            held = any(p.is_dir() and os.path.exists(os.path.join(p.path, "manifest.json")) for p in points)
        return out if held else None
    return None


def resume_hint() -> str:
    """The end of an interrupted line that names --resume when this command line's run or sweep
    directory holds one to finish; empty otherwise."""
    run = resumable_run(sys.argv[1:])
    what = "a sweep" if sys.argv[1:2] == ["sweep"] else "a run"
    return "" if run is None else f"; {run} holds {what}: finish it with the same command and --resume"


def interrupted_line() -> str:
    """What to say when a signal stops the program before its command could answer it."""
    return f"interrupted while starting: nothing was written{resume_hint() or '; run the command again'}"


def said() -> None:
    """The command has written its `error:` line (cli.errors.say): whatever signal comes later ends
    the program without a second one."""
    _Program.said = True


def command_starts() -> None:
    """A command line is about to be parsed: nothing said, nothing finished (the app may run many
    command lines inside one process: a test's CliRunner)."""
    _Program.said = _Program.finished = False


def command_finished() -> None:
    """The command's own code has returned: an interruption from now on comes after its work."""
    _Program.finished = True


def unanswered_line() -> str | None:
    """The line for an interruption nobody has answered yet (Typer turns a KeyboardInterrupt outside
    the command, while it parses the options or closes its context, into a bare exit 130); None once
    the command has written its line."""
    if _Program.said:
        return None
    return "interrupted while exiting: the command had finished" if _Program.finished else interrupted_line()


def _exit_now(message: str) -> None:
    if not _Program.said:
        _write_line(message)
    os._exit(INTERRUPTED_EXIT)


def repeated() -> None:
    """A second signal while the command still answers the first: the program ends now (the partial
    files the command was removing are ones --resume removes too), with its one line."""
    _exit_now(f"interrupted{resume_hint()}")


def repeat_handler() -> Callable[[], None] | None:
    """What a second signal does during a command: in the program, end it (`repeated`); elsewhere
    (the app inside another process) the same as the first."""
    return repeated if _Program.active else None


def _while_starting(signum: int, frame: FrameType | None) -> None:
    _exit_now(interrupted_line())


def _while_leaving(signum: int, frame: FrameType | None) -> None:
    _exit_now("interrupted while exiting: the command had finished")


def guard_startup() -> None:
    """Called by the package's first lines, with both signals held back: in the program, a signal
    from now on ends it with one line; then the signals are let through (in any process)."""
    if is_program():
        _Program.active = True
        for signum in SIGNALS:
            signal.signal(signum, _while_starting)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)


def guard_exit() -> bool:
    """Called once the command has returned: in the program, a signal from now on ends it at once
    (True); elsewhere nothing is done (False)."""
    if not _Program.active:
        return False
    for signum in SIGNALS:
        signal.signal(signum, _while_leaving)
    return True


def leave(code: int) -> None:
    """End the program with the command's exit code: non-daemon threads are joined and the exit
    hooks run (as a multiprocessing child does before its `os._exit`), the standard streams are
    flushed, and the process ends. Elsewhere (the app inside another process) a SystemExit."""
    if not _Program.active:
        sys.exit(code)
    import atexit
    import threading

    guard_exit()
    threading._shutdown()  # type: ignore[attr-defined]  # what the interpreter's exit runs first
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            code = code or 120  # as the interpreter does when it cannot flush the output
    os._exit(code)
