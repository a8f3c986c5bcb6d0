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


def without_retired(episodes: pl.DataFrame, keys: Sequence[str]) -> pl.DataFrame:
    """Config columns `keys` null where they hold a removed key at the behaviour that was kept
    (intersect.config.RETIRED: a recording made while `world.idm.sigma` existed, at 0.0, ran as
    today's code runs): such a value neither names nor splits a group, as `intersect compare`
    pairs such runs. A retired variant's other value still splits."""
    from intersect.config import ANY, RETIRED

    cleared = []
    for key in keys:
        kept = RETIRED.get(key.removeprefix("config."), None) if key.startswith("config.") else None
        if kept is None or key not in episodes.columns:
            continue
        same = pl.lit(True) if kept is ANY else pl.col(key) == pl.lit(kept)
        cleared.append(pl.when(same).then(None).otherwise(pl.col(key)).alias(key))
    return episodes.with_columns(cleared) if cleared else episodes


# occlusion holds creep's settings but also the world's occluders and pomcpow's hidden cars: every
# policy's episodes depend on it.
SHARED_SECTIONS = ("occlusion",)


def own_sections(policy: str) -> set[str]:
    """The config sections that configure a built-in policy: its settings' and its decision period's."""
    from intersect.config import BUILT_IN

    built_in = BUILT_IN.get(policy)
    if built_in is None:
        return set()
    return {s for s in (built_in.section, built_in.period.split(".")[0]) if s is not None}


def policy_sections() -> set[str]:
    """The config sections that configure one policy or another (and nothing else)."""
    from intersect.config import BUILT_IN

    return {s for p in BUILT_IN for s in own_sections(p)} - set(SHARED_SECTIONS)


def without_foreign(episodes: pl.DataFrame, keys: Sequence[str]) -> pl.DataFrame:
    """Config columns `keys` null where they configure a policy other than the episode's own (a TTC
    episode's `pomcpow.kind_belief`): such a value did not shape the episode, so it neither names nor
    splits its group."""
    if "policy" not in episodes.columns:
        return episodes
    policies = episodes["policy"].unique().to_list()
    foreign = []
    for key in keys:
        section = key.removeprefix("config.").split(".")[0]
        if not key.startswith("config.") or key not in episodes.columns or section not in policy_sections():
            continue
        owners = [p for p in policies if section in own_sections(p)]
        if len(owners) < len(policies):
            foreign.append(pl.when(pl.col("policy").is_in(owners)).then(pl.col(key)).otherwise(None).alias(key))
    return episodes.with_columns(foreign) if foreign else episodes


def with_run(episodes: pl.DataFrame) -> pl.DataFrame:
    """The frame with a `run` column: each episode's run directory (its file's grandparent)."""
    if "run" in episodes.columns or "file" not in episodes.columns:
        return episodes
    return episodes.with_columns(pl.col("file").map_elements(lambda f: str(Path(f).parent.parent),
                                                             return_dtype=pl.String).alias("run"))


def config_columns(episodes: pl.DataFrame) -> list[str]:
    return [c for c in episodes.columns if c.startswith("config.")]


def differing_fields(episodes: pl.DataFrame, keys: Sequence[str]) -> list[str]:
    """The recorded config fields (`config.<key>`) that differ between episodes of one group by `keys`."""
    fields = [c for c in config_columns(episodes) if c not in keys]
    if not fields or episodes.height == 0:
        return []
    counts = episodes.group_by(list(keys)).agg([pl.col(c).n_unique() for c in fields]) if keys else \
        episodes.select([pl.col(c).n_unique() for c in fields])
    return [c for c in fields if counts[c].max() > 1]  # type: ignore[operator]


def group_columns(episodes: pl.DataFrame, by: Sequence[str]) -> list[str]:
    """The frame's columns for the dotted config fields `by` (KeyError naming an unknown one); a
    config field no recording holds is its default's column (with_defaults); `run` is the run
    directory."""
    defaults = config_defaults()
    keys = [k if k in episodes.columns or k == "run" else f"config.{k}" for k in by]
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


def split_keys(episodes: pl.DataFrame, by: Sequence[str]) -> tuple[list[str], list[str]]:
    """The group columns for `by`, and after them every recorded config field that still differs
    within a group (so that no row mixes configurations); the second list names the latter."""
    episodes = with_run(episodes)
    keys = group_columns(episodes, by)
    columns = list(dict.fromkeys(config_columns(episodes) + keys))
    episodes = without_retired(without_foreign(with_defaults(episodes, columns), columns), columns)
    added = differing_fields(episodes, keys)
    return keys + added, added


def group_metrics(episodes: pl.DataFrame, by: Sequence[str] = DEFAULT_GROUPS,
                  split: bool = False) -> list[dict[str, Any]]:
    """The columns of Table IV per group, with N and 95% intervals. Rates are fractions in [0, 1].
    With `split`, groups are split further by every recorded config field that differs within
    them (split_keys), so that no row mixes configurations.

    ego_at_fault_rate is over all episodes of the group; min_ttc/min_pet means are over the episodes
    where a conflict existed (their `_n` says how many)."""
    episodes = with_run(episodes)
    keys = split_keys(episodes, by)[0] if split else group_columns(episodes, by)
    columns = list(dict.fromkeys(config_columns(episodes) + keys)) if split else keys
    episodes = without_retired(without_foreign(with_defaults(episodes, columns), columns), columns)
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
