from __future__ import annotations

import os
import warnings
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
