"""The belief over each driver's kind fitted to runs whose /truth records every driver's kind
(`intersect fit-model`, docs/drivers.md "Fitting the kinds").

- The mix: the share of each kind of config.KINDS among the drivers of the runs (each car of each
  episode once; SUMO draws each arriving driver's kind on its own), with its 95% Wilson interval.
- belief.kind_sigma_a: the belief scores a driver's measured acceleration a over one decision
  against what its kind would have done, a_k, with the likelihood of intersect.planner.kinds
  (N(a; a_k, s^2) with a share OUTLIER three times as wide), s^2 = kind_sigma_a^2 + 2 sigma_v^2/dt^2.
  The steps are the ones the belief itself learns from, replayed from the recorded belief and
  measurements (`kind_steps`); on those of yielding and blind drivers, a - a_k of the driver's true
  kind is the model's miss, and kind_sigma_a its maximum-likelihood value (the sensor's share of s
  known). Its interval resamples episodes. Where the sensor's share dominates s (the TTC rule's
  0.1 s decisions: 1.4 m/s^2 at sigma_v 0.1 m/s), the runs say little about kind_sigma_a.
- world.kinds.distracted_ignore: a distracted driver's steps are a mixture, (1 - q) of the yielding
  likelihood and q of the blind one; q is its maximum-likelihood value at the fitted s, identifiable
  only where the runs hold distracted drivers' telling steps (else None, with the reason).
The held-out runs are scored each on its own: its drivers' shares against the training interval,
and the mean log-likelihood per step of the true kind at the fitted spread and at the run's own;
and the kind posterior they recorded is checked for calibration (`calibration`): of the drivers
given Pr(blind) = p, the share truly blind, over every decision and over each driver's last one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from analysis.statistics import wilson
from intersect.config import KINDS
from intersect.planner.kinds import OUTLIER, expected_accelerations
from recordings.format.history import EpisodeHistory, read_history

TOPICS = ("/truth", "/observation", "/belief", "/episode")
SIGMA_GRID = np.concatenate([[0.0], np.geomspace(0.01, 20.0, 300)])  # m/s^2: the kind_sigma_a searched
IGNORE_GRID = np.linspace(0.0, 1.0, 201)
MIN_STEPS = 20  # telling steps of a kind below which its parameter is not identifiable
RESAMPLES = 500  # bootstrap resamples of episodes for the spread's interval


@dataclass(frozen=True)
class KindStep:
    """One driver over one decision at which the belief tells the kinds apart."""

    run: str
    episode: str
    car: str
    t: float  # s, the decision that ends the step
    kind: str  # the driver's true kind
    accel: float  # m/s^2, measured over the step
    yielding: float  # m/s^2, what a yielding driver of the planner's model would have done
    blind: float  # m/s^2, ... and a blind one
    sensor_sd: float  # m/s^2, the measured acceleration's noise: sqrt(2) sigma_v / dt


def drivers(history: EpisodeHistory) -> dict[str, str]:
    """Each car's true kind in one episode (cars recorded without a kind left out)."""
    return {c.id: c.kind for world in history.truth for c in world.cars if c.kind is not None}


def kind_steps(history: EpisodeHistory, run: str) -> list[KindStep]:
    """The steps the kind belief learned from in this episode (intersect.planner.kinds.KindTracker's
    schedule, replayed from the recorded belief and measurements), each with its driver's true kind."""
    config, path = history.config, history.ego_path
    kinds = drivers(history)
    dt = config.decision_period()
    sensor_sd = math.sqrt(2.0) * config.sensor.sigma_v / dt
    reaction = config.world.idm.reaction_time  # a driver reacts on its next look
    before: dict[str, tuple[float, np.ndarray]] = {}  # id -> (speed measured, (a_y, a_b, told)) at the last decision
    apart_since: dict[str, float] = {}
    out = []
    observations = history.observations
    for step, belief in sorted(history.beliefs.items()):
        observation = observations.get(step)
        if observation is None:
            continue
        speeds = {m.id: m.speed for m in observation.measurements}
        for track in belief.tracks:
            last = before.get(track.id)
            told = belief.t - dt - apart_since.get(track.id, math.inf) >= reaction - 1e-9
            if last is not None and track.id in speeds and told and track.id in kinds:
                out.append(KindStep(run, history.episode_id, track.id, belief.t, kinds[track.id],
                                    (speeds[track.id] - last[0]) / dt, float(last[1][0]), float(last[1][1]), sensor_sd))
        expected = expected_accelerations(belief, path, config)
        before = {t.id: (speeds[t.id], expected[i]) for i, t in enumerate(belief.tracks) if t.id in speeds}
        apart_since = {t.id: apart_since.get(t.id, belief.t) for i, t in enumerate(belief.tracks) if expected[i, 2] > 0}
    return out


def density(residual: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """The kind belief's likelihood of a miss `residual` at total spread `sd` (broadcast)."""
    z = residual / sd
    return ((1.0 - OUTLIER) * np.exp(-0.5 * z**2) + OUTLIER / 3.0 * np.exp(-0.5 * (z / 3.0) ** 2)) / (
        sd * math.sqrt(2.0 * math.pi))


def own_kind_misses(steps: Sequence[KindStep]) -> tuple[np.ndarray, np.ndarray]:
    """(a - a_k of the driver's true kind, the sensor's sd) over the steps of yielding and blind drivers."""
    mine = [s for s in steps if s.kind in ("yielding", "blind")]
    misses = np.array([s.accel - (s.yielding if s.kind == "yielding" else s.blind) for s in mine])
    return misses, np.array([s.sensor_sd for s in mine])


def log_likelihood(misses: np.ndarray, sensor_sd: np.ndarray, sigma_a: float) -> float:
    """Mean log-likelihood per step of the misses at kind_sigma_a = `sigma_a`."""
    sd = np.sqrt(sigma_a**2 + sensor_sd**2)
    return float(np.mean(np.log(density(misses, sd))))


def fit_sigma_a(misses: np.ndarray, sensor_sd: np.ndarray) -> float:
    """The maximum-likelihood kind_sigma_a of the misses, over SIGMA_GRID (each step's spread is
    sqrt(kind_sigma_a^2 + its sensor sd^2), as the belief has it)."""
    scores = [log_likelihood(misses, sensor_sd, c) for c in SIGMA_GRID]
    return float(SIGMA_GRID[int(np.argmax(scores))])


def sigma_a_interval(steps: Sequence[KindStep], seed: int = 0) -> tuple[float, float]:
    """95% interval of the fitted kind_sigma_a, resampling episodes (a driver's misses in one episode
    are not independent)."""
    by_episode: dict[tuple[str, str], list[KindStep]] = {}
    for s in steps:
        by_episode.setdefault((s.run, s.episode), []).append(s)
    groups = list(by_episode.values())
    if len(groups) < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    fits = []
    for _ in range(RESAMPLES):
        drawn = [s for i in rng.integers(0, len(groups), len(groups)) for s in groups[i]]
        misses, sensor_sd = own_kind_misses(drawn)
        if len(misses):
            fits.append(fit_sigma_a(misses, sensor_sd))
    low, high = np.quantile(fits, [0.025, 0.975])
    return (float(low), float(high))


def fit_ignore(steps: Sequence[KindStep], sigma_a: float) -> dict[str, Any]:
    """The distracted drivers' ignore probability q by maximum likelihood at `sigma_a`, with the 95%
    likelihood-ratio interval (a drop of 1.92 in the log-likelihood), or None with the reason."""
    mine = [s for s in steps if s.kind == "distracted"]
    if len(mine) < MIN_STEPS:
        return {"value": None, "steps": len(mine),
                "why": f"{len(mine)} telling steps of distracted drivers (at least {MIN_STEPS} needed)"}
    accel = np.array([s.accel for s in mine])
    sd = np.sqrt(sigma_a**2 + np.array([s.sensor_sd for s in mine]) ** 2)
    yielding = density(accel - np.array([s.yielding for s in mine]), sd)
    blind = density(accel - np.array([s.blind for s in mine]), sd)
    total = np.array([np.sum(np.log((1.0 - q) * yielding + q * blind)) for q in IGNORE_GRID])
    inside = IGNORE_GRID[total >= total.max() - 1.92]
    return {"value": float(IGNORE_GRID[int(np.argmax(total))]), "low": float(inside.min()),
            "high": float(inside.max()), "steps": len(mine)}


@dataclass
class KindData:
    """What the fit reads of a set of runs."""

    drivers: list[tuple[str, str]]  # (run, kind) per driver
    steps: list[KindStep]
    episodes: int
    sigma_a: dict[str, float]  # run -> the belief.kind_sigma_a it was recorded with
    ignore: dict[str, float]  # run -> its world.kinds.distracted_ignore


def run_dir(path: Path) -> str:
    path = Path(path)
    return str(path.parent.parent) if path.parent.name == "episodes" else str(path.parent)


def load(paths: Sequence[Path]) -> KindData:
    data = KindData([], [], 0, {}, {})
    for path in paths:
        history = read_history(path, topics=TOPICS)
        run = run_dir(path)
        kinds = drivers(history)
        if not kinds:
            continue
        data.episodes += 1
        data.drivers += [(run, kind) for kind in kinds.values()]
        data.steps += kind_steps(history, run)
        data.sigma_a[run] = history.config.belief.kind_sigma_a
        data.ignore[run] = history.config.world.kinds.distracted_ignore
    return data


def mix(drivers: Sequence[tuple[str, str]]) -> dict[str, dict[str, Any]]:
    """Per kind: drivers, share and its 95% Wilson interval."""
    n = len(drivers)
    out = {}
    for kind in KINDS:
        count = sum(k == kind for _, k in drivers)
        low, high = wilson(count, n)
        out[kind] = {"drivers": count, "share": count / n if n else math.nan, "low": low, "high": high}
    return out


def fit(train: Sequence[Path], holdout: Sequence[Path] = ()) -> dict[str, Any] | None:
    """The kinds' mix and parameters from `train`, scored on each run of `holdout`; None when no
    recording of `train` holds a driver's kind (a world without a mix)."""
    data = load(train)
    if not data.drivers:
        return None
    misses, sensor_sd = own_kind_misses(data.steps)
    recorded = sorted(set(data.sigma_a.values()))
    if len(misses) >= MIN_STEPS:
        sigma_a = fit_sigma_a(misses, sensor_sd)
        low, high = sigma_a_interval(data.steps)
        spread = {"value": round(sigma_a, 3), "low": round(low, 3), "high": round(high, 3)}
    else:
        sigma_a = recorded[0]
        spread = {"value": None, "why": f"{len(misses)} telling steps of yielding and blind drivers (at least "
                                        f"{MIN_STEPS} needed: more episodes, or denser traffic)"}
    out: dict[str, Any] = {
        "train_episodes": data.episodes, "train_drivers": len(data.drivers), "mix": mix(data.drivers),
        "kind_sigma_a": {**spread, "steps": len(misses), "recorded": recorded},
        "distracted_ignore": {**fit_ignore(data.steps, sigma_a), "recorded": sorted(set(data.ignore.values()))},
    }
    if holdout:
        held = load(holdout)
        out["holdout_episodes"] = held.episodes
        out["holdout_runs"] = holdout_runs(held, out["mix"], sigma_a)
        reliable = calibration(holdout)
        if reliable is not None:
            out["holdout_calibration"] = reliable
    return out


def holdout_runs(held: KindData, train_mix: dict[str, dict[str, Any]], sigma_a: float) -> list[dict[str, Any]]:
    """Each held-out run on its own: its drivers' share of each kind (and whether the training
    interval holds it), and the mean log-likelihood per telling step at the fitted kind_sigma_a and
    at the one it was recorded with (the parameters table's `recorded`)."""
    rows = []
    for run in dict.fromkeys(r for r, _ in held.drivers):
        shares = mix([d for d in held.drivers if d[0] == run])
        row: dict[str, Any] = {"run": run, "drivers": sum(s["drivers"] for s in shares.values())}
        for kind, share in shares.items():
            row[kind] = round(share["share"], 3)  # the kind's share of the run's drivers
        row["mix_inside"] = all(train_mix[k]["low"] <= s["share"] <= train_mix[k]["high"]
                                for k, s in shares.items() if train_mix[k]["drivers"] or s["drivers"])
        misses, sensor_sd = own_kind_misses([s for s in held.steps if s.run == run])
        row["steps"] = len(misses)
        recorded = held.sigma_a[run]
        row["loglik_fitted"] = round(log_likelihood(misses, sensor_sd, sigma_a), 3) if len(misses) else None
        row["loglik_recorded"] = round(log_likelihood(misses, sensor_sd, recorded), 3) if len(misses) else None
        rows.append(row)
    return rows


def overrides(result: dict[str, Any]) -> dict[str, Any]:
    """The fitted parameter the kind belief reads as a config override (the mix and the distracted
    driver's ignore probability are the world's, `world.kinds`: reported, not applied)."""
    value = result["kind_sigma_a"]["value"]
    return {} if value is None else {"belief.kind_sigma_a": value}


# ---------------------------------------------------------------------------------------------------
# The kind posterior's calibration: of the drivers given Pr(blind) = p, the share truly blind
# ---------------------------------------------------------------------------------------------------

BLIND = KINDS.index("blind")


@dataclass(frozen=True)
class Forecasts:
    """Pr(blind) of every (decision, track) of a set of runs and of each track's last decision, with
    whether the driver was blind."""

    every_p: np.ndarray
    every_blind: np.ndarray
    last_p: np.ndarray
    last_blind: np.ndarray


def forecasts(paths: Sequence[Path]) -> Forecasts:
    every_p, every_y, last_p, last_y = [], [], [], []
    for path in paths:
        history = read_history(path, topics=("/truth", "/belief", "/episode"))
        truth = drivers(history)
        last: dict[str, float] = {}
        for _, belief in sorted(history.beliefs.items()):
            for track in belief.tracks:
                if track.kinds is None or track.id not in truth:
                    continue
                every_p.append(float(track.kinds[BLIND]))
                every_y.append(truth[track.id] == "blind")
                last[track.id] = float(track.kinds[BLIND])
        last_p += list(last.values())
        last_y += [truth[car] == "blind" for car in last]
    return Forecasts(np.array(every_p), np.array(every_y, float), np.array(last_p), np.array(last_y, float))


def reliability(p: np.ndarray, blind: np.ndarray, bins: int = 5, interval: bool = False) -> list[dict[str, Any]]:
    """One row per non-empty bin of Pr(blind): forecasts, their mean p, the share truly blind (with
    its 95% Wilson interval when `interval`: for forecasts that are independent, one per driver)."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    rows = []
    for b in range(bins):
        inside = index == b
        if not inside.any():
            continue
        row: dict[str, Any] = {"pr_blind": f"{edges[b]:.1f}-{edges[b + 1]:.1f}", "forecasts": int(inside.sum()),
                               "blind": int(blind[inside].sum()), "mean_p": round(float(p[inside].mean()), 3),
                               "share_blind": round(float(blind[inside].mean()), 3)}
        if interval:
            low, high = wilson(int(blind[inside].sum()), int(inside.sum()))
            row |= {"low_95": round(low, 3), "high_95": round(high, 3)}
        rows.append(row)
    return rows


def brier(p: np.ndarray, blind: np.ndarray) -> float:
    return float(np.mean((p - blind) ** 2)) if len(p) else math.nan


def calibration(paths: Sequence[Path], bins: int = 5) -> dict[str, Any] | None:
    """The reliability tables of the recorded kind posterior in `paths` (None: no posterior recorded),
    over every decision and over each driver's last decision."""
    f = forecasts(paths)
    if not len(f.every_p):
        return None
    return {"forecasts": len(f.every_p), "brier": round(brier(f.every_p, f.every_blind), 4),
            "every_decision": reliability(f.every_p, f.every_blind, bins),
            "drivers": len(f.last_p), "drivers_brier": round(brier(f.last_p, f.last_blind), 4),
            "last_decision": reliability(f.last_p, f.last_blind, bins, interval=True)}
