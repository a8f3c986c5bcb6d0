"""The pomcpow planner's driver model fitted to recorded reactive traffic (`intersect fit-model`).

A *case* is one track at one recorded decision: its belief (the IMM's estimate the planner starts
from), the ego's recorded trajectory over the next `horizon` planner steps, and the car's true
positions at those steps. The driver model (intersect.planner.traffic) predicts the car from the
belief while the ego follows its recorded trajectory, exactly as the planner imagines it (the same
sampling, the same noise), except that the ego's motion is the one that happened.

Each case is also labelled by what the car was doing (`KINDS`), so that the error can be broken
down: reacting to the ego (it braked or stood for the ego, or the ego was on the junction while
the car still had to pass its path), following a leader within FOLLOWING m, or free.

The fit, on the training runs: coordinate descent from FIT_START over a grid of each behaviour
parameter (`GRID`: their desired speeds; when drivers start to yield, by which rule, where they
stop; IDM's accel, decel, tau, min_gap and the hardest braking),
minimising the mean position error at the horizon (2.5 s) of the mean of `FIT_SAMPLES` sampled
predictions (the same draws for every candidate); then the spread (the acceleration noise; with
the "follow" rule the mixture of yielding: whether each driver yields at all, and the spread of
where), chosen so that the sampled prediction
at the horizon is calibrated in every kind of training traffic (each run directory on its own):
the mean of its normalised estimation error squared (NEES, along the lane) nearest the expected 1,
and the share of true positions outside the samples' central 90% nearest 10%, both on a log scale,
for the worst-calibrated run, among the spreads whose mean error in every run stays within the
bound the prediction is held to (0.5 m at 2.5 s) or within 5% of that run's best, whichever is
looser (a wide mixture shifts the predictions' mean too). Neither test assumes a shape:
the prediction is a mixture (drivers who yield and who pass), so a Gaussian's median
NEES (0.455) is not its expected one; the median is reported. The held-out runs are then scored:
mean error at the horizon, NEES and coverage, beside the IMM's own CV/CA prediction of the same
cases (intersect.belief.predict_tracks) and the shipped defaults, with the error broken down by
kind of case and step ahead.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from intersect.belief import predict_tracks
from intersect.config import DriverModel, DriverModelConfig, EpisodeConfig
from intersect.paper import PREDICTION_HORIZON as HORIZON  # planner steps: 2.5 s at 0.25 s
from intersect.planner.traffic import (
    LEADER,
    LENGTH,
    REMAINING,
    Scene,
    belief_lane_states,
    driver_fields,
    grid_point,
    imagine_many,
    scene_of,
)
from recordings.format.history import read_history
from recordings.format.run import RunError

NEAR = 60.0  # m: cars farther from the junction's centre at the decision are not cases
FOLLOWING = 50.0  # m: a car with its leader nearer than this (front to rear) is following
KINDS = ("ego", "following", "free")
# Where the descent starts: SUMO's own structure (its drivers' desired speeds capped at the
# vType's maxSpeed, a follower's desired speed above its own and a standing one's a driver's, the
# junction leader rule of MSVehicle::adaptToJunctionLeader, braking up to the emergency 9 m/s^2 for
# it) at the shipped IDM values; the grid may take any of it back.
FIT_START = DriverModel(desired_cap=13.88, cruise_desired="equilibrium", standing_desired="drawn",
                              yield_rule="follow",
                              conflict_offset=-2.0, clear_offset=3.0, merge_offset=4.0, max_decel=9.0,
                              yield_decel_limit=9.0)
GRID: dict[str, tuple[Any, ...]] = {  # the values coordinate descent tries for each parameter
    "cruise_desired": ("own", "equilibrium"),
    "standing_desired": ("equilibrium", "drawn"),
    "desired_cap": (0.0, 13.88),
    "yield_rule": ("margin", "follow"),
    "clear_offset": (0.0, 1.0, 2.0, 3.0, 4.0, 5.0),
    "merge_offset": (0.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0),
    "conflict_offset": (-4.0, -3.0, -2.0, -1.0, 0.0, 1.0),
    "yield_margin": (0.0, 0.5, 1.0, 2.0, 4.0),
    "yield_decel_limit": (0.0, 6.0, 9.0, 12.0),
    "max_decel": (4.5, 6.0, 9.0),
    "accel": (2.0, 2.6, 3.2),
    "decel": (3.0, 4.5, 6.0),
    "tau": (0.8, 1.0, 1.2),
    "min_gap": (1.5, 2.5, 3.5),
}
# The spread, chosen last for calibration: white noise on the accelerations and the mixture of
# yielding (whether each driver yields at all, and where), drawn per sampled state.
NOISE_GRID = (0.05, 0.1, 0.2)
SPREAD_GRID = (0.0, 1.0, 2.0, 3.0)
YIELD_GRID = (1.0, 0.97, 0.9)
SPREAD_FIELDS = ("accel_noise", "yield_prob", "yield_spread")
CALIBRATION_CASES = 2000  # per training run (a random subset): the NEES's mean needs its tail
ERROR_BOUND = 0.5  # m at the horizon: the spread may cost accuracy in a run up to this bound ...
ACCURACY_KEPT = 1.05  # ... or up to 5% over the run's most accurate point, whichever is looser
COVERED = 0.9  # the central share of the samples whose coverage of the truth is tested
FIT_SAMPLES = 12
# Samples per prediction when scoring: a mixture's variance needs more than a Gaussian's (POMCP
# right-turn held out, the model of docs/pomcpow.md: mean NEES 20.9 from 30 samples, 11.7 from
# 120, 11.5 from 400: with few draws a rare mode is often missed and the variance underestimated)
SCORE_SAMPLES = 120


class DriverFitError(RunError):
    """The recordings hold nothing to fit or score the driver model on."""


@dataclass(frozen=True)
class Case:
    """One track at one decision, with what followed."""

    scene: Scene  # the decision's model (its driver parameters replaced while fitting)
    index: int  # the track's row in the scene
    means: np.ndarray  # (cars, 3) the belief's [u, v, a] per track
    factors: np.ndarray  # (cars, 3, 3)
    ego_s: np.ndarray  # (HORIZON + 1,) the ego's recorded front arc length, every planner step
    ego_v: np.ndarray
    true_xy: np.ndarray  # (HORIZON, 2) the car's true position at each step ahead
    imm_xy: np.ndarray  # (HORIZON, 2) the IMM's CV/CA prediction of it
    kind: str  # one of KINDS
    run: str  # the run directory the recording is in (calibration is per run: per kind of traffic)
    episode: str  # the recording's file name in its run


def case_kind(scene: Scene, index: int, means: np.ndarray, ego_s: np.ndarray, stood_for_ego: bool) -> str:
    """What the car was doing over the horizon (see the module docstring)."""
    k, t = grid_point(scene, float(ego_s[0]))
    remaining = scene.lanes[REMAINING, index, k if t < 0.5 else k + 1]
    front = means[index, 0] + 0.5 * scene.cars[index, LENGTH]
    if stood_for_ego or (front < remaining < math.inf and bool(np.any(ego_s > scene.s_entry))):
        return "ego"
    leader = int(scene.cars[index, LEADER])
    if leader >= 0 and means[leader, 0] - 0.5 * scene.cars[leader, LENGTH] - front < FOLLOWING:
        return "following"
    return "free"


def episode_cases(path: Path, every: float = 0.5) -> list[Case]:
    """The cases of one recording: each decision `every` seconds apart, each track within NEAR m
    of the junction that is still seen at every step of the horizon."""
    history = read_history(path)
    config, ego_path = history.config, history.ego_path
    records = history.steps()
    stood: dict[str, set[int]] = {}
    for row in history.interactions():
        for car in row.cars:
            stood.setdefault(car.id, set()).add(row.step)
    dt = config.planner.period
    per_step = int(round(dt / config.world.step_length))
    model_config = replace(config, pomcpow=replace(config.pomcpow, drivers=DriverModelConfig()))
    cases: list[Case] = []
    last = -math.inf
    for n, record in enumerate(records):
        belief = record.belief
        end = n + HORIZON * per_step
        if belief is None or not belief.tracks or end >= len(records) or belief.t < last + every - 1e-9:
            continue
        last = belief.t
        future = records[n:end + 1:per_step]
        ego_s = np.array([r.truth.ego.s for r in future])
        ego_v = np.array([r.truth.ego.speed for r in future])
        truth = [{c.id: (c.x, c.y) for c in r.truth.cars} for r in future[1:]]
        steps = range(record.truth.step, records[end].truth.step + 1)
        scene = scene_of(belief, ego_path, model_config)
        means, factors = belief_lane_states(belief)
        imm = predict_tracks(belief, replace(config.belief, horizons=HORIZON, prediction_dt=dt))
        for i, track in enumerate(belief.tracks):
            if not all(track.id in seen for seen in truth) or math.hypot(track.mean[0], track.mean[3]) > NEAR:
                continue
            stood_for_ego = not stood.get(track.id, set()).isdisjoint(steps)
            cases.append(Case(scene, i, means, factors, ego_s, ego_v,
                              np.array([seen[track.id] for seen in truth]), imm[track.id][:HORIZON],
                              case_kind(scene, i, means, ego_s, stood_for_ego), str(path.parent.parent), path.name))
    return cases


def load_cases(paths: Iterable[Path]) -> list[Case]:
    cases: list[Case] = []
    for path in paths:
        cases += episode_cases(path)
    if not cases:
        raise DriverFitError("the recordings hold no car near the junction to fit the driver model on")
    return cases


def with_drivers(scene: Scene, drivers: DriverModel) -> Scene:
    return scene._replace(**driver_fields(drivers, scene.s_entry))


def lane_xy(scene: Scene, index: int, u: np.ndarray) -> np.ndarray:
    """World positions (..., 2) of along-lane positions u of car `index`."""
    c, s, w = scene.cars[index, 0], scene.cars[index, 1], scene.cars[index, 2]
    return np.stack([u * c - w * s, u * s + w * c], axis=-1)


def sampled_u(cases: Sequence[Case], drivers: DriverModel, samples: int, seed: int) -> list[np.ndarray]:
    """Per case the (samples, HORIZON) along-lane positions the model predicts for its car. The
    cases of one decision share its samples (all its cars are imagined together), drawn with seed +
    the decision's number, so two models are compared on the same draws."""
    desired = np.array([drivers.desired_speed, drivers.desired_speed_dev])
    imagined: dict[int, np.ndarray] = {}
    out = []
    for case in cases:
        key = id(case.scene)
        if key not in imagined:
            imagined[key] = imagine_many(with_drivers(case.scene, drivers), case.means, case.factors, desired,
                                         case.ego_s, case.ego_v, samples, seed + len(imagined))
        out.append(imagined[key][:, :, case.index])
    return out


def true_u(case: Case) -> np.ndarray:
    """The car's true positions along its lane, (HORIZON,)."""
    c, s = case.scene.cars[case.index, 0], case.scene.cars[case.index, 1]
    return case.true_xy[:, 0] * c + case.true_xy[:, 1] * s


def errors(cases: Sequence[Case], predicted: Sequence[np.ndarray]) -> np.ndarray:
    """(cases, HORIZON) position error of the predictions' mean at each step ahead."""
    return np.array([np.hypot(*(lane_xy(case.scene, case.index, u.mean(axis=0)) - case.true_xy).T)
                     for case, u in zip(cases, predicted, strict=True)])


def mean_error(cases: Sequence[Case], drivers: DriverModel, samples: int = FIT_SAMPLES,
               seed: int = 0) -> float:
    """Mean position error at the horizon of the mean of the sampled predictions (the fit's objective)."""
    return float(errors(cases, sampled_u(cases, drivers, samples, seed))[:, -1].mean())


def case_scores(cases: Sequence[Case], drivers: DriverModel, samples: int = SCORE_SAMPLES,
                seed: int = 0) -> dict[str, np.ndarray]:
    """Per case, at the horizon: the error of the sampled prediction's mean, its miss along the lane
    (truth less mean) and spread (sd), its NEES, and whether the true position lies outside the
    samples' central COVERED."""
    predicted = sampled_u(cases, drivers, samples, seed)
    truth = np.array([true_u(case)[-1] for case in cases])
    final = [u[:, -1] for u in predicted]
    miss = truth - np.array([u.mean() for u in final])
    variance = np.array([u.var(ddof=1) for u in final])
    tail = (1.0 - COVERED) / 2.0
    low, high = np.array([np.quantile(u, [tail, 1.0 - tail]) for u in final]).T
    return {"error": errors(cases, predicted)[:, -1], "miss": miss, "spread": np.sqrt(variance),
            "nees": miss ** 2 / np.maximum(variance, 1e-6), "outside": (truth < low) | (truth > high)}


def sampled_scores(cases: Sequence[Case], drivers: DriverModel, samples: int = SCORE_SAMPLES,
                   seed: int = 0) -> dict[str, Any]:
    """Mean error of the sampled prediction's mean at the horizon; its NEES along the lane (mean
    and median); the share of true positions outside the samples' central COVERED (`outside_90`,
    calibrated: 0.1); and the mean error per kind of case."""
    scores = case_scores(cases, drivers, samples, seed)
    error, nees = scores["error"], scores["nees"]
    kinds = np.array([case.kind for case in cases])
    return {"mean_error_m": float(error.mean()), "nees": float(nees.mean()), "nees_median": float(np.median(nees)),
            "outside_90": float(scores["outside"].mean()), "cases": len(cases),
            "by_kind": {kind: {"cases": int((kinds == kind).sum()), "mean_error_m": float(error[kinds == kind].mean())}
                        for kind in KINDS if (kinds == kind).any()}}


def episode_interval(cases: Sequence[Case], values: np.ndarray, seed: int = 0, resamples: int = 2000,
                     level: float = 0.95) -> tuple[float, float]:
    """A bootstrap interval of the mean of per-case values, resampling episodes (a recording's
    cases share its traffic and are not independent). By hand: a cluster bootstrap of a ratio,
    which scipy.stats.bootstrap (one observation per draw) does not do."""
    episodes: dict[tuple[str, str], list[int]] = {}
    for n, case in enumerate(cases):
        episodes.setdefault((case.run, case.episode), []).append(n)
    sums = np.array([values[rows].sum() for rows in episodes.values()])
    counts = np.array([len(rows) for rows in episodes.values()])
    draws = np.random.default_rng(seed).integers(0, len(sums), (resamples, len(sums)))
    means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    low, high = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(low), float(high)


def imm_errors(cases: Sequence[Case]) -> np.ndarray:
    """(cases, HORIZON) error of the IMM's CV/CA prediction of the same cases."""
    return np.array([np.hypot(*(c.imm_xy - c.true_xy).T) for c in cases])


def imm_error(cases: Sequence[Case]) -> float:
    """The IMM's CV/CA prediction's mean error at the horizon on the same cases."""
    return float(imm_errors(cases)[:, -1].mean())


def breakdown(cases: Sequence[Case], models: dict[str, DriverModel], seed: int = 1) -> list[dict[str, Any]]:
    """Mean error per kind of case and step ahead: the IMM's and each model's (rows for a table)."""
    kinds = np.array([case.kind for case in cases])
    table = {"IMM": imm_errors(cases)}
    table.update({name: errors(cases, sampled_u(cases, m, SCORE_SAMPLES, seed)) for name, m in models.items()})
    dt = EpisodeConfig().planner.period
    rows = []
    for kind in (*KINDS, "all"):
        chosen = np.ones(len(cases), bool) if kind == "all" else kinds == kind
        if not chosen.any():
            continue
        for k in (1, HORIZON // 2, HORIZON):
            rows.append({"kind": kind, "cases": int(chosen.sum()), "ahead_s": k * dt,
                         **{f"{name}_m": round(float(e[chosen, k - 1].mean()), 3) for name, e in table.items()}})
    return rows


def miscalibration(scores: dict[str, Any]) -> float:
    """How far a prediction is from calibrated: |log mean NEES / 1| + |log outside_90 / 0.1| (a
    share outside of 0 counts as one case outside: the log needs a floor)."""
    floor = 1.0 / max(scores["cases"], 1)
    return (abs(math.log(max(scores["nees"], 1e-9)))
            + abs(math.log(max(scores["outside_90"], floor) / (1.0 - COVERED))))


def by_run(cases: Sequence[Case]) -> dict[str, list[Case]]:
    """The cases of each run directory, in order."""
    runs: dict[str, list[Case]] = {}
    for case in cases:
        runs.setdefault(case.run, []).append(case)
    return runs


def calibrated(cases: Sequence[Case], drivers: DriverModel) -> tuple[DriverModel, list[dict[str, Any]]]:
    """The model with the spread (SPREAD_FIELDS: accel_noise and, under the "follow" rule,
    yield_prob and yield_spread) of the grid that is best calibrated in its worst-calibrated
    training run, on CALIBRATION_CASES of each run's cases, among the points whose mean error in
    every run is within ERROR_BOUND or ACCURACY_KEPT times the run's best (the looser; if no point
    is, within ACCURACY_KEPT times the best over all runs); and the scores of every point tried."""
    rng = np.random.default_rng(0)
    subsets = {run: [of[n] for n in sorted(rng.permutation(len(of))[:CALIBRATION_CASES])]
               for run, of in by_run(cases).items()}
    weights = np.array([len(subset) for subset in subsets.values()])
    mixtures = ([(p, spread) for p in YIELD_GRID for spread in SPREAD_GRID] if drivers.yield_rule == "follow"
                else [(drivers.yield_prob, drivers.yield_spread)])
    tried = []
    for noise in NOISE_GRID:
        for prob, spread in mixtures:
            spread_of = dict(zip(SPREAD_FIELDS, (noise, prob, spread), strict=True))
            model = replace(drivers, **spread_of)
            per_run = {run: sampled_scores(subset, model) for run, subset in subsets.items()}
            tried.append({**spread_of,
                          "miscalibration": max(miscalibration(scores) for scores in per_run.values()),
                          "mean_error_m": float(np.average([s["mean_error_m"] for s in per_run.values()],
                                                           weights=weights)),
                          "runs": {run: {k: scores[k] for k in ("mean_error_m", "nees", "nees_median", "outside_90")}
                                   for run, scores in per_run.items()}})
    bound = {run: max(ERROR_BOUND, ACCURACY_KEPT * min(t["runs"][run]["mean_error_m"] for t in tried))
             for run in subsets}
    accurate = ([t for t in tried if all(t["runs"][run]["mean_error_m"] <= bound[run] for run in subsets)]
                or [t for t in tried if t["mean_error_m"] <= ACCURACY_KEPT * min(u["mean_error_m"] for u in tried)])
    best = min(accurate, key=lambda t: t["miscalibration"])
    return replace(drivers, **{k: best[k] for k in SPREAD_FIELDS}), tried


def descend(cases: Sequence[Case], drivers: DriverModel, rounds: int) -> tuple[DriverModel,
                                                                                    list[dict[str, Any]]]:
    """Coordinate descent over GRID (ties keep the earlier value), and the trace of its choices."""
    trace: list[dict[str, Any]] = [{"drivers": asdict(drivers), "mean_error_m": mean_error(cases, drivers)}]
    for _ in range(rounds):
        for name, values in GRID.items():
            scored = [(mean_error(cases, replace(drivers, **{name: v})), n, v) for n, v in enumerate(values)]
            best_error, _, best = min(scored)
            drivers = replace(drivers, **{name: best})
            trace.append({"parameter": name, "value": best, "mean_error_m": best_error})
    return drivers, trace


def per_run_scores(cases: Sequence[Case], drivers: DriverModel) -> list[dict[str, Any]]:
    """The model's scores in each run directory on its own, beside the IMM's, with the NEES mean's
    95% interval over the run's episodes (rows for a table)."""
    rows = []
    for run, of in by_run(cases).items():
        scores = case_scores(of, drivers, seed=1)
        low, high = episode_interval(of, scores["nees"])
        rows.append({"run": run, "cases": len(of), "imm_mean_error_m": round(imm_error(of), 3),
                     "mean_error_m": round(float(scores["error"].mean()), 3),
                     "nees": round(float(scores["nees"].mean()), 3), "nees_95": [round(low, 3), round(high, 3)],
                     "nees_median": round(float(np.median(scores["nees"])), 3),
                     "outside_90": round(float(scores["outside"].mean()), 3)})
    return rows


def fit(train: Sequence[Path], holdout: Sequence[Path] = (), rounds: int = 2,
        base: DriverModel = FIT_START) -> dict[str, Any]:
    """Fit the driver model on `train` and score it on `holdout` (see the module docstring)."""
    cases = load_cases(train)
    drivers, trace = descend(cases, base, rounds)
    drivers, spread = calibrated(cases, drivers)
    out: dict[str, Any] = {"drivers": asdict(drivers), "train_episodes": len(train), "train": {
        **sampled_scores(cases, drivers), "imm_mean_error_m": imm_error(cases),
        "paper_drivers_mean_error_m": sampled_scores(cases, DriverModel())["mean_error_m"]},
        "trace": trace, "calibration": spread, "horizon_s": HORIZON * EpisodeConfig().planner.period}
    if holdout:
        held = load_cases(holdout)
        out["holdout_episodes"] = len(holdout)
        out["holdout"] = {**sampled_scores(held, drivers, seed=1), "imm_mean_error_m": imm_error(held),
                          "defaults": sampled_scores(held, DriverModel(), seed=1)}
        out["holdout_breakdown"] = breakdown(held, {"defaults": DriverModel(), "fitted": drivers})
        out["holdout_runs"] = per_run_scores(held, drivers)
    return out


def overrides(result: dict[str, Any]) -> dict[str, Any]:
    """The fitted model's keys the config has, as dotted config overrides (what `--config
    MODEL.json` applies): its IDM values and structure are the predictor's alone (the planner
    takes the world's IDM, `DriverModel.of`), and the file's "drivers" holds the whole model."""
    names = {f.name for f in fields(DriverModelConfig)}
    return {f"pomcpow.drivers.{k}": v for k, v in result["drivers"].items() if k in names}
