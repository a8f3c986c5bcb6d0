"""Per-episode metric rows aggregated into the columns of Table IV, per group, with N and 95%
intervals (analysis.statistics)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from analysis.metrics import episode_row
from analysis.statistics import mean_ci, wilson


def episodes_frame(paths: Iterable[Path]) -> pl.DataFrame:
    """Per-episode metrics of many recordings, read one by one (analysis.cache does it in parallel)."""
    return rows_frame([episode_row(p) for p in paths])


def rows_frame(rows: list[dict[str, Any]]) -> pl.DataFrame:
    return pl.DataFrame(rows, infer_schema_length=None)


DEFAULT_GROUPS = ("policy", "scenario", "density")
RATES = ("collision", "success", "timeout", "ego_at_fault", "collision_unseen")
NON_NEGATIVE = (0.0, math.inf)  # the support of every one of MEANS: times, gaps and magnitudes
MEANS = ("time_to_cross", "braking_time", "waiting_time", "duration", "min_ttc", "min_pet", "ego_max_decel",
         "ego_max_abs_jerk", "braking_near", "traffic_max_decel", "creep_time", "creep_distance",
         "visible_eastbound", "visible_westbound")


def config_defaults() -> dict[str, Any]:
    """Every config field's default as `config.<dotted key>`."""
    from intersect.config import EpisodeConfig, dotted, to_dict

    return {f"config.{k}": v for k, v in dotted(to_dict(EpisodeConfig(), full=True)).items()}


def with_defaults(episodes: pl.DataFrame, keys: Sequence[str]) -> pl.DataFrame:
    """Config columns `keys` with each missing value (a recording made before its field existed)
    as the field's default: every
    field is added with the default that keeps the behaviour from before it, so such a recording
    ran with the default."""
    defaults = config_defaults()
    fills = []
    for k in keys:
        if k not in defaults or isinstance(defaults[k], list):
            continue
        if k not in episodes.columns:
            fills.append(pl.lit(defaults[k]).alias(k))
        elif episodes[k].null_count():
            fills.append(pl.col(k).fill_null(pl.lit(defaults[k])))
    return episodes.with_columns(fills) if fills else episodes


def group_columns(episodes: pl.DataFrame, by: Sequence[str]) -> list[str]:
    """The frame's columns for the dotted config fields `by` (KeyError naming an unknown one); a
    config field no recording holds is its default's column (with_defaults)."""
    defaults = config_defaults()
    keys = [k if k in episodes.columns else f"config.{k}" for k in by]
    missing = [k for k in keys if k not in episodes.columns and k not in defaults]
    if missing:
        raise KeyError(f"cannot group by {missing[0].removeprefix('config.')!r}: not a recorded field")
    return keys


def _none(x: float) -> float | None:
    return None if math.isnan(x) else x


def rate_fields(name: str, flags: pl.Series, n: int) -> dict[str, Any]:
    k = int(flags.fill_null(False).sum())
    lo, hi = wilson(k, n)
    return {f"{name}_rate": k / n, f"{name}_rate_ci": [lo, hi]}


def mean_fields(name: str, values: pl.Series) -> dict[str, Any]:
    finite = values.cast(pl.Float64).filter(values.is_not_null() & values.cast(pl.Float64).is_finite())
    m, lo, hi = mean_ci(finite.to_list(), NON_NEGATIVE)
    return {f"{name}_mean": _none(m), f"{name}_mean_ci": [_none(lo), _none(hi)], f"{name}_n": finite.len()}


def group_metrics(episodes: pl.DataFrame, by: Sequence[str] = DEFAULT_GROUPS) -> list[dict[str, Any]]:
    """The columns of Table IV per group, with N and 95% intervals. Rates are fractions in [0, 1].

    ego_at_fault_rate is over all episodes of the group; min_ttc/min_pet means are over the episodes
    where a conflict existed (their `_n` says how many)."""
    keys = group_columns(episodes, by)
    episodes = with_defaults(episodes, keys)
    out = []
    for group_key, group in episodes.sort(keys).group_by(keys, maintain_order=True):
        n = group.height
        row: dict[str, Any] = dict(zip([k.removeprefix("config.") for k in keys], group_key, strict=True))
        for name in DEFAULT_GROUPS:
            if name not in row:
                values = group[name].unique().to_list()
                row[name] = values[0] if len(values) == 1 else "mixed"
        row["episodes"] = n
        for name in RATES:
            if name in group.columns:  # collision_unseen: rows made by other tools may lack it
                row.update(rate_fields(name, group[name], n))
        for name in MEANS:
            if name in group.columns:
                row.update(mean_fields(name, group[name]))
        out.append(row)
    return out
