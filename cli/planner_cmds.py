"""`intersect bench planner`: POMCP latency at the paper's settings against bare compiled rollouts."""

from __future__ import annotations

from typing import Annotated

import typer

from cli.errors import fail, guarded
from cli.groups import bench_group


def bench_planner(
    queries: Annotated[int, typer.Option(help="Tree queries per decision (Table II: 2000)")] = 2000,
    repeats: Annotated[int, typer.Option(help="Decisions to time")] = 30,
    scenario: Annotated[str, typer.Option(help="right or left")] = "right",
    policy: Annotated[str, typer.Option(help="pomcp (the paper's) or pomcpow (beyond it)")] = "pomcp",
    cold: Annotated[bool, typer.Option(help="Also time a fresh process's first decision")] = True,
    format: Annotated[str, typer.Option("--format", help="table or json")] = "table",
    blind: Annotated[float, typer.Option(help="pomcpow: every track's Pr(blind) (a kind posterior; 0: none)")] = 0.0,
) -> None:
    """Median and p95 planning latency from a fixed 6-track belief, after compilation."""
    if format not in ("table", "json"):
        fail(f"--format {format}: use table or json")
    if not 1 <= queries <= 100_000:
        fail(f"--queries {queries}: give 1 to 100000 (planner.queries' range)")
    if not 1 <= repeats <= 10_000:
        fail(f"--repeats {repeats}: give 1 to 10000")
    if scenario not in ("right", "left"):
        fail(f"unknown scenario {scenario!r}: use right or left")
    if policy not in ("pomcp", "pomcpow"):
        fail(f"unknown policy {policy!r}: the planner bench takes pomcp or pomcpow")
    if not 0.0 <= blind <= 1.0 or (blind > 0.0 and policy != "pomcpow"):
        fail(f"--blind {blind}: give a probability in [0, 1], with --policy pomcpow")
    from intersect.policies.bench import bench_planner as run
    from intersect.policies.bench import bench_pomcpow, format_result

    if policy == "pomcp":
        result = run(queries=queries, repeats=repeats, scenario=scenario, measure_cold=cold)
    else:
        result = bench_pomcpow(queries=queries, repeats=repeats, scenario=scenario, measure_cold=cold, blind=blind)
    print(format_result(result, format == "json"))


def register(app: typer.Typer) -> None:
    bench_group(app).command("planner")(guarded(bench_planner))
