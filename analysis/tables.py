"""Run directories -> the grouped metrics table, rendered as a table, CSV, JSON or Markdown."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from analysis.metrics import episodes_frame, group_metrics
from recordings.run import RunDirectory, RunError

RATE_COLUMNS = ("collision_rate", "success_rate", "timeout_rate")
MEAN_COLUMNS = ("time_to_cross_mean", "braking_time_mean", "waiting_time_mean", "duration_mean")


def recording_paths(dirs: Sequence[Path]) -> list[Path]:
    paths: list[Path] = []
    for d in dirs:
        if not Path(d).is_dir():
            raise RunError(f"{d} is not a directory: give run directories written by `intersect run`")
        run = RunDirectory(Path(d))
        done = run.completed()
        if not done:
            raise RunError(f"{d} holds no finished episode recordings")
        paths.extend(done)
    return paths


def metrics_table(dirs: Sequence[Path], by: Sequence[str]) -> list[dict[str, Any]]:
    return group_metrics(episodes_frame(recording_paths(dirs)), by)


def _fmt(value: Any, ci: Any = None, percent: bool = False) -> str:
    if value is None:
        return "-"
    scale = 100.0 if percent else 1.0
    text = f"{value * scale:.2f}" if percent else f"{value:.3f}"
    if ci and ci[0] is not None and ci[1] is not None:
        text += f" [{ci[0] * scale:.2f}, {ci[1] * scale:.2f}]" if percent else f" [{ci[0]:.3f}, {ci[1]:.3f}]"
    return text


def _display_rows(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    keys = [k for k in rows[0] if k != "episodes" and not k.endswith(("_rate", "_ci", "_mean"))]
    header = keys + ["N", "collision %", "success %", "timeout %", "time to cross (s)",
                     "braking (s)", "waiting (s)"]
    body = []
    for r in rows:
        body.append([str(r[k]) for k in keys] + [str(r["episodes"])]
                    + [_fmt(r[c], r[f"{c}_ci"], percent=True) for c in RATE_COLUMNS]
                    + [_fmt(r[c], r[f"{c}_ci"]) for c in MEAN_COLUMNS[:3]])
    return header, body


def render(rows: list[dict[str, Any]], fmt: str) -> str:
    if fmt == "json":
        return "".join(json.dumps(r) + "\n" for r in rows)
    if fmt == "csv":
        buf = io.StringIO()
        flat = [{k: (";".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()} for r in rows]
        writer = csv.DictWriter(buf, fieldnames=list(flat[0]))
        writer.writeheader()
        writer.writerows(flat)
        return buf.getvalue()
    header, body = _display_rows(rows)
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        return "\n".join(lines) + "\n"
    table = Table(title="Metrics (95% intervals)")
    for h in header:
        table.add_column(h)
    for row in body:
        table.add_row(*row)
    console = Console(file=io.StringIO(), width=200, force_terminal=False)
    console.print(table)
    return console.file.getvalue()  # type: ignore[attr-defined]
