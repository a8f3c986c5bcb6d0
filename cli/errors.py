"""Bad input -> one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import typer

from intersect.config import ConfigError
from recordings.mcap_reader import RecordingError
from recordings.run import RunError

T = TypeVar("T")
USER_ERRORS: tuple[type[Exception], ...] = (ConfigError, RunError, RecordingError, KeyError, FileNotFoundError)


def fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise typer.Exit(code=2)


@contextmanager
def user_errors() -> Iterator[None]:
    try:
        yield
    except USER_ERRORS as err:
        text = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
        fail(str(text))


def guarded(fn: Callable[..., T]) -> Callable[..., T]:
    import functools

    @functools.wraps(fn)
    def wrapper(*args: object, **kwargs: object) -> T:
        with user_errors():
            return fn(*args, **kwargs)
        raise AssertionError("unreachable")

    return wrapper
