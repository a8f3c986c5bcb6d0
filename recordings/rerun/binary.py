"""The viewer executable, which both the viewer and `rerun rrd verify` (rrd_reader) run."""

from __future__ import annotations

from pathlib import Path


class ViewerError(Exception):
    """The viewer could not be started or did not answer; the message says why."""


def viewer_binary() -> Path:
    """The real viewer executable shipped in rerun-sdk's `rerun_cli` package."""
    from recordings.rerun.private_api import viewer_binary_path  # loads rerun: only when a viewer is run

    binary = viewer_binary_path()
    if not binary.is_file():
        raise ViewerError(f"the rerun viewer binary is missing ({binary}): reinstall rerun-sdk")
    return binary
