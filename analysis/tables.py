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

from analysis.cache import episodes, run_recordings, unique_dirs
from analysis.metrics import group_metrics

RATE_COLUMNS = ("collision_rate", "success_rate", "timeout_rate")
MEAN_COLUMNS = ("time_to_cross_mean", "braking_time_mean", "waiting_time_mean", "duration_mean")
EXTRA_COLUMNS = (("min TTC (s)", "min_ttc_mean"), ("min PET (s)", "min_pet_mean"),
                 ("peak decel (m/s2)", "ego_max_decel_mean"))


def recording_paths(dirs: Sequence[Path]) -> list[Path]:
    """Every finished episode file of the run directories, in order."""
    return [p for d in unique_dirs(dirs) for p in run_recordings(d)]


def metrics_table(dirs: Sequence[Path], by: Sequence[str], use_cache: bool = True) -> list[dict[str, Any]]:
    """Grouped metrics of the run directories' recordings (per-episode rows cached beside each run)."""
    return group_metrics(episodes(dirs, use_cache=use_cache), by)


def _fmt(value: Any, ci: Any = None, percent: bool = False) -> str:
    if value is None:
        return "-"
    scale = 100.0 if percent else 1.0
    text = f"{value * scale:.2f}" if percent else f"{value:.3f}"
    if ci and ci[0] is not None and ci[1] is not None:
        text += f" [{ci[0] * scale:.2f}, {ci[1] * scale:.2f}]" if percent else f" [{ci[0]:.3f}, {ci[1]:.3f}]"
    return text


def group_keys(row: dict[str, Any]) -> list[str]:
    """The grouping fields of a row: those before "episodes"."""
    keys = list(row)
    return keys[:keys.index("episodes")]


def _display_rows(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    keys = group_keys(rows[0])
    header = keys + ["N", "collision %", "success %", "timeout %", "time to cross (s)",
                     "braking (s)", "waiting (s)", "duration (s)", "at-fault %"] + [h for h, _ in EXTRA_COLUMNS]
    body = []
    for r in rows:
        body.append([str(r[k]) for k in keys] + [str(r["episodes"])]
                    + [_fmt(r[c], r[f"{c}_ci"], percent=True) for c in RATE_COLUMNS]
                    + [_fmt(r[c], r[f"{c}_ci"]) for c in MEAN_COLUMNS]
                    + [_fmt(r["ego_at_fault_rate"], percent=True)]
                    + [_fmt(r.get(c)) for _, c in EXTRA_COLUMNS])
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
    console = Console(file=io.StringIO(), width=260, force_terminal=False)
    console.print(table)
    return console.file.getvalue()  # type: ignore[attr-defined]
