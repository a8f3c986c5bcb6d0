"""Nothing listens beyond 127.0.0.1: the windowed viewer's server and the local Ray cluster of a
sweep, their listening sockets listed from the running processes (psutil reads /proc)."""

from __future__ import annotations

import ipaddress
import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from recordings.rerun.viewer import open_viewer, vulkan_missing

ROOT = Path(__file__).resolve().parent.parent


def listening(pid: int) -> set[tuple[str, str, int]]:
    """(process name, address, port) of every TCP socket listening in the process or its descendants."""
    try:
        top = psutil.Process(pid)
        processes = [top, *top.children(recursive=True)]
    except psutil.NoSuchProcess:
        return set()
    found = set()
    for process in processes:
        try:
            for conn in process.net_connections(kind="inet"):
                if conn.status == psutil.CONN_LISTEN:
                    found.add((process.name(), conn.laddr.ip, conn.laddr.port))
        except psutil.Error:
            continue
    return found


def loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def test_listening_sockets_are_classified() -> None:
    assert loopback("127.0.0.1") and loopback("::1") and loopback("::ffff:127.0.0.1")
    assert not loopback("0.0.0.0") and not loopback("::") and not loopback("192.0.2.2")


@pytest.mark.skipif(vulkan_missing() is not None, reason=str(vulkan_missing()))
def test_the_viewer_listens_on_loopback_only(ttc_run: Path) -> None:
    episode = sorted((ttc_run / "episodes").glob("*.rrd"))[0]
    pid = open_viewer(episode, headless=True)  # the windowed viewer's command line, without a window
    try:
        sockets = listening(pid)
        assert sockets, "the viewer should be serving"
        assert all(loopback(address) for _, address, _ in sockets), sockets
    finally:
        psutil.Process(pid).kill()
        psutil.Process(pid).wait(10)


def test_a_ray_sweep_listens_on_loopback_only(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    experiment = tmp_path / "exp.toml"
    experiment.write_text('name = "net"\nseed = 1\nepisodes = 6\n[base]\npolicy = "random"\n'
                          '"world.warmup" = 1.0\n"world.timeout" = 4.0\n')
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    process = subprocess.Popen([sys.executable, "-m", "cli.main", "sweep", str(experiment), "--out",
                                str(tmp_path / "out"), "--backend", "ray", "--workers", "1", "--quiet"],
                               cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: set[tuple[str, str, int]] = set()
    deadline = time.monotonic() + 240
    while process.poll() is None and time.monotonic() < deadline:
        seen |= listening(process.pid)
        time.sleep(0.3)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 0, stderr
    assert {name for name, _, _ in seen} >= {"gcs_server", "raylet"}, seen  # the cluster was seen serving
    assert all(loopback(address) for _, address, _ in seen), sorted(seen)
    assert len(list((tmp_path / "out" / "base" / "episodes").glob("*.mcap"))) == 6
