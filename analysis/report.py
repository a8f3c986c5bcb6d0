"""The paper's Tables IV and V and Figs. 4-6 regenerated from recordings, beside the paper's numbers.

Reads the recordings only through analysis.cache / analysis.metrics / analysis.figures; writes one
Markdown file and the figures it shows. Every number in the report is measured, or quoted from the
paper (and says so); the discussion of each difference is left to the author, in marked placeholders.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import polars as pl

from analysis import figures
from analysis.aggregate import group_metrics
from analysis.cache import episodes
from intersect.paper import DENSITY as PAPER_DENSITY
from intersect.paper import TTC_THRESHOLD as PAPER_THRESHOLD
from recordings.format.provenance import source_text
from recordings.format.run import RunDirectory

TABLE_III = {"accelerate": -4.98, "maintain": -4.99, "moderate_brake": -5.0, "strong_brake": -5.02,
             "collision": -2000.0, "crossing": 100.0}
POLICY_ORDER = ("pomcp", "ttc", "random")
# (metric, header, percent?) in the paper's column order, then what the paper does not report
COLUMNS = (("time_to_cross_mean", "time to cross (s)", False), ("braking_time_mean", "braking time (s)", False),
           ("waiting_time_mean", "waiting time (s)", False), ("collision_rate", "collision rate (%)", True),
           ("success_rate", "success rate (%)", True))
EXTRA = (("timeout_rate", "timeout (%)", True), ("duration_mean", "duration (s)", False))
# Table IV as printed; Table V's values are not in the paper's text, only Section V's sentence.
PAPER_TABLE_IV = {
    "pomcp": {"time_to_cross_mean": 10.6465, "braking_time_mean": 0.3733, "waiting_time_mean": 0.0308,
              "collision_rate": 0.0, "success_rate": 1.0},
    "ttc": {"time_to_cross_mean": 10.7270, "braking_time_mean": 0.1170, "waiting_time_mean": 0.0014,
            "collision_rate": 0.0, "success_rate": 1.0},
    "random": {"time_to_cross_mean": 55.5948, "braking_time_mean": 37.9805, "waiting_time_mean": 20.4013,
               "collision_rate": 0.098, "success_rate": 0.004},
}
PAPER_TABLE_V = {"pomcp": {"collision_rate": 0.002, "success_rate": 0.990},
                 "ttc": {"collision_rate": 0.0, "success_rate": 1.0}}
PAPER_N = 1000


def _close(column: str, value: float) -> pl.Expr:
    return (pl.col(column).cast(pl.Float64) - value).abs() < 1e-9


def paper_setting(frame: pl.DataFrame, scenario: str) -> pl.DataFrame:
    """The episodes run under the paper's comparison settings: Table I traffic, TTC threshold 4.5 s,
    Table III rewards for POMCP."""
    data = frame.filter((pl.col("scenario") == scenario) & _close("density", PAPER_DENSITY)
                        & pl.col("policy").is_in(list(POLICY_ORDER)))
    if data.is_empty():
        return data
    data = data.filter((pl.col("policy") != "ttc") | _close("config.ttc.threshold", PAPER_THRESHOLD))
    rewards = [_close(f"config.reward.{k}", v) for k, v in TABLE_III.items()]
    same = rewards[0]
    for r in rewards[1:]:
        same = same & r
    return data.filter((pl.col("policy") != "pomcp") | same)


def varying(frame: pl.DataFrame) -> list[str]:
    """Config fields that take more than one value among these episodes (they split a table's rows)."""
    return sorted(c.removeprefix("config.") for c in frame.columns
                  if c.startswith("config.") and c not in ("config.policy", "config.scenario")
                  and frame[c].n_unique() > 1)


def table_rows(data: pl.DataFrame) -> list[dict[str, Any]]:
    """group_metrics per policy, in the paper's order, split further by any other varying field."""
    rows = []
    for policy in POLICY_ORDER:
        part = data.filter(pl.col("policy") == policy)
        if part.height:
            rows += group_metrics(part, ["policy", *varying(part)])
    return rows


def _num(value: float | None, percent: bool, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{100 * value:.2f}" if percent else f"{value:.{digits}f}"


def _cell(row: dict[str, Any], metric: str, percent: bool) -> str:
    lo, hi = row.get(f"{metric}_ci", [None, None])
    text = _num(row.get(metric), percent)
    if lo is not None and hi is not None:
        text += f" [{_num(lo, percent)}, {_num(hi, percent)}]"
    n = row.get(metric.removesuffix("_mean") + "_n") if metric.endswith("_mean") else None
    if n is not None and n != row["episodes"]:
        text += f" (n={n})"
    return text


def inside(row: dict[str, Any], metric: str, value: float) -> bool | None:
    """Whether the paper's value lies in our 95% interval (None when we have no interval)."""
    lo, hi = row.get(f"{metric}_ci", [None, None])
    if lo is None or hi is None or any(isinstance(x, float) and math.isnan(x) for x in (lo, hi)):
        return None
    return lo - 1e-12 <= value <= hi + 1e-12


def comparison_table(rows: list[dict[str, Any]], paper: dict[str, dict[str, float]]) -> list[str]:
    fixed = ("policy", "scenario", "density")
    extra_keys = list(dict.fromkeys(k for r in rows for k in _group_keys(r) if k not in fixed))
    header = ["policy", *extra_keys, "N"]
    for _, name, _ in COLUMNS:
        header += [name, "paper"]
    header += [name for _, name, _ in EXTRA]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        cells = [str(r["policy"]), *[str(r.get(k, "")) for k in extra_keys], str(r["episodes"])]
        for metric, _, percent in COLUMNS:
            quoted = paper.get(r["policy"], {}).get(metric)
            cells += [_cell(r, metric, percent), _num(quoted, percent) if quoted is not None else "not given"]
        cells += [_cell(r, metric, percent) for metric, _, percent in EXTRA]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _group_keys(row: dict[str, Any]) -> list[str]:
    keys = list(row)
    return keys[:keys.index("episodes")]


def differences(rows: list[dict[str, Any]], paper: dict[str, dict[str, float]], table: str) -> list[str]:
    """One line per paper value outside our 95% interval: a measured fact for the discussion."""
    out = []
    for r in rows:
        for metric, name, percent in COLUMNS:
            quoted = paper.get(r["policy"], {}).get(metric)
            if quoted is None:
                continue
            verdict = inside(r, metric, quoted)
            if verdict is False:
                unit = "%" if percent else " s"
                out.append(f"- {table}, {r['policy']}, {name}: paper {_num(quoted, percent)}{unit}, measured "
                           f"{_cell(r, metric, percent)}{unit} (N={r['episodes']}): outside the 95% interval.")
    return out


def section_table(title: str, frame: pl.DataFrame, scenario: str, paper: dict[str, dict[str, float]],
                  note: str) -> tuple[list[str], list[str]]:
    data = paper_setting(frame, scenario)
    lines = [f"## {title}", "", note, ""]
    if data.is_empty():
        lines += ["No recordings at the paper's settings for this table yet (scenario "
                  f"{scenario}, density {PAPER_DENSITY}).", ""]
        return lines, []
    rows = table_rows(data)
    lines += comparison_table(rows, paper) + [""]
    short = [r for r in rows if r["episodes"] < PAPER_N]
    if short:
        lines += ["N below the paper's 1000 for: " + ", ".join(f"{r['policy']} ({r['episodes']})" for r in short)
                  + ".", ""]
    diffs = differences(rows, paper, title.split(":")[0])
    return lines, diffs


def _csv_table(path: Path, columns: Sequence[tuple[str, str, bool]]) -> list[str]:
    table = pl.read_csv(path)
    present = [(c, h, p) for c, h, p in columns if c in table.columns]
    lines = ["| " + " | ".join(h for _, h, _ in present) + " |", "|" + "---|" * len(present)]
    for row in table.iter_rows(named=True):
        cells = []
        for c, _, percent in present:
            v = row[c]
            cells.append(_num(v, percent, 3) if isinstance(v, float) or v is None else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _image(path: Path, report: Path, alt: str) -> str:
    return f"![{alt}]({os.path.relpath(path, report.parent)})"


def fig6_facts(csv: Path) -> list[str]:
    """The paper's Fig. 6 claims, checked on the measured point estimates."""
    table = pl.read_csv(csv)
    wide = {p: t.sort("density") for (p,), t in table.partition_by("policy", as_dict=True).items()}
    if "pomcp" not in wide or "ttc" not in wide:
        return []
    joined = wide["pomcp"].join(wide["ttc"], on="density", suffix="_ttc")
    facts = [f"- collision rate, largest over densities: POMCP {100 * table.filter(pl.col('policy') == 'pomcp')['collision_rate'].max():.2f}%, "  # noqa: E501
             f"TTC {100 * table.filter(pl.col('policy') == 'ttc')['collision_rate'].max():.2f}% (paper: 0% for both)."]
    not_below = joined.filter(pl.col("success_rate") >= pl.col("success_rate_ttc"))["density"].to_list()
    facts.append(f"- densities where POMCP's success rate is at least TTC's: {', '.join(map(str, not_below)) or 'none'}"
                 " (paper: every density up to 0.7).")
    gap = joined.with_columns((pl.col("time_to_cross_mean_ttc") - pl.col("time_to_cross_mean")).alias("gap"))
    gap = gap.filter(pl.col("gap").is_not_null())
    if gap.height:
        best = gap.sort("gap", descending=True).row(0, named=True)
        faster = gap.filter(pl.col("gap") > 0)["density"].to_list()
        facts.append(f"- POMCP faster to cross than TTC at densities {', '.join(map(str, faster)) or 'none'}; "
                     f"largest difference {best['gap']:.2f} s at density {best['density']} "
                     "(paper: faster at every density, at most 6.12 s, at 0.5).")
    return facts


def fig5_facts(csv: Path) -> list[str]:
    table = pl.read_csv(csv).filter(pl.col("time_to_cross_mean").is_not_null())
    ttc = table.filter(pl.col("policy") == "ttc").rows(named=True)
    pomcp = table.filter(pl.col("policy") == "pomcp").rows(named=True)
    if not ttc or not pomcp:
        return []
    dominated = [t for t in ttc if any(p["collision_rate"] <= t["collision_rate"]
                                       and p["time_to_cross_mean"] <= t["time_to_cross_mean"] for p in pomcp)]
    return [f"- TTC points with some POMCP point at least as good in both collision rate and time to cross "
            f"(point estimates): {len(dominated)} of {len(ttc)} (paper: POMCP dominates)."]


def fig4_facts(csv: Path) -> list[str]:
    table = pl.read_csv(csv).sort("ttc.threshold")
    zero = table.filter(pl.col("collision_rate") == 0.0)["ttc.threshold"].to_list()
    at = table.filter(_close("ttc.threshold", PAPER_THRESHOLD))
    facts = [f"- thresholds with zero collisions: {', '.join(map(str, zero)) or 'none'}."]
    if at.height:
        r = at.row(0, named=True)
        facts.append(f"- at 4.5 s: collision rate {100 * r['collision_rate']:.2f}% "
                     f"[{100 * r['collision_rate_lo']:.2f}, {100 * r['collision_rate_hi']:.2f}] over "
                     f"{r['episodes']} episodes (paper: zero over 1000).")
    return facts


FIGURE_COLUMNS = {
    "fig4_ttc_threshold": (("ttc.threshold", "TTC threshold (s)", False), ("episodes", "N", False),
                           ("collision_rate", "collision %", True), ("success_rate", "success %", True),
                           ("time_to_cross_mean", "time to cross (s)", False),
                           ("braking_time_mean", "braking (s)", False)),
    "fig5_tradeoff": (("policy", "policy", False), ("parameter_name", "parameter", False),
                      ("parameter", "value", False), ("episodes", "N", False),
                      ("collision_rate", "collision %", True), ("time_to_cross_mean", "time to cross (s)", False)),
    "fig6_density": (("policy", "policy", False), ("density", "density", False), ("episodes", "N", False),
                     ("collision_rate", "collision %", True), ("success_rate", "success %", True),
                     ("time_to_cross_mean", "time to cross (s)", False), ("braking_time_mean", "braking (s)", False),
                     ("waiting_time_mean", "waiting (s)", False)),
}
FIGURES = (
    ("fig4_ttc_threshold", figures.fig4, "Fig. 4: TTC threshold, right turn", fig4_facts,
     "Paper: even high thresholds show small fluctuations of the collision rate (measurement noise); "
     "4.5 s is the threshold chosen for zero collisions over a thousand simulations."),
    ("fig5_tradeoff", figures.fig5, "Fig. 5: collision rate against time to cross, right turn", fig5_facts,
     "Paper: raising POMCP's action cost trades collisions for a shorter time to cross; POMCP dominates the "
     "threshold policy. The paper does not give its cost values (see experiments/fig5_tradeoff.toml)."),
    ("fig6_density", figures.fig6, "Fig. 6: metrics against traffic density, right turn", fig6_facts,
     "Paper: 0% collisions for both policies; timeouts grow with density; POMCP's success rate is at least "
     "TTC's up to 0.7; POMCP is faster at every density (largest gap 6.12 s at 0.5) but makes traffic brake "
     "and wait more."),
)


def relative(path: Path | str) -> str:
    """`path` as seen from the working directory (a report names no machine's absolute paths)."""
    return os.path.relpath(path) if os.path.isabs(path) else str(path)


def runs_section(dirs: Sequence[Path], frame: pl.DataFrame) -> list[str]:
    lines = ["## Runs", "", "| run directory | policy | scenario | density | episodes finished / planned | code |",
             "|---|---|---|---|---|---|"]
    for d in dirs:
        run = RunDirectory(Path(d))
        planned = len(run.planned())
        part = frame.filter(pl.col("_run") == str(d))
        done = part.height
        first = part.row(0, named=True) if part.height else {}
        code = source_text(run.manifest().get("source"))  # the checkout that ran it
        lines.append(f"| {relative(d)} | {first.get('policy', '-')} | {first.get('scenario', '-')} | "
                     f"{first.get('density', '-')} | {done} / {planned} | {code} |")
    return lines + [""]


def build_report(dirs: Sequence[Path], out: Path, figure_dir: Path, command: str = "",
                 discussion: str | None = None) -> tuple[str, list[Path], list[tuple[str, str]]]:
    """The report's Markdown, the figure files it wrote and the figures it skipped (with why).
    `discussion` (Markdown, the author's reading of the differences) is its own section when given."""
    frames = [episodes([Path(d)]).with_columns(pl.lit(str(d)).alias("_run")) for d in dirs]
    frame = pl.concat(frames, how="diagonal_relaxed")
    lines = ["# Results: the paper reproduced from recordings", "",
             f"Generated by `{command or 'intersect report'}` from {frame.height} recorded episodes in "
             f"{len(dirs)} run directories; regenerate it with the same command.",
             "Brackets are 95% intervals (Wilson for rates, Student t cut at 0 for means); N is episodes; "
             "time to cross is over successful episodes only (n when fewer). \"paper\" columns quote the "
             "paper (Bouton, Cosgun, Kochenderfer, IV 2017), 1000 episodes per cell.", ""]
    diffs: list[str] = []
    table4, d4 = section_table("Table IV: right turn", frame, "right", PAPER_TABLE_IV,
                               "Density 0.2, TTC threshold 4.5 s, POMCP with Table II/III settings. The paper's "
                               "random policy time to cross (55.59 s) is most likely the episode duration "
                               "(docs/metrics.md): compare it with the duration column.")
    table5, d5 = section_table("Table V: left turn", frame, "left", PAPER_TABLE_V,
                               "Density 0.2, same settings. The paper's Table V values are not in its text; "
                               "Section V gives only: TTC 0% collisions and 100% success, POMCP 0.2% collisions "
                               "and 99.0% success, higher braking and waiting times.")
    lines += table4 + table5
    diffs += d4 + d5
    written: list[Path] = []
    skipped: list[tuple[str, str]] = []
    for name, make, title, facts, paper_note in FIGURES:
        lines += [f"## {title}", "", paper_note, ""]
        files = make(frame, figure_dir)
        if not files:
            key = name.split("_")[0]
            why = f"skipped: it needs {figures.NEEDS[key]}"
            lines += [f"Not drawn from these runs ({why}; experiments/ holds the paper's set-ups).", ""]
            skipped.append((key, why))
            continue
        written += files
        png, csv = files
        lines += [_image(png, out, title), "", *_csv_table(csv, FIGURE_COLUMNS[name]), "",
                  "Measured against the paper's statements:", "", *facts(csv), ""]
        diffs.append(f"- {title.split(':')[0]}: compare the measured statements above with the paper's.")
    lines += ["## Differences from the paper", "",
              "Each paper value outside our 95% interval, and each figure.", ""]
    for d in diffs:
        lines += [d, ""]
    if not diffs:
        lines += ["No paper value lies outside our intervals.", ""]
    if discussion is not None:
        lines += ["## Discussion", "", discussion.strip(), ""]
    lines += runs_section(dirs, frame)
    return "\n".join(lines).rstrip() + "\n", written, skipped


def write_report(dirs: Sequence[Path], out: Path, figure_dir: Path, command: str = "",
                 discussion: str | None = None) -> tuple[list[Path], list[tuple[str, str]]]:
    """Write the report (and its figures); returns the files written and the figures skipped."""
    text, written, skipped = build_report(dirs, out, figure_dir, command, discussion)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, out)
    return [out, *written], skipped
