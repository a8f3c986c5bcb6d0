"""The pomcpow planner's driver model fitted to recorded reactive traffic (`intersect fit-model`).

A *case* is one track at one recorded decision: its belief (the IMM's estimate the planner starts
from), the ego's recorded trajectory over the next `horizon` planner steps, and the car's true
along-lane positions at those steps. The driver model (intersect.planner.traffic) predicts the
car from the belief while the ego follows its recorded trajectory, exactly as the planner
imagines it, except that the ego's motion is the one that happened.

The fit, on the training runs: coordinate descent over a grid of each behaviour parameter (IDM's
accel, decel, tau, min_gap; when drivers start to yield, commit_offset; where they stop,
conflict_offset), minimising the mean position error of the noise-free prediction at the horizon
(2.5 s); then the acceleration noise, chosen so that the normalised estimation error squared
(NEES, along the lane) of the sampled prediction at the horizon is nearest its expected value 1.
The held-out runs are then scored: mean error at the horizon and NEES, beside the IMM's own CV/CA
prediction of the same cases (intersect.belief.predict_tracks).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from intersect.belief import predict_tracks
from intersect.config import DriverModelConfig, EpisodeConfig
from intersect.planner.traffic import Scene, belief_lane_states, imagine, imagine_many, sample_cars, scene_of
from recordings.history import read_history
from recordings.run import RunError

HORIZON = 10  # planner steps: 2.5 s at 0.25 s, the paper's prediction figure
NEAR = 60.0  # m: cars farther from the junction's centre at the decision are not cases
GRID = {  # the values coordinate descent tries for each parameter
    "commit_offset": (-2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0),
    "conflict_offset": (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0),
    "accel": (1.5, 2.0, 2.6, 3.2),
    "decel": (2.0, 3.0, 4.5, 6.0),
    "tau": (0.6, 0.8, 1.0, 1.2, 1.5),
    "min_gap": (1.5, 2.5, 3.5),
    "yield_margin": (0.0, 0.5, 1.0, 2.0, 4.0),
}
NOISE_GRID = (0.05, 0.1, 0.2, 0.3, 0.5, 0.8, 1.2)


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
    true_xy: np.ndarray  # (2,) the car's true position at the horizon
    imm_xy: np.ndarray  # (2,) the IMM's CV/CA prediction of it


def episode_cases(path: Path, every: float = 0.5) -> list[Case]:
    """The cases of one recording: each decision `every` seconds apart, each track within NEAR m
    of the junction that is still seen HORIZON steps later."""
    history = read_history(path)
    config, ego_path = history.config, history.ego_path
    records = history.steps()
    dt = config.planner.period
    per_step = int(round(dt / config.world.step_length))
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
        truth_then = {c.id: (c.x, c.y) for c in records[end].truth.cars}
        model_config = replace(config, pomcpow=replace(config.pomcpow, drivers=DriverModelConfig()))
        scene = scene_of(belief, ego_path, model_config)
        means, factors = belief_lane_states(belief)
        imm = predict_tracks(belief, replace(config.belief, horizons=HORIZON, prediction_dt=dt))
        for i, track in enumerate(belief.tracks):
            if track.id not in truth_then or math.hypot(track.mean[0], track.mean[3]) > NEAR:
                continue
            cases.append(Case(scene, i, means, factors, ego_s, ego_v, np.array(truth_then[track.id]),
                              imm[track.id][HORIZON - 1]))
    return cases


def load_cases(paths: Iterable[Path]) -> list[Case]:
    cases: list[Case] = []
    for path in paths:
        cases += episode_cases(path)
    if not cases:
        raise DriverFitError("the recordings hold no car near the junction to fit the driver model on")
    return cases


def with_drivers(scene: Scene, drivers: DriverModelConfig) -> Scene:
    return scene._replace(idm_accel=drivers.accel, idm_decel=drivers.decel, idm_tau=drivers.tau,
                          idm_min_gap=drivers.min_gap, idm_delta=drivers.delta, max_decel=drivers.max_decel,
                          accel_noise=drivers.accel_noise, s_commit=scene.s_entry + drivers.commit_offset,
                          conflict_offset=drivers.conflict_offset,
                          yield_margin=drivers.yield_margin)


def lane_xy(scene: Scene, index: int, u: np.ndarray) -> np.ndarray:
    """World positions (..., 2) of along-lane positions u of car `index`."""
    c, s, w = scene.cars[index, 0], scene.cars[index, 1], scene.cars[index, 2]
    return np.stack([u * c - w * s, u * s + w * c], axis=-1)


def mean_error(cases: Sequence[Case], drivers: DriverModelConfig) -> float:
    """Mean position error at the horizon of the noise-free prediction from the belief's mean."""
    quiet = replace(drivers, accel_noise=0.0)
    errors = []
    scenes: dict[int, Scene] = {}
    for case in cases:
        scene = scenes.setdefault(id(case.scene), with_drivers(case.scene, quiet))
        cars = np.empty((len(case.means), 4))
        sample_cars(case.means, np.zeros_like(case.factors), drivers.desired_speed, 0.0, cars)
        u = imagine(scene, cars, case.ego_s, case.ego_v)[-1, case.index]
        errors.append(float(np.hypot(*(lane_xy(scene, case.index, np.array(u)) - case.true_xy))))
    return float(np.mean(errors))


def sampled_scores(cases: Sequence[Case], drivers: DriverModelConfig, samples: int = 30,
                   seed: int = 0) -> dict[str, float]:
    """Mean error of the sampled prediction's mean at the horizon, and its NEES along the lane."""
    errors, nees = [], []
    desired = np.array([drivers.desired_speed, drivers.desired_speed_dev])
    scenes: dict[int, Scene] = {}
    for n, case in enumerate(cases):
        scene = scenes.setdefault(id(case.scene), with_drivers(case.scene, drivers))
        u = imagine_many(scene, case.means, case.factors, desired, case.ego_s, case.ego_v, samples,
                         seed + n)[:, -1, case.index]
        mean = lane_xy(scene, case.index, np.array(u.mean()))
        errors.append(float(np.hypot(*(mean - case.true_xy))))
        c, s = scene.cars[case.index, 0], scene.cars[case.index, 1]
        true_u = case.true_xy[0] * c + case.true_xy[1] * s
        nees.append((true_u - u.mean()) ** 2 / max(u.var(ddof=1), 1e-6))
    return {"mean_error_m": float(np.mean(errors)), "nees": float(np.mean(nees)),
            "nees_median": float(np.median(nees)), "cases": len(cases)}


def imm_error(cases: Sequence[Case]) -> float:
    """The IMM's CV/CA prediction's mean error at the horizon on the same cases."""
    return float(np.mean([np.hypot(*(c.imm_xy - c.true_xy)) for c in cases]))


def fit(train: Sequence[Path], holdout: Sequence[Path] = (), rounds: int = 2,
        base: DriverModelConfig | None = None) -> dict[str, Any]:
    """Fit the driver model on `train` and score it on `holdout` (see the module docstring)."""
    cases = load_cases(train)
    drivers = base or DriverModelConfig()
    trace = [{"drivers": asdict(drivers), "mean_error_m": mean_error(cases, drivers)}]
    for _ in range(rounds):
        for name, values in GRID.items():
            scored = [(mean_error(cases, replace(drivers, **{name: v})), v) for v in values]
            best_error, best = min(scored)
            drivers = replace(drivers, **{name: best})
            trace.append({"parameter": name, "value": best, "mean_error_m": best_error})
    noise = [(abs(sampled_scores(cases, replace(drivers, accel_noise=s))["nees"] - 1.0), s) for s in NOISE_GRID]
    drivers = replace(drivers, accel_noise=min(noise)[1])
    out: dict[str, Any] = {"drivers": asdict(drivers), "train_episodes": len(train), "train": {
        **sampled_scores(cases, drivers), "imm_mean_error_m": imm_error(cases),
        "paper_drivers_mean_error_m": sampled_scores(cases, DriverModelConfig())["mean_error_m"]},
        "trace": trace, "horizon_s": HORIZON * EpisodeConfig().planner.period}
    if holdout:
        held = load_cases(holdout)
        out["holdout_episodes"] = len(holdout)
        out["holdout"] = {**sampled_scores(held, drivers, seed=1), "imm_mean_error_m": imm_error(held)}
    return out


def overrides(result: dict[str, Any]) -> dict[str, Any]:
    """The fitted model as dotted config overrides (what `--config MODEL.json` applies)."""
    names = {f.name for f in fields(DriverModelConfig)}
    return {f"pomcpow.drivers.{k}": v for k, v in result["drivers"].items() if k in names}
