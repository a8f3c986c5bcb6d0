"""Open an episode's .rrd in the Rerun viewer, or render it headless to a PNG (software Vulkan).

Headless: the viewer binary from the `rerun_cli` package is started directly (the `rerun` console
script is a Python shim whose child would outlive a kill), with `WGPU_BACKEND=vulkan` so Mesa's
lavapipe renders without a GPU; it is driven over gRPC with `rerun.experimental.ViewerClient`.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from recordings.format.mcap_reader import RecordingError
from recordings.rerun.binary import ViewerError, viewer_binary

VULKAN_PACKAGES = ("mesa-vulkan-drivers", "libvulkan1")
LOAD_TIMEOUT = 60.0  # s


@dataclass(frozen=True)
class Screenshot:
    png: bytes
    view_reports: dict[str, list[str]]  # view name -> its warnings and errors (empty when fine)
    at: float  # s of simulation time shown


def rrd_for(episode: str | Path) -> Path:
    """The .rrd of an episode given as its .rrd, its .mcap, or its path without suffix; for an
    episode recorded without one (`--no-rrd`), rebuilt from its .mcap into the user's cache."""
    path = Path(episode)
    candidates = [path] if path.suffix == ".rrd" else [path.with_suffix(".rrd"), Path(f"{path}.rrd")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    for mcap in ([] if path.suffix == ".rrd" else [path.with_suffix(".mcap"), Path(f"{path}.mcap")]):
        if mcap.is_file():
            from recordings.rerun.rebuild import rebuilt_rrd

            return rebuilt_rrd(mcap)
    raise RecordingError(f"{path}: no recording of this episode (neither .rrd nor .mcap): give an episode file "
                         "of a run directory")


def vulkan_missing() -> str | None:
    """Why headless rendering cannot work here (a sentence), or None when it should."""
    icds = Path("/usr/share/vulkan/icd.d")
    if not any(icds.glob("lvp_icd*.json")) and not any(icds.glob("*.json")):
        return (f"no Vulkan driver found in {icds}: install {' '.join(VULKAN_PACKAGES)} "
                "(apt-get install -y mesa-vulkan-drivers libvulkan1)")
    if shutil.which("ldconfig") and b"libvulkan.so.1" not in subprocess.run(
            ["ldconfig", "-p"], capture_output=True, check=False).stdout:
        return "libvulkan.so.1 is not installed: apt-get install -y libvulkan1"
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _viewer_env() -> dict[str, str]:
    env = dict(os.environ, WGPU_BACKEND="vulkan")
    env.setdefault("XDG_CONFIG_HOME", "/tmp/intersect-viewer-config")  # no analytics notice
    return env


def _connect(port: int, process: subprocess.Popen[bytes], kind: str = "headless viewer"):  # noqa: ANN202
    from rerun.experimental import ViewerClient

    deadline = time.monotonic() + 30.0
    while True:
        if process.poll() is not None:
            raise ViewerError(f"the {kind} exited with code {process.returncode} before answering (no display?)")
        try:
            client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            client.get_state()
            return client
        except Exception as err:  # noqa: BLE001 - not up yet: retry until the deadline
            if time.monotonic() > deadline:
                raise ViewerError(f"the {kind} did not answer on port {port}: {err}") from None
            time.sleep(0.2)


def _wait_loaded(client, rrd: Path) -> None:  # noqa: ANN001 - experimental type
    deadline = time.monotonic() + LOAD_TIMEOUT
    while True:
        state = client.get_state()
        if not state.loading and state.recordings and state.views:
            return
        if time.monotonic() > deadline:
            raise ViewerError(f"the viewer did not finish loading {rrd} in {LOAD_TIMEOUT:g} s")
        time.sleep(0.1)


TOAST_SECONDS = 3.0  # s after the viewer starts: its start-up notification is gone by then


@contextmanager
def headless_viewer(size: str = "1600x900") -> Iterator[Any]:
    """A headless viewer on 127.0.0.1 (software Vulkan) and its client; stopped on exit."""
    reason = vulkan_missing()
    if reason:
        raise ViewerError(reason)
    port = free_port()
    process = subprocess.Popen(
        [str(viewer_binary()), "--headless", "--bind", "127.0.0.1", "--port", str(port),
         "--hide-welcome-screen", "--window-size", size],
        env=_viewer_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield _connect(port, process)
    finally:
        _stop(process)


def settle(client: Any, started: float, seconds: float = TOAST_SECONDS) -> None:
    """Let notification toasts expire before a screenshot: the viewer only ages them while it paints,
    so paint small throwaway frames until `seconds` have passed since `started`."""
    client.take_screenshot(max_size=160)
    while time.monotonic() - started < seconds:
        time.sleep(0.25)
        client.take_screenshot(max_size=160)


def view_reports(client: Any) -> dict[str, list[str]]:
    return {v.name: [f"{r.severity}: {r.summary}" for r in v.reports] for v in client.get_state().views}


def screenshot(episode: str | Path, at: float, size: str = "1600x900", ghost: str | Path | None = None) -> Screenshot:
    """Render the episode at `at` seconds of simulation time in a headless viewer (with `ghost`:
    the second episode's ego drawn in the first's scene, recordings.rerun.ghost)."""
    rrd = viewable_rrd(episode, ghost)
    with headless_viewer(size) as client:
        started = time.monotonic()
        client.open(str(rrd))
        _wait_loaded(client, rrd)
        client.set_time("sim_time", duration=float(at), play_state="paused")
        settle(client, started)  # also: the first frame after a time change can still show the old time
        png = client.take_screenshot()
        return Screenshot(png, view_reports(client), at)


def screenshot_url(url: str, size: str = "1600x900", settle_seconds: float = 6.0,
                   previews: bool = True) -> tuple[bytes, int]:
    """Render a catalog location (a dataset's segment table, with its `previews` loaded) headless;
    the PNG and how many recordings the viewer had loaded from the server (the previews' episodes).
    Without previews the table loads no recording: waiting for one would only run out the timeout."""
    with headless_viewer(size) as client:
        started = time.monotonic()
        client.open(url)
        deadline = started + LOAD_TIMEOUT
        while not table_ready(client.get_state(), previews):
            if time.monotonic() > deadline:
                raise ViewerError(f"the viewer did not finish loading {url} in {LOAD_TIMEOUT:g} s")
            time.sleep(0.2)
        settle(client, started, settle_seconds)
        png = client.take_screenshot()
        return png, len(client.get_state().recordings)


def table_ready(state: Any, previews: bool) -> bool:
    """The segment table has arrived: nothing left loading, and with previews their first episodes."""
    return not state.loading and (bool(state.recordings) or not previews)


def viewable_rrd(episode: str | Path, ghost: str | Path | None = None) -> Path:
    """The .rrd the viewer opens, checked first: a damaged file is refused, naming it, before any
    viewer starts (the viewer itself would only wait for it)."""
    from recordings.rerun.rrd_reader import damage, verify_rrd

    rrd = rrd_for(episode)
    if (problem := damage(rrd)) is not None:
        raise RecordingError(f"{rrd}: damaged Rerun recording ({problem}): re-record the episode, or delete the "
                             ".rrd to view it rebuilt from its .mcap")
    verify_rrd(rrd)
    return (rrd if ghost is None else ghost_rrd_for(episode, ghost, rrd)).resolve()


def ghost_rrd_for(episode: str | Path, ghost: str | Path, rrd: Path | None = None) -> Path:
    """A's .rrd (given, or found) with B's ego as a ghost; A's .mcap is the one beside the episode
    given, also when its .rrd was rebuilt into the cache (a --no-rrd run)."""
    from recordings.rerun.ghost import ghost_rrd, mcap_of

    return ghost_rrd(rrd_for(episode) if rrd is None else rrd, ghost, mcap_of(episode))


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


LOOPBACK = "127.0.0.1"
ALL_INTERFACES = "0.0.0.0"


def viewer_command(port: int, host: str = LOOPBACK, headless: bool = False) -> list[str]:
    """The viewer's command line: its server listens on `host` only (rerun's own default is every
    interface)."""
    return [str(viewer_binary()), "--bind", host, "--port", str(port), "--hide-welcome-screen",
            "--memory-limit", "75%", *(["--headless"] if headless else [])]


def spawn_viewer(host: str = LOOPBACK, headless: bool = False) -> tuple[Any, subprocess.Popen[bytes]]:
    """A viewer whose server listens on `host` only (rerun's own `ViewerClient.spawn` binds
    0.0.0.0), in a session of its own so that it outlives the command, and its client."""
    port = free_port()
    process = subprocess.Popen(viewer_command(port, host, headless), env={**_viewer_env(), "RERUN_APP_ONLY": "true"},
                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    return _connect(port, process, "viewer"), process


def open_viewer(episode: str | Path, at: float | None = None, host: str = LOOPBACK,
                headless: bool = False, ghost: str | Path | None = None) -> int:
    """Open the episode (with `ghost`'s ego riding along, if given) in a Rerun viewer (a window;
    `headless` for tests) whose server listens on `host` only, at `at` seconds if given; returns
    the viewer's pid. The viewer runs on after this process exits, as `rerun FILE` does."""
    rrd = viewable_rrd(episode, ghost)
    client, process = spawn_viewer(host, headless)
    try:
        client.open(str(rrd))
        if at is not None:
            _wait_loaded(client, rrd)
            client.set_time("sim_time", duration=float(at), play_state="paused")
    except Exception as err:  # noqa: BLE001 - no display, no GPU: say so in one line
        _stop(process)
        raise ViewerError(f"could not open the viewer ({err}); without a screen use --screenshot OUT.png") from None
    return process.pid


def open_url(url: str, host: str = LOOPBACK) -> None:
    """Open a catalog location in a windowed viewer."""
    try:
        client, _ = spawn_viewer(host)
        client.open(url)
    except ViewerError:
        raise
    except Exception as err:  # noqa: BLE001 - no display, no GPU: say so in one line
        raise ViewerError(f"could not open the viewer ({err}); without a screen use --screenshot OUT.png") from None
