"""Errors reach the user as one line on stderr, never as a traceback.

Exit codes: 0 success; 1 the environment failed (a read-only or full disk, a killed worker, a
recording that did not reproduce); 2 the user's input is refused (a bad option or config value, a
damaged or foreign file, a run directory in use); 130 interrupted (Ctrl-C or SIGTERM: the run is
resumable). `INTERSECT_DEBUG=1` shows the traceback of an unexpected error instead of its one line.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import typer
from typer._click.exceptions import ClickException, NoArgsIsHelpError  # typer 0.29 vendors click
from typer.core import TyperGroup

from cli import startup
from intersect import interrupts
from intersect.config import ConfigError
from recordings.format.mcap_reader import RecordingError
from recordings.format.run import RunError

T = TypeVar("T")
USER_ERRORS: tuple[type[Exception], ...] = (ConfigError, RunError, RecordingError, KeyError, FileNotFoundError)
USER_EXIT, ENVIRONMENT_EXIT, INTERRUPTED_EXIT = 2, 1, 130


def say(message: str) -> None:
    """One line on stderr, whatever the message held (newlines would break the one-line promise)."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    startup.said()


def fail(message: str, code: int = USER_EXIT) -> None:
    say(message)
    raise typer.Exit(code=code)


def environment_message(err: OSError) -> str:
    """An OSError as one line: what failed, on which file, and the system's reason."""
    where = f"{err.filename}: " if err.filename else ""
    reason = err.strerror or str(err) or type(err).__name__
    return f"{where}{reason}"


def check_output_file(option: str, path: Path) -> None:
    """Refuse, before any work, an output file that cannot be written where it is asked for: a
    directory, or a path running through a regular file."""
    if path.is_dir():
        fail(f"{option} {path} is a directory: give a file path")
    for parent in path.parents:
        if parent.is_dir():
            return
        if parent.exists() or parent.is_symlink():
            fail(f"{option} {path}: {parent} is a file, not a directory: give a path in a directory")


@contextmanager
def user_errors() -> Iterator[None]:
    try:
        yield
        startup.command_finished()
    except USER_ERRORS as err:
        text = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
        fail(str(text))
    except BrokenProcessPool:
        fail("a worker process died (killed, or out of memory): the finished episodes are kept; "
             "finish with the same command and --resume", ENVIRONMENT_EXIT)
    except OSError as err:
        fail(environment_message(err), ENVIRONMENT_EXIT)
    except KeyboardInterrupt:
        fail(f"interrupted{startup.resume_hint()}", INTERRUPTED_EXIT)
    except (typer.Exit, typer.Abort, ClickException, SystemExit):
        raise
    except Exception as err:  # noqa: BLE001 - a bug: one line unless asked for the traceback
        if interrupts.cut_short(err):
            fail(f"interrupted{startup.resume_hint()}", INTERRUPTED_EXIT)
        if os.environ.get("INTERSECT_DEBUG"):
            raise
        fail(f"unexpected {type(err).__name__}: {err} (set INTERSECT_DEBUG=1 for the traceback)", ENVIRONMENT_EXIT)


@contextmanager
def interruptible() -> Iterator[None]:
    """Ctrl-C and SIGTERM alike raise KeyboardInterrupt for the command's life, never inside a
    compiled planner decision (`intersect.interrupts`): the command stops its workers and leaves a
    run that --resume finishes. Afterwards the program exits at once on a signal; the app run inside
    another process gets that process's handlers back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in interrupts.SIGNALS}
    interrupts.install(repeat=startup.repeat_handler())
    try:
        yield
    finally:
        if not startup.guard_exit():
            for signum, handler in previous.items():
                signal.signal(signum, handler)


def guarded(fn: Callable[..., T]) -> Callable[..., T]:
    @functools.wraps(fn)
    def wrapper(*args: object, **kwargs: object) -> T:
        with user_errors():
            return fn(*args, **kwargs)
        raise AssertionError("unreachable")

    return wrapper


class OneLineGroup(TyperGroup):
    """The app's command group: Click's usage errors (a wrong type, a missing argument, an unknown
    option) become one `error:` line and exit 2, instead of the usage box."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, **extra: Any) -> Any:
        startup.command_starts()
        try:
            with interruptible():
                code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except KeyboardInterrupt:  # after the command, before the handlers were swapped back
            code = INTERRUPTED_EXIT
        except NoArgsIsHelpError as err:
            err.show()  # no arguments at all: the help, as before
            code = err.exit_code
        except ClickException as err:
            command = f"{err.ctx.command_path}: " if getattr(err, "ctx", None) is not None else ""
            say(f"{command}{err.format_message()}")
            code = err.exit_code
        except typer.Abort:  # a prompt's Ctrl-C or end of input (a bare KeyboardInterrupt is Typer's exit 130)
            say(startup.interrupted_line())
            code = INTERRUPTED_EXIT
        unanswered = startup.unanswered_line() if code == INTERRUPTED_EXIT else None
        if unanswered is not None:
            say(unanswered)
        if not standalone_mode:
            return code
        startup.leave(code if isinstance(code, int) else 0)
