"""One writer per run directory (and per sweep directory): an exclusive `flock` on DIR/.intersect.lock,
held for the writer's whole life.

The kernel releases a `flock` when its holder exits, however it exits (kill -9 included), so a
lock left by a dead process is stale by construction: the next writer takes it. The file itself
stays (removing lock files races with the next writer) and says who holds, or last held, the lock:
pid, host, command and start time, which the refusal of a second writer quotes.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from types import TracebackType
from typing import Any

from recordings.format.run import RunError

LOCK_FILE = ".intersect.lock"


class DirectoryInUse(RunError):
    """Another live process holds the directory's lock; the message names it."""


def holder_text(info: dict[str, Any]) -> str:
    if not info:
        return "another process"
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(info.get("started_at", 0))))
    return (f"pid {info.get('pid', '?')} on {info.get('host', '?')} ({info.get('command', '?')}, "
            f"since {started})")


class DirectoryLock:
    """`with DirectoryLock(root):` - the directory must exist; raises DirectoryInUse if held."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.path = self.root / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> DirectoryLock:
        fd = open_lock_file(self.path, os.O_RDWR | os.O_CREAT)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            info = self._read(fd)
            os.close(fd)
            raise DirectoryInUse(in_use_message(self.root, info)) from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        self._write(fd)
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()

    @staticmethod
    def _read(fd: int) -> dict[str, Any]:
        try:
            data = json.loads(os.pread(fd, 65536, 0) or b"{}")
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    @staticmethod
    def _write(fd: int) -> None:
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(sys.argv)[:500],
                "started_at": time.time()}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode(), 0)
        except OSError:
            pass  # a full disk: the lock holds all the same, only its note of the holder is missing


def open_lock_file(path: Path, flags: int) -> int:
    """The lock file's descriptor, never through a symbolic link (one planted there would have the
    writer truncate and overwrite the file it points to): RunError naming it instead."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise RunError(f"{path} is a symbolic link, not a lock file: remove the link and run again") from None
        raise


def in_use(root: Path) -> None:
    """DirectoryInUse when a live process holds the directory's lock (reads only: a refusal
    names the holder without writing anything)."""
    info = holder(root)
    if info is not None:
        raise DirectoryInUse(in_use_message(Path(root), info))


def in_use_message(root: Path, info: dict[str, Any]) -> str:
    return f"{root} is in use by {holder_text(info)}: wait for it to finish or stop it; one writer at a time"


def holder(root: Path) -> dict[str, Any] | None:
    """Who holds the directory's lock now (None when nobody does)."""
    try:
        fd = open_lock_file(Path(root) / LOCK_FILE, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return DirectoryLock._read(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def missing_parents(root: Path) -> list[Path]:
    """The directories `root.mkdir(parents=True)` would create, outermost first; RunError when the
    path runs through a regular file."""
    root = Path(root)
    missing: list[Path] = []
    for path in [root, *root.parents]:
        if path.is_dir():
            break
        if path.exists() or path.is_symlink():
            what = "--out" if path == root else f"--out {root}:"
            raise RunError(f"{what} {path} is a file, not a directory: give a directory path")
        missing.append(path)
    return missing[::-1]


@contextmanager
def exclusive(root: Path) -> Iterator[DirectoryLock]:
    """The directory, made if missing and locked for the body's life. If this call made it and the
    body wrote nothing into it (refused, or failed before its first file), it is removed again."""
    root = Path(root)
    created = missing_parents(root)
    root.mkdir(parents=True, exist_ok=True)
    lock = DirectoryLock(root)
    try:
        lock.acquire()
        yield lock
    finally:
        lock.release()
        if created:
            _remove_unused(root, created)


def _remove_unused(root: Path, created: list[Path]) -> None:
    with suppress(OSError):
        (root / "episodes").rmdir()  # only when empty
    with suppress(OSError):
        if os.listdir(root) == [LOCK_FILE]:
            (root / LOCK_FILE).unlink()
    for path in reversed(created):
        with suppress(OSError):
            path.rmdir()
