"""Two runs on the same traffic, episode by episode: pairs by episode seed, paired differences with
95% Student-t intervals, exact McNemar tests on collision and success, and the episodes whose
outcome differs (docs/metrics.md, "Comparing two runs").

An episode's seed fixes SUMO's arrivals and drivers and the sensor's noise, so the two episodes of a
pair start in the same traffic; once the two egos act differently the traffic reacts differently
(cars brake or queue for one ego and not the other), so a pair shares its arrivals, not its whole
history. Differences are B minus A.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from analysis.statistics import t95
from intersect.config import dotted, from_recorded, retired_variants, to_dict
from intersect.occlusion import scene_of
from recordings.format.run import RunDirectory

DIFF_METRICS = ("time_to_cross", "braking_time", "waiting_time", "duration", "braking_near", "traffic_max_decel")
PAIR_COLUMNS = ("seed", "episode_id", "file", "policy", "scenario", "density", "outcome", "collision", "success",
                *DIFF_METRICS)


class CompareError(Exception):
    """The two runs cannot be compared; the message says why."""


@dataclass(frozen=True)
class PairedDiff:
    """Mean of the paired differences B - A and its 95% Student-t interval, over `n` pairs."""

    mean: float | None
    ci: tuple[float | None, float | None]
    n: int


@dataclass(frozen=True)
class OutcomeChange:
    seed: int
    episode_a: str
    episode_b: str
    outcome_a: str
    outcome_b: str
    file_a: str
    file_b: str
    command: str


@dataclass
class Comparison:
    run_a: str
    run_b: str
    policy_a: str
    policy_b: str
    pairs: int
    unpaired_a: int
    unpaired_b: int
    diffs: dict[str, PairedDiff]
    collision: dict[str, int]  # "a", "b": collisions; "a_only", "b_only": discordant pairs
    success: dict[str, int]
    collision_mcnemar_p: float
    success_mcnemar_p: float
    outcome_changes: list[OutcomeChange] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"run_a": self.run_a, "run_b": self.run_b, "policy_a": self.policy_a,
                               "policy_b": self.policy_b, "pairs": self.pairs, "unpaired_a": self.unpaired_a,
                               "unpaired_b": self.unpaired_b}
        for name, d in self.diffs.items():
            out[f"{name}_diff_mean"] = d.mean
            out[f"{name}_diff_ci"] = list(d.ci)
            out[f"{name}_diff_n"] = d.n
        out.update({"collision": self.collision, "success": self.success,
                    "collision_mcnemar_p": self.collision_mcnemar_p, "success_mcnemar_p": self.success_mcnemar_p,
                    "outcome_changes": [asdict(c) for c in self.outcome_changes]})
        return out


def paired_diff(a: Sequence[float], b: Sequence[float]) -> PairedDiff:
    """Mean of b - a and its 95% Student-t interval (n - 1 degrees of freedom); no interval below 2 pairs."""
    d = [y - x for x, y in zip(a, b, strict=True)]
    n = len(d)
    if n == 0:
        return PairedDiff(None, (None, None), 0)
    m = sum(d) / n
    if n < 2:
        return PairedDiff(m, (None, None), 1)
    sd = math.sqrt(sum((x - m) ** 2 for x in d) / (n - 1))
    half = t95(n - 1) * sd / math.sqrt(n)
    return PairedDiff(m, (m - half, m + half), n)


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs (a yes and b no; a no and b yes):
    under no difference each discordant pair is a fair coin, so p = 2 P[Binomial(n, 1/2) <= min],
    capped at 1 (1 when no pair is discordant)."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


def pair_frame(a: pl.DataFrame, b: pl.DataFrame) -> pl.DataFrame:
    """One row per seed present in both runs, columns suffixed _a and _b."""
    for name, frame in (("A", a), ("B", b)):
        dup = frame["seed"].is_duplicated()
        if dup.any():
            raise CompareError(f"run {name} holds several episodes of seed {frame['seed'].filter(dup)[0]}: "
                               "compare two single runs")
    cols = [c for c in PAIR_COLUMNS if c in a.columns and c in b.columns]
    left = a.select(cols).rename({c: f"{c}_a" for c in cols if c != "seed"})
    right = b.select(cols).rename({c: f"{c}_b" for c in cols if c != "seed"})
    return left.join(right, on="seed", how="inner").sort("episode_id_a")


def open_both_command(file_a: str, file_b: str) -> str:
    """The command that opens the two episodes of a pair in one viewer (the .rrd when there is one)."""
    return f"intersect view {_episode_file(file_a)} {_episode_file(file_b)}"


def _episode_file(mcap: str) -> str:
    rrd = Path(mcap).with_suffix(".rrd")
    return str(rrd if rrd.is_file() else Path(mcap))


def _single(frame: pl.DataFrame, column: str) -> str:
    values = frame[column].unique().to_list()
    return str(values[0]) if len(values) == 1 else "mixed"


def compare_frames(a: pl.DataFrame, b: pl.DataFrame, run_a: str = "A", run_b: str = "B") -> Comparison:
    """The paired comparison of two runs' per-episode rows (analysis.metrics.episode_row)."""
    pairs = pair_frame(a, b)
    if pairs.is_empty():
        raise CompareError(f"{run_a} and {run_b} share no episode seed: pair runs made with the same --seed")
    diffs = {}
    for name in DIFF_METRICS:
        both = pairs.filter(pl.col(f"{name}_a").is_not_null() & pl.col(f"{name}_b").is_not_null())
        diffs[name] = paired_diff(both[f"{name}_a"].cast(pl.Float64).to_list(),
                                  both[f"{name}_b"].cast(pl.Float64).to_list())
    tables = {flag: _discordant(pairs, flag) for flag in ("collision", "success")}
    changes = [OutcomeChange(r["seed"], r["episode_id_a"], r["episode_id_b"], r["outcome_a"], r["outcome_b"],
                             r["file_a"], r["file_b"], open_both_command(r["file_a"], r["file_b"]))
               for r in pairs.filter(pl.col("outcome_a") != pl.col("outcome_b")).iter_rows(named=True)]
    return Comparison(run_a, run_b, _single(a, "policy"), _single(b, "policy"), pairs.height,
                      a.height - pairs.height, b.height - pairs.height, diffs, tables["collision"],
                      tables["success"], mcnemar_exact(tables["collision"]["a_only"], tables["collision"]["b_only"]),
                      mcnemar_exact(tables["success"]["a_only"], tables["success"]["b_only"]), changes)


def _discordant(pairs: pl.DataFrame, flag: str) -> dict[str, int]:
    a, b = pairs[f"{flag}_a"].fill_null(False), pairs[f"{flag}_b"].fill_null(False)
    return {"a": int(a.sum()), "b": int(b.sum()), "a_only": int((a & ~b).sum()), "b_only": int((~a & b).sum())}


def recorded_world(run: Path) -> dict[str, Any]:
    """A run's `world` fields as this code reads its config (a field recorded before it existed at
    the default that keeps the old behaviour, a retired key at the behaviour kept, an occlusion
    preset as the junction it draws: `scene_of`), and every retired variant it set (which no field
    of today's can say)."""
    data = RunDirectory(run).manifest()["config"]
    world = dotted(to_dict(from_recorded(data))["world"])
    if "occlusion" in world:  # urban_traffic's junction and traffic are urban's
        world["occlusion"] = scene_of(world["occlusion"])
    return {**world, **{f"retired {v}": True for v in retired_variants(data) if v.startswith("world.")}}


def same_traffic(run_a: Path, run_b: Path) -> None:
    """CompareError unless A and B are two runs of one world (pairs by seed are then the same
    traffic): not one directory twice, and no `world` field different (its density, say)."""
    if Path(run_a).resolve() == Path(run_b).resolve():
        raise CompareError(f"{run_a} and {run_b} are the same run: compare two different runs")
    world_a, world_b = (recorded_world(Path(r)) for r in (run_a, run_b))
    for key in sorted(set(world_a) | set(world_b)):
        if world_a.get(key) != world_b.get(key):
            raise CompareError(f"{run_a} and {run_b} were not run on the same traffic: world.{key} is "
                               f"{world_a.get(key)!r} in A and {world_b.get(key)!r} in B; compare runs of one world")


def compare_runs(run_a: Path, run_b: Path) -> Comparison:
    from analysis.cache import episodes, with_current_files

    same_traffic(run_a, run_b)
    return compare_frames(with_current_files(episodes([run_a]), run_a), with_current_files(episodes([run_b]), run_b),
                          str(run_a), str(run_b))


# -- rendering -----------------------------------------------------------------------------------

LABELS = {"time_to_cross": "time to cross (s), both succeed", "braking_time": "braking imposed (s)",
          "waiting_time": "waiting imposed (s)", "duration": "duration (s)",
          "braking_near": "braking within sensor range (s)", "traffic_max_decel": "traffic peak deceleration (m/s2)"}


def _num(x: float | None, spec: str = "+.3f") -> str:
    return "-" if x is None else format(x, spec)


def summary_rows(c: Comparison) -> list[list[str]]:
    """[quantity, pairs, B - A mean, 95% interval] rows, then the McNemar rows."""
    rows = [[LABELS[k], str(d.n), _num(d.mean), f"[{_num(d.ci[0])}, {_num(d.ci[1])}]"] for k, d in c.diffs.items()]
    for flag, p in (("collision", c.collision_mcnemar_p), ("success", c.success_mcnemar_p)):
        t = getattr(c, flag)
        rows.append([f"{flag} count A -> B (A only / B only)", str(c.pairs), f"{t['a']} -> {t['b']}",
                     f"{t['a_only']} / {t['b_only']}, exact McNemar p = {p:.3g}"])
    return rows


def render_markdown(c: Comparison) -> str:
    lines = [f"A: `{c.run_a}` ({c.policy_a}); B: `{c.run_b}` ({c.policy_b}); {c.pairs} pairs by seed "
             f"({c.unpaired_a} of A and {c.unpaired_b} of B unpaired). Differences are B - A.", "",
             "| quantity | pairs | B - A | 95% interval / test |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(r) + " |" for r in summary_rows(c)]
    if c.outcome_changes:
        lines += ["", "| seed | episode A | outcome A | episode B | outcome B | open both |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {o.seed} | {o.episode_a} | {o.outcome_a} | {o.episode_b} | {o.outcome_b} | `{o.command}` |"
                  for o in c.outcome_changes]
    return "\n".join(lines) + "\n"


def render_table(c: Comparison, width: int) -> str:
    import io

    from rich.console import Console
    from rich.table import Table

    console = Console(file=io.StringIO(), width=width, force_terminal=False)
    console.print(f"A: {c.run_a} ({c.policy_a})\nB: {c.run_b} ({c.policy_b})\n{c.pairs} pairs by seed "
                  f"({c.unpaired_a} of A, {c.unpaired_b} of B unpaired); differences are B - A")
    table = Table(title="Paired comparison (95% t intervals)")
    for h in ("quantity", "pairs", "B - A", "95% interval / test"):
        table.add_column(h)
    for r in summary_rows(c):
        table.add_row(*r)
    console.print(table)
    if c.outcome_changes:
        console.print(f"{len(c.outcome_changes)} episodes whose outcome differs:")
        for o in c.outcome_changes:
            console.print(f"  seed {o.seed}: {o.episode_a} {o.outcome_a} -> {o.episode_b} {o.outcome_b}",
                          soft_wrap=True)
            console.print(f"    {o.command}", soft_wrap=True, highlight=False)
    else:
        console.print("no episode's outcome differs")
    return console.file.getvalue()  # type: ignore[attr-defined]
