"""Command groups shared by several command modules."""

from __future__ import annotations

import typer


def bench_group(app: typer.Typer) -> typer.Typer:
    """The app's `bench` group (`intersect bench planner|recording`), made by whoever asks first."""
    for group in app.registered_groups:
        if group.name == "bench" and group.typer_instance is not None:
            return group.typer_instance
    bench = typer.Typer(no_args_is_help=True, help="Benchmarks.")
    app.add_typer(bench, name="bench")
    return bench
