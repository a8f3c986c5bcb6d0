"""Run directories -> the grouped metrics table, rendered as a table, CSV, JSON or Markdown."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from analysis.aggregate import group_metrics
from analysis.cache import episodes, run_recordings, unique_dirs

RATE_COLUMNS = ("collision_rate", "success_rate", "timeout_rate")
MEAN_COLUMNS = ("time_to_cross_mean", "braking_time_mean", "waiting_time_mean", "duration_mean")
EXTRA_COLUMNS = (("min TTC (s)", "min_ttc_mean"), ("min PET (s)", "min_pet_mean"),
                 ("peak decel (m/s2)", "ego_max_decel_mean"))


def recording_paths(dirs: Sequence[Path]) -> list[Path]:
    """Every finished episode file of the run directories, in order."""
    return [p for d in unique_dirs(dirs) for p in run_recordings(d)]


def metrics_table(dirs: Sequence[Path], by: Sequence[str], use_cache: bool = True) -> list[dict[str, Any]]:
    """Grouped metrics of the run directories' recordings (per-episode rows cached beside each run),
    split by every config field that differs within a group (analysis.aggregate.split_keys)."""
    return group_metrics(episodes(dirs, use_cache=use_cache), by, split=True)


def split_fields(dirs: Sequence[Path], by: Sequence[str]) -> list[str]:
    """The config fields (dotted, without `config.`) `metrics_table` split the groups by beyond `by`."""
    from analysis.aggregate import split_keys

    return [k.removeprefix("config.") for k in split_keys(episodes(dirs), by)[1]]


def _fmt(value: Any, ci: Any = None, percent: bool = False) -> str:
    if value is None:
        return "-"
    scale = 100.0 if percent else 1.0
    text = f"{value * scale:.2f}" if percent else f"{value:.3f}"
    if ci and ci[0] is not None and ci[1] is not None:
        text += f" [{ci[0] * scale:.2f}, {ci[1] * scale:.2f}]" if percent else f" [{ci[0]:.3f}, {ci[1]:.3f}]"
    return text


def key_cell(value: Any) -> str:
    """A group key's cell: "-" where the field does not apply (a policy's setting on another policy's row)."""
    return "-" if value is None else str(value)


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
        body.append([key_cell(r[k]) for k in keys] + [str(r["episodes"])]
                    + [_fmt(r[c], r[f"{c}_ci"], percent=True) for c in RATE_COLUMNS]
                    + [_fmt(r[c], r[f"{c}_ci"]) for c in MEAN_COLUMNS]
                    + [_fmt(r["ego_at_fault_rate"], percent=True)]
                    + [_fmt(r.get(c)) for _, c in EXTRA_COLUMNS])
    return header, body


# `metrics`' terminal table: the paper's columns by default (values only), any of COLUMNS on demand.
# name -> (header, row key, percent)
COLUMNS: dict[str, tuple[str, str, bool]] = {
    "collision": ("collision\n%", "collision_rate", True), "success": ("success\n%", "success_rate", True),
    "timeout": ("timeout\n%", "timeout_rate", True),
    "time_to_cross": ("time to\ncross (s)", "time_to_cross_mean", False),
    "braking": ("braking\n(s)", "braking_time_mean", False), "waiting": ("waiting\n(s)", "waiting_time_mean", False),
    "duration": ("duration\n(s)", "duration_mean", False), "at_fault": ("at-fault\n%", "ego_at_fault_rate", True),
    "min_ttc": ("min TTC\n(s)", "min_ttc_mean", False), "min_pet": ("min PET\n(s)", "min_pet_mean", False),
    "peak_decel": ("peak decel\n(m/s2)", "ego_max_decel_mean", False),
    "braking_near": ("braking\nnear (s)", "braking_near_mean", False),
    "traffic_decel": ("traffic peak\ndecel (m/s2)", "traffic_max_decel_mean", False),
    "creep_time": ("creep\ntime (s)", "creep_time_mean", False),
    "creep_distance": ("creep\ndist (m)", "creep_distance_mean", False),
    "visible_east": ("in sight E-bound\nat commit (m)", "visible_eastbound_mean", False),
    "visible_west": ("in sight W-bound\nat commit (m)", "visible_westbound_mean", False),
    "collision_unseen": ("collision, unseen\nat commit %", "collision_unseen_rate", True),
}
PAPER_COLUMNS = ("collision", "success", "timeout", "time_to_cross", "braking", "waiting")
WIDE_WIDTH = 260  # the table as it was before it fitted the terminal


def parse_columns(text: str | None) -> tuple[str, ...]:
    """`--columns a,b,...` -> column names (KeyError naming an unknown one); None -> the paper's."""
    if text is None:
        return PAPER_COLUMNS
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in COLUMNS]
    if unknown or not names:
        raise KeyError(f"--columns {text}: unknown column {unknown[0] if unknown else '(none)'!r}; "
                       f"choose from {', '.join(COLUMNS)}")
    return names


def _cell(row: dict[str, Any], key: str, percent: bool, intervals: bool) -> str:
    value = row.get(key)
    if value is None:
        return "-"
    text = f"{value * 100:.2f}" if percent else f"{value:.2f}"
    ci = row.get(f"{key}_ci") if intervals else None
    if ci and ci[0] is not None and ci[1] is not None:
        scale = 100.0 if percent else 1.0
        text += f" [{ci[0] * scale:.2f}, {ci[1] * scale:.2f}]"
    return text


PLAIN_GROUPS = 3  # policy, scenario, density: beyond them (configuration fields split out) room runs short


def shared_keys(rows: list[dict[str, Any]]) -> list[str]:
    """The group keys every row shares, when the rows are split by more keys than PLAIN_GROUPS (the
    table then names them once, in its title, to keep the splitting fields and the metrics legible)."""
    keys = group_keys(rows[0])
    if len(keys) <= PLAIN_GROUPS:
        return []
    return [k for k in keys if len({key_cell(r[k]) for r in rows}) == 1]


def terminal_rows(rows: list[dict[str, Any]], columns: Sequence[str],
                  intervals: bool) -> tuple[list[str], list[list[str]]]:
    keys = [k for k in group_keys(rows[0]) if k not in shared_keys(rows)]
    header = keys + ["N"] + [COLUMNS[c][0] for c in columns]
    body = [[key_cell(r[k]) for k in keys] + [str(r["episodes"])]
            + [_cell(r, COLUMNS[c][1], COLUMNS[c][2], intervals) for c in columns] for r in rows]
    return header, body


def markdown_rows(rows: list[dict[str, Any]], columns: Sequence[str]) -> tuple[list[str], list[list[str]]]:
    """The chosen columns with their intervals, every group key named (a Markdown table has no title)."""
    keys = group_keys(rows[0])
    header = keys + ["N"] + [" ".join(COLUMNS[c][0].split()) for c in columns]
    body = [[key_cell(r[k]) for k in keys] + [str(r["episodes"])]
            + [_fmt(r.get(COLUMNS[c][1]), r.get(f"{COLUMNS[c][1]}_ci"), percent=COLUMNS[c][2]) for c in columns]
            for r in rows]
    return header, body


def terminal_width() -> int:
    """The terminal's width (COLUMNS when set, as in a pipe), 100 when unknown."""
    import shutil

    return shutil.get_terminal_size((100, 24)).columns


def render(rows: list[dict[str, Any]], fmt: str, columns: Sequence[str] | None = None, wide: bool = False,
           width: int | None = None) -> str:
    """`fmt` json and csv carry every field whatever `columns` and `wide`; markdown every column with
    its interval, or only `columns` when given; the table shows `columns` (the paper's by default)
    within `width` (the terminal's), or with `wide` every column with its interval as before (260
    characters)."""
    if fmt == "json":
        return "".join(json.dumps(r) + "\n" for r in rows)
    if fmt == "csv":
        buf = io.StringIO()
        flat = [{k: (";".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()} for r in rows]
        writer = csv.DictWriter(buf, fieldnames=list(flat[0]))
        writer.writeheader()
        writer.writerows(flat)
        return buf.getvalue()
    if fmt == "markdown":
        header, body = _display_rows(rows) if columns is None else markdown_rows(rows, columns)
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        return "\n".join(lines) + "\n"
    if wide and columns is None:
        header, body = _display_rows(rows)
        title = "Metrics (95% intervals)"
    else:
        header, body = terminal_rows(rows, columns or PAPER_COLUMNS, intervals=wide)
        title = "Metrics (95% intervals)" if wide else "Metrics (means; --wide for 95% intervals)"
        shared = ", ".join(f"{k} {key_cell(rows[0][k])}" for k in shared_keys(rows))
        title += f"\n{shared}" if shared else ""
    old = wide and columns is None
    table = Table(title=title) if old else Table(title=title, box=box.HEAVY_HEAD, show_edge=False, pad_edge=False)
    groups = header.index("N") if "N" in header else PLAIN_GROUPS  # the group columns, left-justified
    for i, h in enumerate(header):
        table.add_column(h, overflow="ellipsis" if old else "fold", justify="left" if old or i < groups else "right")
    for row in body:
        table.add_row(*row)
    console = Console(file=io.StringIO(), width=WIDE_WIDTH if wide else (width or terminal_width()),
                      force_terminal=False)
    console.print(table)
    return console.file.getvalue()  # type: ignore[attr-defined]
