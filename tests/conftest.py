from __future__ import annotations

import os
import subprocess
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

warnings.filterwarnings("ignore", message=".*pyarrow.*")
os.environ.setdefault("XDG_CONFIG_HOME", "/tmp/intersect-test-config")  # rerun's analytics notice


@pytest.fixture(scope="session")
def ttc_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small real run of the TTC policy, shared by tests that only read it."""
    from intersect.config import EpisodeConfig
    from recordings.format.run import RunDirectory
    from recordings.runner.local import run_batch

    root = tmp_path_factory.mktemp("ttc-run")
    config = EpisodeConfig(scenario="right", policy="ttc").validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=7, episodes=3))
    return root


@pytest.fixture(scope="session")
def random_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared TTC run's traffic (seed 7, 2 of its 3 episodes) under the random policy, recorded
    without .rrd (the viewer commands rebuild them)."""
    from intersect.config import EpisodeConfig
    from recordings.format.run import RunDirectory
    from recordings.runner.local import run_batch

    root = tmp_path_factory.mktemp("random-run")
    config = EpisodeConfig(scenario="right", policy="random").validate()
    run_batch(config, root, RunDirectory(root).create(config, run_seed=7, episodes=2, rrd=False), rrd=False)
    return root


def _mount(target: Path, options: str) -> bool:
    target.mkdir(parents=True, exist_ok=True)
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True,
                              timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Callable[[str], Path]]:
    """Mount a tmpfs of the given options (a size, or ro) under tmp_path; skipped where mount is not
    permitted (not root, or no CAP_SYS_ADMIN)."""
    mounted: list[Path] = []

    def mount(options: str) -> Path:
        target = tmp_path / f"disk{len(mounted)}"
        if not _mount(target, options):
            pytest.skip("cannot mount a tmpfs here (needs root): the read-only and full-disk cases need one")
        mounted.append(target)
        return target

    yield mount
    for target in reversed(mounted):
        subprocess.run(["umount", "-l", str(target)], capture_output=True, timeout=30)
