"""Rerun's private API is called from recordings/rerun/private_api.py alone, which is pinned to the
rerun release it was written for; its shortcuts send what the public API sends."""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import rerun as rr
from polars.testing import assert_frame_equal

from recordings.rerun import private_api
from recordings.rerun.buffer import time_columns

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("intersect", "recordings", "analysis", "cli", "scripts", "tests")
PRIVATE_API = ROOT / "recordings" / "rerun" / "private_api.py"
PRIVATE_MODULES = ("rerun_bindings", "rerun_cli", "rerun.bindings", "rerun.recording_stream")
PRIVATE_NAMES = {"bindings", "_from_native", "_log_to_stream", "build_column_args", "send_arrow_chunk", "to_native",
                 "flush_and_cleanup_orphaned_recordings"}


def _private_module(name: str) -> bool:
    parts = name.split(".")
    return (name in PRIVATE_MODULES or any(name.startswith(f"{m}.") for m in PRIVATE_MODULES)
            or (parts[0] == "rerun" and any(p.startswith("_") and not p.startswith("__") for p in parts)))


def _rerun_chain(node: ast.Attribute) -> list[str] | None:
    """`rr.a.b` as ["rr", "a", "b"] when the chain starts at the name rr or rerun, else None."""
    parts = [node.attr]
    while isinstance(node.value, ast.Attribute):
        node = node.value
        parts.append(node.attr)
    return [node.value.id, *parts[::-1]] if isinstance(node.value, ast.Name) and node.value.id in ("rr", "rerun") \
        else None


def private_calls(path: Path) -> list[str]:
    """Every use of Rerun's private API in a source file's code (docstrings and comments aside):
    imports of its private modules, its private names, and `rr.<...>._name` chains."""
    hits = []
    for node in ast.walk(ast.parse(path.read_text())):
        found = None
        if isinstance(node, ast.Import):
            found = next((a.name for a in node.names if _private_module(a.name)), None)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [a.name for a in node.names]
            if _private_module(node.module) or (node.module == "rerun" and PRIVATE_NAMES & set(names)):
                found = f"from {node.module} import {', '.join(names)}"
        elif isinstance(node, ast.Attribute):
            chain = _rerun_chain(node)
            if node.attr in PRIVATE_NAMES or (chain and node.attr.startswith("_") and not node.attr.startswith("__")):
                found = ".".join(chain) if chain else node.attr
        elif isinstance(node, ast.Name) and node.id in PRIVATE_NAMES - {"bindings"}:
            found = node.id
        if found:
            hits.append(f"{path.relative_to(ROOT)}:{node.lineno}: {found}")
    return hits


def test_no_module_but_private_api_calls_rerun_private_api() -> None:
    sources = [p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))
               if p not in (PRIVATE_API, Path(__file__).resolve())]
    assert len(sources) > 50
    assert [hit for path in sources for hit in private_calls(path)] == []


def test_the_scan_sees_every_workaround_in_private_api() -> None:
    hits = "\n".join(private_calls(PRIVATE_API))
    for call in ("rerun_bindings", "rerun_cli", "from rerun import bindings", "from rerun._send_columns",
                 "from rerun.recording_stream", ": _from_native", ": _log_to_stream", ": build_column_args",
                 ": send_arrow_chunk", ": to_native", ": flush_and_cleanup_orphaned_recordings"):
        assert call in hits


def test_another_rerun_release_fails_in_one_line_naming_both(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rr, "__version__", "0.99.0")
    monkeypatch.delitem(sys.modules, "recordings.rerun.private_api")
    with pytest.raises(ImportError) as caught:
        importlib.import_module("recordings.rerun.private_api")
    message = str(caught.value)
    assert type(caught.value).__name__ == "RerunVersionError"
    assert "\n" not in message and f"written for rerun-sdk {private_api.WRITTEN_FOR}" in message
    assert "found 0.99.0" in message


def _plots(path: Path) -> pl.DataFrame:
    store = rr.chunk.RrdReader(path).stream().collect()
    frame = pl.from_arrow(store.reader(index="step", contents="/plots/**").to_arrow_table())
    assert isinstance(frame, pl.DataFrame)
    return frame.drop("log_time", "log_tick", strict=False)


def test_send_scalars_sends_what_send_columns_sends(tmp_path: Path) -> None:
    steps, times = [0, 1, 2, 4], [0.0, 0.05, 0.1, 0.2]
    table = np.array([[1.0, 2.0], [np.nan, 3.5], [4.0, -1.0], [0.25, 7.0]])
    frames = []
    for name in ("private", "public"):
        rec = rr.RecordingStream("intersect-test", recording_id=name, send_properties=False)
        rec.save(tmp_path / f"{name}.rrd")
        if name == "private":
            timelines = private_api.native_timelines(time_columns(steps, times))
            private_api.send_scalars(rec, "/plots/x", timelines, table)
        else:
            rec.send_columns("/plots/x", indexes=time_columns(steps, times),
                             columns=rr.Scalars.columns(scalars=table))
        rec.flush()
        rec.disconnect()
        del rec
        private_api.cleanup_recordings()
        frames.append(_plots(tmp_path / f"{name}.rrd"))
    private, public = frames
    assert "/plots/x:Scalars:scalars" in private.columns and private.height == len(steps)
    assert_frame_equal(private, public)


def test_a_saved_file_is_whole_and_one_cut_short_is_not(ttc_run: Path, tmp_path: Path) -> None:
    """`rrd_is_whole` reads the trailer the file sink writes last; any cut (a full disk) loses it."""
    whole = ttc_run / "episodes" / "ep-00000.rrd"
    assert private_api.rrd_is_whole(whole)
    data = whole.read_bytes()
    for cut in (1, 32, len(data) // 2, len(data) - 1):
        short = tmp_path / f"cut-{cut}.rrd"
        short.write_bytes(data[:-cut])
        assert not private_api.rrd_is_whole(short), cut
