"""`intersect plot`: one metric against one config field over the user's runs.

The runs are grouped by the x field (and the `by` fields) exactly as `intersect metrics` groups them
(analysis.aggregate.group_metrics, split by every other config field that differs within a group), so
each point is one of that table's rows: its value, its 95% interval (Wilson for rates, Student t cut
to the support for means: analysis.statistics) and its N. `plot_table` is that table; `draw` turns it
into a figure, one line per value of the fields other than x.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import polars as pl  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from analysis.aggregate import DEFAULT_GROUPS, group_metrics, split_keys  # noqa: E402
from analysis.cache import episodes  # noqa: E402
from analysis.tables import COLUMNS  # noqa: E402
from intersect.config import EpisodeConfig  # noqa: E402
from intersect.schema import Key, is_number, keys  # noqa: E402
from recordings.format.run import atomic_write  # noqa: E402

FORMATS = ("png", "svg", "pdf")
RUN = "run"  # group by run directory, as `intersect metrics --by run`
TABLE_COLUMNS = ("line", "x", "value", "lo", "hi", "n")


class PlotError(ValueError):
    """The user's --x, --y, --by or --out cannot make a plot: the message says what to give instead."""


@dataclass(frozen=True)
class Metric:
    """One of `intersect metrics`' columns: its name, the group row's key, whether it is a rate."""

    name: str
    header: str
    key: str
    percent: bool

    @property
    def label(self) -> str:
        """The axis label with its unit: rates in %, means with the unit their header gives."""
        text = " ".join(self.header.split())
        return f"{text.removesuffix(' %')} (%)" if self.percent else text

    @property
    def count_key(self) -> str:
        """The row's N behind this metric: every episode for a rate, the episodes holding a value
        for a mean (time to cross: the successes)."""
        return "episodes" if self.percent else self.key.removesuffix("_mean") + "_n"


def metric(name: str) -> Metric:
    if name not in COLUMNS:
        raise PlotError(f"--y {name}: unknown metric{_close(name, COLUMNS)}; choose from {', '.join(COLUMNS)}")
    header, key, percent = COLUMNS[name]
    return Metric(name, header, key, percent)


def _close(name: str, names: Sequence[str]) -> str:
    near = difflib.get_close_matches(name, list(names), n=3, cutoff=0.6)
    return f" (did you mean {' or '.join(near)}?)" if near else ""


def config_keys() -> dict[str, Key]:
    """Every config field a plot can take, by dotted key (`intersect config` lists them)."""
    return {key.name: key for key in keys(EpisodeConfig())}


def field(name: str, option: str, numeric: bool) -> Key | None:
    """The schema's key `name` (None for `run`), refusing an unknown one with its close matches and,
    when `numeric`, one whose values are not numbers."""
    known = config_keys()
    if name == RUN and not numeric:
        return None
    if name not in known:
        raise PlotError(f"{option} {name}: not a config field{_close(name, list(known))}; "
                        "`intersect config` lists every field")
    key = known[name]
    if numeric and not is_number(key.value):
        raise PlotError(f"{option} {name}: its values are not numbers ({key.allowed() or type(key.value).__name__}); "
                        f"give a numeric field for {option}, and this one as --by")
    return key


def axis_label(key: Key) -> str:
    return f"{key.name} ({key.unit})" if key.unit else key.name


@dataclass(frozen=True)
class Plot:
    """What `plot_table` plotted: the points, the fields that tell its lines apart (the `by` fields,
    then those split out because they differ), the ones split out, and what every point shares."""

    table: pl.DataFrame
    line_fields: list[str]
    split: list[str]
    shared: dict[str, Any]


def _check(by: Sequence[str], x: str) -> None:
    if x in by:
        raise PlotError(f"--by {x}: it is already --x; give another field (or none)")
    if len(set(by)) < len(by):
        raise PlotError(f"--by {','.join(by)}: a field appears twice")


def plot_table(runs: Sequence[Path], x: str, y: str, by: Sequence[str] = ()) -> Plot:
    """One row per group of episodes sharing x and the `by` fields (split further as `intersect
    metrics` splits): line (the other fields' values), x, value, lo, hi (rates in %) and n."""
    m = metric(y)
    field(x, "--x", numeric=True)
    for b in by:
        field(b, "--by", numeric=False)
    _check(by, x)
    frame = episodes(list(runs))
    keys_, added = split_keys(frame, [*by, x])
    names = [k.removeprefix("config.") for k in keys_]
    line_fields = [n for n in names if n != x]
    scale = 100.0 if m.percent else 1.0
    rows = []
    for row in group_metrics(frame, [*by, x], split=True):
        value, (lo, hi) = row.get(m.key), row.get(f"{m.key}_ci") or (None, None)
        rows.append({"line": line_label(row, line_fields), **{f: _text(row[f]) for f in line_fields},
                     "x": float(row[x]), "value": _scaled(value, scale), "lo": _scaled(lo, scale),
                     "hi": _scaled(hi, scale), "n": int(row[m.count_key])})
    schema = {"line": pl.String, **dict.fromkeys(line_fields, pl.String), "x": pl.Float64, "value": pl.Float64,
              "lo": pl.Float64, "hi": pl.Float64, "n": pl.Int64}
    table = pl.DataFrame(rows, schema=schema).sort("line", "x")
    shared = {g: frame[g].unique().to_list()[0] for g in DEFAULT_GROUPS
              if g not in names and g in frame.columns and frame[g].n_unique() == 1}
    return Plot(table, line_fields, [a.removeprefix("config.") for a in added], shared)


def _scaled(value: float | None, scale: float) -> float | None:
    return None if value is None else value * scale


def _text(value: Any) -> str:
    return value if isinstance(value, str) else str(value)


def line_label(row: dict[str, Any], line_fields: Sequence[str]) -> str:
    """The values that name one line: `ttc` for one field, `policy=ttc, world.density=0.5` for more."""
    if len(line_fields) == 1:
        return _text(row[line_fields[0]])
    return ", ".join(f"{f}={_text(row[f])}" for f in line_fields)


def draw(plot: Plot, x: str, y: str) -> Figure:
    """The points with their 95% intervals as error bars, one line per `line`; a line's N is in its
    legend entry when every point of it has the same, else beside each point."""
    m, key = metric(y), field(x, "--x", numeric=True)
    assert key is not None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (name,), part in plot.table.filter(pl.col("value").is_not_null()).group_by("line", maintain_order=True):
        value = part["value"].to_numpy()
        below = (value - part["lo"].fill_null(part["value"]).to_numpy()).clip(0)
        above = (part["hi"].fill_null(part["value"]).to_numpy() - value).clip(0)
        counts = part["n"].unique().to_list()
        each = f"N={counts[0]} per point" if len(counts) == 1 else "N beside each point"
        bars = ax.errorbar(part["x"].to_numpy(), value, yerr=[below, above], marker="o", capsize=4,
                           label=f"{name} ({each})" if name else each)
        bars.lines[0].set_gid(str(name))  # the line's name, for `plotted`
        if len(counts) > 1:
            for xv, yv, n in zip(part["x"], value, part["n"], strict=True):
                ax.annotate(f"N={n}", (xv, yv), textcoords="offset points", xytext=(6, 6), fontsize=8)
    ax.set_xlabel(axis_label(key))
    ax.set_ylabel(m.label)
    context = ", ".join(f"{k} {v}" for k, v in plot.shared.items())
    ax.set_title(f"{m.label} against {x}, 95% intervals" + (f"\n{context}" if context else ""), fontsize=10)
    ax.legend(title=", ".join(plot.line_fields) if len(plot.line_fields) == 1 else None, fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plotted(fig: Figure) -> pl.DataFrame:
    """The points a figure of `draw` shows, read back from its artists: line (the legend's label),
    x, value, lo, hi."""
    rows = []
    ax = fig.axes[0]
    for container in ax.containers:
        line, _caps, (bars,) = container.lines
        xs, ys = line.get_data()
        for (xv, yv), segment in zip(zip(xs, ys, strict=True), bars.get_segments(), strict=True):
            rows.append({"line": line.get_gid(),
                         "x": float(xv), "value": float(yv), "lo": float(segment[0][1]), "hi": float(segment[1][1])})
    return pl.DataFrame(rows, schema={"line": pl.String, "x": pl.Float64, "value": pl.Float64, "lo": pl.Float64,
                                      "hi": pl.Float64})


def check_out(out: Path) -> str:
    """The --out file's format (its suffix), refusing an unknown suffix or a missing directory."""
    fmt = out.suffix.lower().removeprefix(".")
    if fmt not in FORMATS:
        raise PlotError(f"--out {out}: give a file ending in .png, .svg or .pdf")
    if out.is_dir():
        raise PlotError(f"--out {out} is a directory: give a file name ending in .{fmt}")
    if not out.parent.is_dir():
        raise PlotError(f"--out {out}: its directory {out.parent} does not exist")
    return fmt


def save(fig: Figure, out: Path) -> Path:
    """The figure to `out`, whole or not at all (a temporary file beside it, then a rename)."""
    fmt = check_out(out)
    try:
        atomic_write(out, lambda f: fig.savefig(f, format=fmt, dpi=110), suffix=f".{fmt}")
    finally:
        plt.close(fig)
    return out
