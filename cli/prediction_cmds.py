"""`intersect prediction` (error against horizon over runs) and `intersect fit-belief` (the IMM fit)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from cli.errors import fail, guarded

FORMATS = ("table", "json")


MAX_ROUNDS = 100  # coordinate descent settles in a few rounds: more is a typo, not a request


def held_out(train: list[Path], holdout: list[Path] | None) -> list[Path]:
    """The held-out recordings, refused when any is also a training one (its error would be a
    training error reported as held out)."""
    from analysis.tables import recording_paths

    held = recording_paths(holdout) if holdout else []
    trained = {p.resolve() for p in train}
    shared = [p for p in held if p.resolve() in trained]
    if shared:
        fail(f"--holdout: {shared[0]} is also a training recording ({len(shared)} of {len(held)} held-out "
             "recordings are): hold out runs that are not trained on")
    return held


def _floats(text: str, name: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        fail(f"{name} {text!r}: give comma-separated numbers")
    if not values:
        fail(f"{name} {text!r}: give at least one number")
    return values


def _table(rows: list[dict[str, Any]], title: str) -> str:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for key in rows[0]:
        table.add_column(key, justify="left" if isinstance(rows[0][key], str) else "right")
    for row in rows:
        table.add_row(*[f"{v:.3f}" if isinstance(v, float) else str(v) for v in row.values()])
    console = Console(file=None, force_terminal=False, width=140)
    with console.capture() as capture:
        console.print(table)
    return capture.get()


def _check_plot_path(plot: Path | None) -> None:
    if plot is not None and not plot.parent.is_dir():
        fail(f"--plot {plot}: directory {plot.parent} does not exist")


def prediction(
    dirs: Annotated[list[Path], typer.Argument(help="Run directories")],
    format: Annotated[str, typer.Option("--format", help="table or json (JSON Lines: one object per horizon "
                                                          "and group; an empty result prints no line)")] = "table",
    by: Annotated[str, typer.Option(help="Breakdown: comma-separated model, speed_band, distance_band")] = "",
    plot: Annotated[Path | None, typer.Option(help="Write the curve (with the paper's 2.15 m) to this PNG")] = None,
) -> None:
    """Prediction error against horizon over runs: mean and 95th percentile per horizon.

    JSON: one object per line, per horizon (and per --by group): horizon, seconds, mean_m, p95_m, n.
    The table also shows the breakdowns by dominant model, speed band and distance band at 1, 4,
    10 and 15 steps.
    """
    import polars as pl

    from analysis.prediction import GROUPS, by_horizon, load_errors, plot_curve, records
    from analysis.tables import recording_paths

    if format not in FORMATS:
        fail(f"--format {format}: use {' or '.join(FORMATS)}")
    _check_plot_path(plot)
    groups = [b.strip() for b in by.split(",") if b.strip()]
    errors = load_errors(recording_paths(dirs))
    curve = by_horizon(errors, groups)
    if format == "json":
        sys.stdout.write("".join(json.dumps(r) + "\n" for r in records(curve)))
    else:
        title = "Prediction error (m) against horizon" + (f" by {', '.join(groups)}" if groups else "")
        sys.stdout.write(_table(records(curve), title))
        if not groups:
            for group in GROUPS:
                part = by_horizon(errors, [group]).filter(pl.col("horizon").is_in([1, 4, 10, 15]))
                sys.stdout.write(_table(records(part), f"by {group} at 1, 4, 10, 15 steps"))
    if plot is not None:
        plot_curve(errors, plot)


def fit_belief(
    dirs: Annotated[list[Path], typer.Argument(help="Training run directories")],
    holdout: Annotated[list[Path] | None, typer.Option(help="Held-out run directory (repeatable)")] = None,
    sigma_cv: Annotated[str, typer.Option(help="Grid of sigma_cv, comma-separated")] = "0.05,0.1,0.2,0.5,1.0",
    sigma_ca: Annotated[str, typer.Option(help="Grid of sigma_ca, comma-separated")] = "0.5,1,2,4,8",
    p_stay: Annotated[str, typer.Option(help="Grid of p_stay (per 0.25 s), comma-separated")] = "0.8,0.9,0.95,0.99",
    objective: Annotated[str, typer.Option(help="mean (over horizons 1..15) or h10 (at ten steps)")] = "mean",
    period: Annotated[float | None, typer.Option(help="Measurement period of the replay, s")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the replay's sensor noise")] = 0,
    workers: Annotated[int, typer.Option(help="Parallel processes")] = 1,
    top: Annotated[int, typer.Option(help="Rows of the sweep to print")] = 10,
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the whole result as JSON here")] = None,
) -> None:
    """Choose sigma_cv, sigma_ca, p_stay by replaying the IMM over recorded true trajectories."""
    from analysis.prediction import PAPER_HORIZON, fit, grid
    from analysis.tables import recording_paths
    from intersect.config import BeliefConfig

    if workers < 1:
        fail(f"--workers {workers}: give at least 1")
    if period is not None and period <= 0:
        fail(f"--period {period}: give a positive number of seconds")
    points = grid(_floats(sigma_cv, "--sigma-cv"), _floats(sigma_ca, "--sigma-ca"), _floats(p_stay, "--p-stay"))
    train = recording_paths(dirs)
    result = fit(train, points, BeliefConfig(), held_out(train, holdout), period=period, target=objective, seed=seed,
                 workers=workers)
    if json_out is not None:
        json_out.write_text(json.dumps(result, indent=1))
    ranked = sorted(result["rows"], key=lambda r: r["objective_m"])[:max(top, 1)]
    rows = [{"sigma_cv": r["sigma_cv"], "sigma_ca": r["sigma_ca"], "p_stay": r["p_stay"],
             "objective_m": r["objective_m"], "h1_m": r["mean_m"][0], "h4_m": r["mean_m"][3],
             "h10_m": r["mean_m"][PAPER_HORIZON - 1], "h15_m": r["mean_m"][-1]} for r in ranked]
    sys.stdout.write(_table(rows, f"fit on {result['train_trajectories']} trajectories of "
                                  f"{result['train_episodes']} episodes, objective {objective}, "
                                  f"period {result['period']} s (best {len(rows)} of {len(result['rows'])})"))
    print(f"chosen: sigma_cv={result['chosen']['sigma_cv']} sigma_ca={result['chosen']['sigma_ca']} "
          f"p_stay={result['chosen']['p_stay']}")
    if "holdout_chosen" in result:
        held = [{"horizon": k + 1, "seconds": (k + 1) * BeliefConfig().prediction_dt,
                 "chosen_mean_m": c, "base_mean_m": b, "n": n}
                for k, (c, b, n) in enumerate(zip(result["holdout_chosen"]["mean_m"],
                                                  result["holdout_base"]["mean_m"],
                                                  result["holdout_chosen"]["n"], strict=True))]
        sys.stdout.write(_table(held, f"held out: {result['holdout_trajectories']} trajectories of "
                                      f"{result['holdout_episodes']} episodes (base = current defaults)"))


def writable(tmp: Path) -> None:
    """Refuse, before a fit that takes minutes, an output the disk will not take (a read-only
    directory or file system): the partial file is created and removed again."""
    try:
        tmp.touch()
        tmp.unlink()
    except OSError as err:
        fail(f"--out: {tmp.parent} cannot be written ({err.strerror}): choose another directory")


def fit_model(
    dirs: Annotated[list[Path], typer.Argument(help="Training run directories (reactive traffic: pomcp, pomcpow)")],
    out: Annotated[Path, typer.Option(help="Write the fitted model here (JSON; `intersect run --config` takes it)")],
    holdout: Annotated[list[Path] | None, typer.Option(help="Held-out run directory (repeatable)")] = None,
    rounds: Annotated[int, typer.Option(help="Rounds of coordinate descent over the parameter grid")] = 2,
) -> None:
    """Fit the pomcpow planner's driver model (IDM and the reaction to the ego) to recorded traffic;
    with drivers of several kinds (world.kinds), also the mix and the kind belief's parameters."""
    from analysis import kind_fit
    from analysis.drivers import fit, overrides
    from analysis.tables import recording_paths

    if not 1 <= rounds <= MAX_ROUNDS:
        fail(f"--rounds {rounds}: give 1 to {MAX_ROUNDS}")
    if out.suffix != ".json":
        fail(f"--out {out}: the model is written as JSON: give a path ending in .json")
    if out.is_dir():
        fail(f"--out {out} is a directory: give a file path ending in .json")
    if not out.parent.is_dir():
        fail(f"--out {out}: the directory {out.parent} does not exist: create it first")
    tmp = out.with_name(f".{out.name}.part")
    writable(tmp)
    train = recording_paths(dirs)
    held = held_out(train, holdout)
    result = fit(train, held, rounds=rounds)
    result["overrides"] = overrides(result)
    kinds = kind_fit.fit(train, held)
    if kinds is not None:
        result["kinds"] = kinds
        result["overrides"].update(kind_fit.overrides(kinds))
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    rows = [{"set": name, **{k: result[name][k] for k in ("cases", "mean_error_m", "imm_mean_error_m", "nees")}}
            for name in ("train", "holdout") if name in result]
    sys.stdout.write(_table(rows, f"driver model at {result['horizon_s']} s: fitted vs the IMM's CV/CA "
                                  "(NEES: 1 is calibrated)"))
    print("fitted: " + " ".join(f"{k}={v}" for k, v in result["drivers"].items()))
    if "holdout" in result:
        title = (f"held out ({result['holdout']['cases']} cases of {result['holdout_episodes']} episodes) "
                 f"at {result['horizon_s']} s")
        sys.stdout.write(_table(heldout_rows(result), title))
        sys.stdout.write(_table(result["holdout_breakdown"], "held out, mean error by kind of case and time ahead (m)"))
        sys.stdout.write(_table(result["holdout_runs"], "held out, the fitted model in each run (outside_90: "
                                                       "share of truths outside the samples' central 90%)"))
    if kinds is not None:
        kind_tables(kinds)


def kind_tables(kinds: dict[str, Any]) -> None:
    """The kinds' part of `fit-model`: the mix, the kind belief's parameters, each held-out run."""
    mix = [{"kind": k, "drivers": m["drivers"], "share": m["share"], "low_95": m["low"], "high_95": m["high"]}
           for k, m in kinds["mix"].items()]
    sys.stdout.write(_table(mix, f"driver kinds: the mix of {kinds['train_drivers']} drivers in "
                                 f"{kinds['train_episodes']} training episodes (95% Wilson intervals)"))
    sigma, ignore = kinds["kind_sigma_a"], kinds["distracted_ignore"]
    rows = [{"parameter": name, "fitted": _or_dash(fitted["value"]), "low_95": _or_dash(fitted.get("low")),
             "high_95": _or_dash(fitted.get("high")), "steps": fitted["steps"], "recorded": _joined(fitted["recorded"])}
            for name, fitted in (("belief.kind_sigma_a", sigma), ("world.kinds.distracted_ignore", ignore))]
    sys.stdout.write(_table(rows, "the kind belief's parameters, fitted on the steps that tell the kinds apart "
                                  "(steps: drivers x decisions)"))
    for name, fitted in (("kind_sigma_a", sigma), ("distracted_ignore", ignore)):
        if fitted["value"] is None:
            print(f"{name} not identifiable: {fitted['why']}")
    if "holdout_runs" in kinds:
        sys.stdout.write(_table(kinds["holdout_runs"], "held out, each run: each kind's share of its drivers "
                                                       "(mix_inside: within the training intervals) and the "
                                                       "log-likelihood per step, fitted and recorded kind_sigma_a"))
    if "holdout_calibration" in kinds:
        reliable = kinds["holdout_calibration"]
        sys.stdout.write(_table(reliable["last_decision"], f"held out, the recorded kind posterior's calibration: of "
                                f"{reliable['drivers']} drivers given Pr(blind) = p at their last decision, the share "
                                f"blind (Brier {reliable['drivers_brier']})"))


def _or_dash(value: Any) -> Any:
    return "-" if value is None else value


def _joined(values: list[Any]) -> str:
    return ",".join(map(str, values))


def heldout_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The held-out table of `fit-model`: the IMM's CV/CA, the shipped defaults, the fitted model."""
    held = result["holdout"]
    rows: list[dict[str, Any]] = [{"model": "IMM CV/CA", "mean_error_m": held["imm_mean_error_m"], "nees": "-",
                                   "nees_median": "-", "outside_90": "-"}]
    for name, scores in (("driver model, shipped defaults", held["defaults"]), ("driver model, fitted", held)):
        rows.append({"model": name, **{k: scores[k] for k in ("mean_error_m", "nees", "nees_median", "outside_90")}})
    return rows


def register(app: typer.Typer) -> None:
    app.command("prediction")(guarded(prediction))
    app.command("fit-belief")(guarded(fit_belief))
    app.command("fit-model")(guarded(fit_model))
