"""The checkout a run's manifest names: its commit and whether its files differed, or null when the
code is not a git checkout's; `intersect report` shows it beside each run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def test_the_manifest_names_the_checkout_that_made_the_run(ttc_run: Path) -> None:
    source = json.loads((ttc_run / "manifest.json").read_text())["source"]
    assert source == {"commit": git("rev-parse", "HEAD"),
                      "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}


def test_code_outside_a_checkout_names_none(tmp_path: Path) -> None:
    shutil.copy(ROOT / "recordings" / "format" / "provenance.py", tmp_path / "provenance.py")
    probe = "import json, provenance; print(json.dumps(provenance.source_checkout()))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}",
                              "GIT_CEILING_DIRECTORIES": str(tmp_path.parent)})
    assert json.loads(out.stdout) is None


def test_the_report_shows_each_runs_checkout(ttc_run: Path) -> None:
    import polars as pl

    from analysis.cache import episodes
    from analysis.report import runs_section
    from recordings.format.provenance import source_text

    frame = episodes([ttc_run]).with_columns(pl.lit(str(ttc_run)).alias("_run"))
    header, _, row = runs_section([ttc_run], frame)[2:5]
    assert header.endswith("| code |")
    commit = git("rev-parse", "HEAD")
    assert row.endswith(f"| {source_text(json.loads((ttc_run / 'manifest.json').read_text())['source'])} |")
    assert commit[:12] in row
