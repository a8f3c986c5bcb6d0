"""The paper's figures from whatever the runs hold, each a PNG with the CSV behind it:

- fig4_ttc_threshold: collision rate, success rate, time to cross, braking time against the TTC
  threshold (TTC policy, right turn);
- fig5_tradeoff: collision rate against time to cross, as the TTC threshold and POMCP's action cost
  (reward.maintain) vary (right turn);
- fig6_density: success rate, time to cross, braking and waiting time against density, per policy
  (right turn);
- prediction_error: mean prediction error against horizon, with the paper's 2.15 m at 2.5 s;
- beyond_tradeoff (beyond the paper): time to cross against braking imposed, per turn at densities
  0.2 and 0.5, the TTC family against pomcpow over its politeness and braking weights, with
  beyond_dominance.csv saying which pomcpow setting, if any, dominates each collision-free threshold.
Bands and bars are the 95% intervals of analysis.metrics (Wilson for rates, Student t cut at 0 for means).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import polars as pl  # noqa: E402

from analysis.aggregate import config_defaults, group_metrics  # noqa: E402
from analysis.cache import episodes, run_recordings  # noqa: E402
from analysis.statistics import Z95  # noqa: E402
from intersect.paper import PREDICTION_ERROR_M as PAPER_ERROR_M  # noqa: E402
from intersect.paper import PREDICTION_HORIZON, PREDICTION_STEP  # noqa: E402

PAPER_HORIZON_S = PREDICTION_HORIZON * PREDICTION_STEP
PANELS = {"collision_rate": "collision rate (%)", "success_rate": "success rate (%)",
          "time_to_cross_mean": "time to cross (s)", "braking_time_mean": "braking time (s)",
          "waiting_time_mean": "waiting time (s)"}
MAX_PREDICTION_FILES = 40  # recordings per run read for the prediction-error curve


def metric_rows(frame: pl.DataFrame, by: Sequence[str]) -> pl.DataFrame:
    """group_metrics as a flat frame: each interval as `<metric>_lo` / `<metric>_hi` columns."""
    rows = []
    for r in group_metrics(frame, by):
        flat: dict[str, Any] = {}
        for k, v in r.items():
            if k.endswith("_ci"):
                flat[k[:-3] + "_lo"], flat[k[:-3] + "_hi"] = v
            else:
                flat[k] = v
        rows.append(flat)
    return pl.DataFrame(rows, infer_schema_length=None)


def subset(frame: pl.DataFrame, **equal: Any) -> pl.DataFrame:
    for column, value in equal.items():
        frame = frame.filter(pl.col(column) == value)
    return frame


def _scale(name: str) -> float:
    return 100.0 if name.endswith("_rate") else 1.0


def band(ax: Any, table: pl.DataFrame, x: str, name: str, label: str) -> None:
    """A line with its 95% band."""
    s = _scale(name)
    t = table.sort(x).filter(pl.col(name).is_not_null())
    if t.is_empty():
        return
    xs = t[x].to_list()
    ax.plot(xs, [v * s for v in t[name]], marker="o", label=label)
    lo, hi = t[f"{name}_lo"].fill_null(t[name]), t[f"{name}_hi"].fill_null(t[name])
    ax.fill_between(xs, [v * s for v in lo], [v * s for v in hi], alpha=0.25)


def save(fig: Any, table: pl.DataFrame, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    png, csv = out / f"{name}.png", out / f"{name}.csv"
    fig.tight_layout()
    fig.savefig(png, dpi=130)
    plt.close(fig)
    table.write_csv(csv)
    return [png, csv]


def panels(table: pl.DataFrame, x: str, xlabel: str, names: Sequence[str], series: str | None,
           title: str) -> Any:
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, name in zip(axes.flat, names, strict=True):
        groups = table.partition_by(series, as_dict=True) if series else {("all",): table}
        for key, part in sorted(groups.items()):
            band(ax, part, x, name, str(key[0]))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(PANELS[name])
        ax.grid(alpha=0.3)
        if series:
            ax.legend(title=series)
    fig.suptitle(title)
    return fig


def fig4(frame: pl.DataFrame, out: Path) -> list[Path]:
    data = subset(frame, policy="ttc", scenario="right")
    table = metric_rows(data, ["config.ttc.threshold", "density"]) if data.height else pl.DataFrame()
    if table.is_empty() or table["ttc.threshold"].n_unique() < 2:
        return []
    table = table.filter(pl.col("density") == table["density"].mode()[0])
    fig = panels(table, "ttc.threshold", "TTC threshold (s)",
                 ["collision_rate", "success_rate", "time_to_cross_mean", "braking_time_mean"], None,
                 f"Fig. 4: TTC policy, right turn, density {table['density'][0]} (95% intervals)")
    return save(fig, table, out, "fig4_ttc_threshold")


FIG5_DENSITY = 0.2


def fig5(frame: pl.DataFrame, out: Path) -> list[Path]:
    right = subset(frame, scenario="right", density=FIG5_DENSITY)  # Fig. 5 is at Table I's density
    ttc = metric_rows(subset(right, policy="ttc"), ["policy", "config.ttc.threshold"]) if right.height else None
    pomcp = subset(right, policy="pomcp")
    pomcp_rows = metric_rows(pomcp, ["policy", "config.reward.maintain"]) if pomcp.height else None
    if ttc is None or ttc.height + (pomcp_rows.height if pomcp_rows is not None else 0) < 3:
        return []
    fig, ax = plt.subplots(figsize=(7, 5))
    tables = []
    for table, key, label in ((ttc, "ttc.threshold", "TTC (threshold, s)"),
                              (pomcp_rows, "reward.maintain", "POMCP (action cost)")):
        if table is None or table.is_empty():
            continue
        t = table.filter(pl.col("time_to_cross_mean").is_not_null()).sort("time_to_cross_mean")
        # max(0, ...): a Wilson bound of a zero rate can sit a rounding error above it.
        xerr = [[max(0.0, m - lo) for m, lo in zip(t["time_to_cross_mean"], t["time_to_cross_mean_lo"].fill_null(
                    t["time_to_cross_mean"]), strict=True)],
                [max(0.0, hi - m) for m, hi in zip(t["time_to_cross_mean"], t["time_to_cross_mean_hi"].fill_null(
                    t["time_to_cross_mean"]), strict=True)]]
        yerr = [[max(0.0, 100 * (m - lo)) for m, lo in zip(t["collision_rate"], t["collision_rate_lo"], strict=True)],
                [max(0.0, 100 * (hi - m)) for m, hi in zip(t["collision_rate"], t["collision_rate_hi"], strict=True)]]
        ax.errorbar(t["time_to_cross_mean"], [100 * v for v in t["collision_rate"]], xerr=xerr, yerr=yerr,
                    marker="o", capsize=3, label=label)
        for x, y, k in zip(t["time_to_cross_mean"], t["collision_rate"], t[key], strict=True):
            ax.annotate(f"{k:g}", (x, 100 * y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        tables.append(t.rename({key: "parameter"}).with_columns(pl.lit(key).alias("parameter_name")))
    ax.set_xlabel("mean time to cross (s)")
    ax.set_ylabel("collision rate (%)")
    ax.set_title("Fig. 5: collision rate vs time to cross, right turn (95% intervals)")
    ax.grid(alpha=0.3)
    ax.legend()
    return save(fig, pl.concat(tables, how="diagonal_relaxed"), out, "fig5_tradeoff")


def fig6(frame: pl.DataFrame, out: Path) -> list[Path]:
    data = subset(frame, scenario="right").filter(pl.col("policy").is_in(["ttc", "pomcp"]))
    if data.is_empty():
        return []
    # the paper's policies at their chosen settings: TTC threshold 4.5 s, Table III costs
    data = data.filter((pl.col("policy") != "ttc") | (pl.col("config.ttc.threshold") == 4.5))
    data = data.filter((pl.col("policy") != "pomcp") | (pl.col("config.reward.maintain") == -4.99))
    table = metric_rows(data, ["policy", "density"])
    if table["density"].n_unique() < 2:
        return []
    fig = panels(table, "density", "traffic density (vehicles entering per s)",
                 ["success_rate", "time_to_cross_mean", "braking_time_mean", "waiting_time_mean"], "policy",
                 "Fig. 6: metrics against traffic density, right turn (95% intervals)")
    return save(fig, table, out, "fig6_density")


BEYOND_DENSITIES = (0.2, 0.5)
POMCPOW_WEIGHTS = ("pomcpow.politeness", "pomcpow.waiting_cost", "pomcpow.braking_cost", "pomcpow.drivers.max_decel")
# Settings a label names only when off their default (short name: field)
POMCPOW_EXTRAS = {"ym": "pomcpow.drivers.yield_margin", "rt": "pomcpow.rollout_threshold",
                  "gap": "pomcpow.entry_gap"}


def setting_label(table: pl.DataFrame) -> pl.Expr:
    """"pomcpow p= w= b= d=" (politeness, waiting cost, braking cost, counted-on braking), then each
    of POMCPOW_EXTRAS that is off its default."""
    defaults = config_defaults()
    parts: list[pl.Expr] = [pl.format("pomcpow p={} w={} b={} d={}", *(pl.col(k) for k in POMCPOW_WEIGHTS))]
    for short, key in POMCPOW_EXTRAS.items():
        if key in table.columns:
            parts.append(pl.when(pl.col(key) != defaults[f"config.{key}"])
                         .then(pl.format(" {}={}", pl.lit(short), pl.col(key))).otherwise(pl.lit("")))
    return pl.concat_str(parts)


def tradeoff_table(frame: pl.DataFrame) -> pl.DataFrame:
    """Per turn, density and setting (a TTC threshold, or pomcpow weights and counted-on braking):
    the metrics with their intervals, and a `label` naming the setting."""
    tables = []
    ttc = subset(frame, policy="ttc")
    if ttc.height:
        t = metric_rows(ttc, ["policy", "scenario", "density", "config.ttc.threshold"])
        tables.append(t.with_columns(pl.format("TTC {}", pl.col("ttc.threshold")).alias("label")))
    ours = subset(frame, policy="pomcpow")
    if ours.height:
        keys = [*POMCPOW_WEIGHTS, *POMCPOW_EXTRAS.values()]
        t = metric_rows(ours, ["policy", "scenario", "density", *keys])
        tables.append(t.with_columns(setting_label(t).alias("label")))
    return pl.concat(tables, how="diagonal_relaxed") if tables else pl.DataFrame()


def _dominators(ours: pl.DataFrame, ttc: dict[str, Any], braking: str) -> pl.DataFrame:
    """pomcpow settings at least as fast as this TTC setting, at least as often successful, with no
    more of `braking` (a mean column), fastest first."""
    if braking not in ours.columns or ttc.get(braking) is None:
        return ours.clear()
    return ours.filter((pl.col("time_to_cross_mean") <= ttc["time_to_cross_mean"])
                       & (pl.col(braking) <= ttc[braking])
                       & (pl.col("success_rate") >= ttc["success_rate"])).sort("time_to_cross_mean")


def dominance(table: pl.DataFrame) -> pl.DataFrame:
    """For every collision-free TTC setting of each turn and density: the collision-free pomcpow
    settings at least as fast (mean time to cross), at least as often successful, that impose no more
    braking (mean braking time, the paper's), the fastest of them named (`dominated_by`, null when
    none does; a setting is labelled by its politeness p, waiting cost w, braking cost b and
    counted-on braking d). The same verdict on the braking of cars within the sensor's range
    (`dominated_by_near`: the paper's braking time less the cars that brake far out whatever the ego
    does, which a slower policy gathers more of). Waiting imposed is set beside it, not part of it:
    `also_waiting` says whether the named setting imposes no more of it either."""
    rows = []
    for (scenario, density), cell in table.group_by(["scenario", "density"], maintain_order=True):
        safe = cell.filter(pl.col("collision_rate") == 0.0)
        ours = safe.filter(pl.col("policy") == "pomcpow")
        for ttc in safe.filter(pl.col("policy") == "ttc").sort("ttc.threshold").iter_rows(named=True):
            best = _dominators(ours, ttc, "braking_time_mean")
            near = _dominators(ours, ttc, "braking_near_mean")
            first = best.row(0, named=True) if best.height else {}
            rows.append({"scenario": scenario, "density": density, "ttc_threshold": ttc["ttc.threshold"],
                         "ttc_time_to_cross": ttc["time_to_cross_mean"], "ttc_braking": ttc["braking_time_mean"],
                         "ttc_success": ttc["success_rate"], "dominating_settings": best.height,
                         "dominated_by": first.get("label"), "by_time_to_cross": first.get("time_to_cross_mean"),
                         "by_braking": first.get("braking_time_mean"),
                         "ttc_braking_near": ttc.get("braking_near_mean"),
                         "dominated_by_near": near["label"][0] if near.height else None,
                         "by_braking_near": near["braking_near_mean"][0] if near.height else None,
                         "ttc_waiting": ttc["waiting_time_mean"], "by_waiting": first.get("waiting_time_mean"),
                         "also_waiting": (bool(first["waiting_time_mean"] <= ttc["waiting_time_mean"])
                                          if first else None)})
    return pl.DataFrame(rows, infer_schema_length=None)


def beyond_tradeoff(frame: pl.DataFrame, out: Path) -> list[Path]:
    """Time to cross against braking imposed, per turn and density: the TTC family (a line through its
    thresholds) and pomcpow over its politeness and braking weights; a hollow marker is a setting
    that collided. Also the dominance table (beyond_dominance.csv)."""
    frame = frame.filter(pl.col("density").is_in(BEYOND_DENSITIES))
    table = tradeoff_table(frame)
    if table.is_empty() or "pomcpow.politeness" not in table.columns or subset(table, policy="ttc").height < 2:
        return []
    cells = sorted({(r["scenario"], r["density"]) for r in table.select("scenario", "density").iter_rows(named=True)})
    fig, axes = plt.subplots(1, len(cells), figsize=(5.5 * len(cells), 5), squeeze=False)
    for ax, (scenario, density) in zip(axes.flat, cells, strict=True):
        cell = subset(table, scenario=scenario, density=density)
        for policy, style in (("ttc", "-o"), ("pomcpow", "s")):
            part = subset(cell, policy=policy).filter(pl.col("time_to_cross_mean").is_not_null())
            part = part.sort("ttc.threshold") if policy == "ttc" else part
            if part.is_empty():
                continue
            line = ax.plot(part["braking_time_mean"], part["time_to_cross_mean"], style, label=policy)[0]
            for r in part.iter_rows(named=True):
                hollow = r["collision_rate"] > 0
                ax.plot([r["braking_time_mean"]], [r["time_to_cross_mean"]], style[-1], color=line.get_color(),
                        markerfacecolor="white" if hollow else line.get_color())
                note = r["label"].removeprefix("TTC ").removeprefix("pomcpow ")
                if hollow:
                    note += f" ({100 * r['collision_rate']:.1f}% coll.)"
                ax.annotate(note, (r["braking_time_mean"], r["time_to_cross_mean"]), textcoords="offset points",
                            xytext=(4, 3), fontsize=7)
        ax.set_xlabel("braking imposed on traffic (s, mean)")
        ax.set_ylabel("time to cross (s, mean)")
        ax.set_title(f"{scenario} turn, density {density:g}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("TTC thresholds against pomcpow's weights (hollow: collided)")
    written = save(fig, table, out, "beyond_tradeoff")
    check = dominance(table)
    check.write_csv(out / "beyond_dominance.csv")
    return [*written, out / "beyond_dominance.csv"]


def error_curve(paths: Sequence[Path]) -> pl.DataFrame:
    """Mean prediction error and its 95% interval per horizon, over the recordings."""
    from analysis.prediction import load_errors

    errors = load_errors(list(paths)[:MAX_PREDICTION_FILES])
    curve = errors.group_by("horizon").agg(pl.col("seconds").first(), pl.col("error").mean().alias("mean_m"),
                                           pl.col("error").std().alias("sd_m"), pl.len().alias("n"))
    half = Z95 * pl.col("sd_m") / pl.col("n").cast(pl.Float64).sqrt()
    return curve.with_columns((pl.col("mean_m") - half).alias("lo_m"), (pl.col("mean_m") + half).alias("hi_m")
                              ).sort("horizon")


def prediction_figure(dirs: Sequence[Path], frame: pl.DataFrame, out: Path) -> list[Path]:
    fig, ax = plt.subplots(figsize=(7, 5))
    tables = []
    for d in dirs:
        label = f"{Path(d).name}"
        try:
            curve = error_curve(run_recordings(Path(d))).with_columns(pl.lit(label).alias("run"))
        except Exception:  # noqa: BLE001 - a run without prediction errors is skipped
            continue
        ax.plot(curve["seconds"], curve["mean_m"], marker=".", label=label)
        ax.fill_between(curve["seconds"], curve["lo_m"], curve["hi_m"], alpha=0.2)
        tables.append(curve)
    if not tables:
        plt.close(fig)
        return []
    ax.scatter([PAPER_HORIZON_S], [PAPER_ERROR_M], marker="*", s=200, color="k", zorder=5,
               label="paper: 2.15 m at 2.5 s")
    ax.set_xlabel("prediction horizon (s)")
    ax.set_ylabel("mean position error (m)")
    ax.set_title("Prediction error against horizon (95% intervals of the mean)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, pl.concat(tables), out, "prediction_error")


# What each figure needs from the runs: said for every figure that is skipped.
NEEDS = {
    "fig4": "TTC runs on the right turn at two or more ttc.threshold values",
    "fig5": "right-turn runs at density 0.2: TTC at several thresholds and POMCP at several reward.maintain "
            "costs, three settings or more in all",
    "fig6": "TTC (threshold 4.5 s) or POMCP (Table III costs) runs on the right turn at two or more densities",
    "beyond_tradeoff": "runs at density 0.2-0.4 of TTC at two or more thresholds and of pomcpow over "
                       "pomcpow.politeness",
    "prediction": "runs whose recordings hold /prediction_error",
}


def figures_and_skips(dirs: Sequence[Path], out: Path) -> tuple[list[Path], list[tuple[str, str]]]:
    """Every figure the runs can support (the files written), and each one skipped with why."""
    frame = episodes([Path(d) for d in dirs])
    written: list[Path] = []
    skipped: list[tuple[str, str]] = []
    makers = {"fig4": fig4, "fig5": fig5, "fig6": fig6, "beyond_tradeoff": beyond_tradeoff,
              "prediction": lambda f, o: prediction_figure(dirs, f, o)}
    for name, make in makers.items():
        files = make(frame, out)
        written += files
        if not files:
            skipped.append((name, f"needs {NEEDS[name]}"))
    return written, skipped


def write_figures(dirs: Sequence[Path], out: Path) -> list[Path]:
    """Every figure the runs can support; returns the files written."""
    return figures_and_skips(dirs, out)[0]


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(x)
