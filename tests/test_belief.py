"""The IMM belief on synthetic trajectories, with the real filterpy."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2, multivariate_normal

from intersect.belief import (
    MU0_CV,
    PRIOR_SIGMA_A,
    SIGMA_V_CROSS,
    BeliefTracker,
    GaussianKalmanFilter,
    H,
    measurement_noise,
    predict_positions,
    predict_tracks,
    prior,
    switching_matrix,
    transition_matrices,
)
from intersect.config import BeliefConfig, ConfigError, SensorConfig
from intersect.prediction_error import PredictionLedger, prediction_rmse
from intersect.state import Belief, EgoState, Measurement, Observation, Track

# Explicit parameters, so that refitting the defaults does not silently change what is tested.
CONFIG = BeliefConfig(sigma_cv=0.2, sigma_ca=4.0, p_stay=0.95, horizons=15, prediction_dt=0.25)
SENSOR = SensorConfig(sigma_p=0.1, sigma_v=0.1)
EGO = EgoState(s=0.0, x=0.0, y=-20.0, heading=math.pi / 2, speed=0.0, accel=0.0, length=4.5, width=1.8)
HEADING = 0.3  # rad: a road not aligned with the axes, so the velocity noise is rotated
SPEED = 13.88  # m/s


def measure(car: str, x: float, y: float, speed: float, rng: np.random.Generator,
            heading: float = HEADING) -> Measurement:
    return Measurement(id=car, x=x + rng.normal(0, SENSOR.sigma_p), y=y + rng.normal(0, SENSOR.sigma_p),
                       heading=heading, speed=speed + rng.normal(0, SENSOR.sigma_v), length=5.0, width=1.8)


def straight_road(accel: Callable[[float], float], duration: float, period: float) -> np.ndarray:
    """(T, 5) rows t, x, y, heading, speed of a car on a straight road, exact kinematics."""
    rows, s, v = [], 0.0, SPEED
    for k in range(int(round(duration / period)) + 1):
        rows.append((k * period, s * math.cos(HEADING), s * math.sin(HEADING), HEADING, v))
        a = accel(k * period) if v > 0 else 0.0
        stop = period if a >= 0 else min(period, v / -a)
        s, v = s + v * stop + 0.5 * a * stop**2, max(0.0, v + a * stop)
    return np.array(rows)


def run(traj: np.ndarray, seed: int, config: BeliefConfig = CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """Track one car along traj: (T, 2) mu and (T, 2) filtered positions."""
    rng = np.random.default_rng(seed)
    tracker = BeliefTracker(config, SENSOR)
    mus, xy, t_last = [], [], None
    for k, (t, x, y, heading, speed) in enumerate(traj):
        obs = Observation(t=t, step=k, ego=EGO, measurements=(measure("car", x, y, speed, rng, heading),))
        (track,) = tracker.update(obs, 0.0 if t_last is None else t - t_last).tracks
        t_last = t
        mus.append(track.mu)
        xy.append(track.mean[[0, 3]])
    return np.array(mus), np.array(xy)


def braking(t: float) -> float:
    return -4.0 if t >= 5.0 else 0.0


# --- the model's matrices ---------------------------------------------------------------------


def test_transitions_compose_over_time() -> None:
    """Exact discretisation: two steps of dt equal one of 2 dt, for F and for Q, in both models."""
    f_cv, q_cv, f_ca, q_ca = transition_matrices(0.1, CONFIG)
    f2_cv, q2_cv, f2_ca, q2_ca = transition_matrices(0.2, CONFIG)
    np.testing.assert_allclose(f_ca @ f_ca, f2_ca, atol=1e-12)
    np.testing.assert_allclose(f_ca @ q_ca @ f_ca.T + q_ca, q2_ca, atol=1e-12)
    np.testing.assert_allclose(f_cv @ f_cv, f2_cv, atol=1e-12)
    np.testing.assert_allclose(f_cv @ q_cv @ f_cv.T + q_cv, q2_cv, atol=1e-12)
    assert np.all(f_cv[[2, 5]] == 0) and np.all(q_cv[[2, 5]] == 0)  # CV: no acceleration
    assert q_ca[2, 2] == pytest.approx(CONFIG.sigma_ca**2 * 0.1)  # white jerk: var(a) grows q dt


def test_switching_matrix_is_per_prediction_step_and_composes() -> None:
    p = switching_matrix(0.25, CONFIG)
    np.testing.assert_allclose(p, [[0.95, 0.05], [0.05, 0.95]])
    half = switching_matrix(0.125, CONFIG)
    np.testing.assert_allclose(half @ half, p, atol=1e-12)
    np.testing.assert_allclose(switching_matrix(0.1, CONFIG).sum(axis=1), 1.0)
    with pytest.raises(ConfigError):
        switching_matrix(0.25, BeliefConfig(p_stay=0.4))


def test_measurement_noise_is_speed_noise_along_heading() -> None:
    r = measurement_noise(HEADING, SENSOR, CONFIG)
    along = np.array([math.cos(HEADING), math.sin(HEADING)])
    across = np.array([-along[1], along[0]])
    assert along @ r[2:, 2:] @ along == pytest.approx(SENSOR.sigma_v**2)
    assert across @ r[2:, 2:] @ across == pytest.approx(SIGMA_V_CROSS**2)
    np.testing.assert_allclose(np.diag(r)[:2], SENSOR.sigma_p**2)


def test_measurement_noise_is_the_sensors_times_the_assumed_scale() -> None:
    same = measurement_noise(HEADING, SENSOR, CONFIG)
    assert np.array_equal(same, measurement_noise(HEADING, SENSOR, replace(CONFIG, noise_scale=1.0)))
    tenth = measurement_noise(HEADING, SENSOR, replace(CONFIG, noise_scale=0.1))
    along = np.array([math.cos(HEADING), math.sin(HEADING)])
    np.testing.assert_allclose(np.diag(tenth)[:2], (0.1 * SENSOR.sigma_p) ** 2)
    assert along @ tenth[2:, 2:] @ along == pytest.approx((0.1 * SENSOR.sigma_v) ** 2)


def test_closed_form_likelihood_matches_scipy() -> None:
    rng = np.random.default_rng(1)
    kf = GaussianKalmanFilter(dim_x=6, dim_z=4)
    kf.x, kf.P, kf.H = rng.normal(size=(6, 1)), np.eye(6) * 2.0, H
    kf.R = measurement_noise(HEADING, SENSOR, CONFIG)
    kf.update(rng.normal(size=(4, 1)))
    assert kf.log_likelihood == pytest.approx(multivariate_normal.logpdf(kf.y.ravel(), cov=kf.S))


# --- model probabilities ----------------------------------------------------------------------


@pytest.mark.parametrize("period", [0.1, 0.25])
def test_constant_speed_drives_mu_cv_up(period: float) -> None:
    traj = straight_road(lambda t: 0.0, 8.0, period)
    for seed in range(4):
        mus, _ = run(traj, seed)
        late = traj[:, 0] >= 3.0
        assert mus[late, 0].mean() > 0.8, f"seed {seed}: mean mu_cv {mus[late, 0].mean():.2f}"


@pytest.mark.parametrize("period", [0.1, 0.25])
def test_hard_braking_drives_mu_ca_up_within_a_second(period: float) -> None:
    traj = straight_road(braking, 8.0, period)
    t = traj[:, 0]
    for seed in range(4):
        mus, _ = run(traj, seed)
        assert mus[(t >= 3.0) & (t < 5.0), 1].mean() < 0.2, "cruising should look like CV"
        first_second = (t > 5.0) & (t <= 6.0)
        assert mus[first_second, 1].max() > 0.5, f"seed {seed}: mu_ca {mus[first_second, 1]}"
        braking_on = (t > 6.0) & (t < 8.0)  # still braking: the car stops at t = 8.47 s
        assert mus[braking_on, 1].mean() > 0.8


# --- accuracy and consistency -----------------------------------------------------------------


@pytest.mark.parametrize("accel", [lambda t: 0.0, braking], ids=["constant", "braking"])
def test_filtered_position_beats_raw_measurement(accel: Callable[[float], float]) -> None:
    traj = straight_road(accel, 8.0, 0.1)
    rng = np.random.default_rng(7)
    filtered, raw = [], []
    for seed in range(4):
        _, xy = run(traj, seed)
        truth = traj[:, 1:3]
        filtered.append(((xy - truth)[10:] ** 2).sum(axis=1))
        raw.append((rng.normal(0, SENSOR.sigma_p, size=truth[10:].shape) ** 2).sum(axis=1))
    rmse_filtered, rmse_raw = math.sqrt(np.mean(filtered)), math.sqrt(np.mean(raw))
    assert rmse_filtered < 0.5 * rmse_raw, (rmse_filtered, rmse_raw)


def nees_runs(model: int, dof: list[int], runs: int = 60, steps: int = 40,
              dt: float = 0.25) -> np.ndarray:
    """(steps,) NEES averaged over runs: truth drawn from filter `model`'s own process and sensor."""
    f, q = transition_matrices(dt, CONFIG)[2 * model: 2 * model + 2]
    rng = np.random.default_rng(11 + model)
    nees = np.zeros((runs, steps))
    for r in range(runs):
        first = Measurement("car", 0.0, 0.0, HEADING, SPEED, 5.0, 1.8)
        mean, cov = prior(first, SENSOR, CONFIG)
        truth = mean.ravel() + rng.multivariate_normal(np.zeros(6), cov)
        kf = GaussianKalmanFilter(dim_x=6, dim_z=4)
        kf.x, kf.P, kf.H, kf.F, kf.Q = mean, cov, H, f, q
        for k in range(steps):
            truth = f @ truth + rng.multivariate_normal(np.zeros(6), q)
            kf.R = measurement_noise(math.atan2(truth[4], truth[1]), SENSOR, CONFIG)
            z = H @ truth + rng.multivariate_normal(np.zeros(4), kf.R)
            kf.predict()
            kf.update(z.reshape(4, 1))
            e = truth[dof] - kf.x.ravel()[dof]
            nees[r, k] = e @ np.linalg.solve(kf.P[np.ix_(dof, dof)], e)
    return nees.mean(axis=0)


@pytest.mark.parametrize(("model", "dof"), [(1, [0, 1, 2, 3, 4, 5]), (0, [0, 1, 3, 4])],
                         ids=["CA-6dof", "CV-4dof"])
def test_nees_within_chi_square_bounds_on_matched_model(model: int, dof: list[int]) -> None:
    """Average NEES over N runs is chi2(N n)/N; CV has no acceleration, so its NEES has 4 DOF."""
    runs = 60
    nees = nees_runs(model, dof, runs=runs)
    low, high = chi2.ppf([0.025, 0.975], runs * len(dof)) / runs
    inside = np.mean((nees > low) & (nees < high))
    assert inside >= 0.85, f"only {inside:.0%} of steps inside [{low:.2f}, {high:.2f}]: {nees.round(2)}"
    overall_low, overall_high = chi2.ppf([0.025, 0.975], runs * nees.size * len(dof)) / (runs * nees.size)
    assert overall_low < nees.mean() < overall_high * 1.05  # 5% slack: steps are not independent


# --- lifecycle ---------------------------------------------------------------------------------


def test_tracks_start_update_and_end_with_ids() -> None:
    rng = np.random.default_rng(3)
    tracker = BeliefTracker(CONFIG, SENSOR)
    with pytest.raises(RuntimeError):
        _ = tracker.belief
    ids_per_step = [("b", "a"), ("a", "b", "c"), ("c", "a")]
    for k, ids in enumerate(ids_per_step):
        ms = tuple(measure(i, 10.0 * j + k * SPEED * 0.25, 0.0, SPEED, rng) for j, i in enumerate(ids))
        belief = tracker.update(Observation(t=k * 0.25, step=k * 5, ego=EGO, measurements=ms), 0.25)
        assert [tr.id for tr in belief.tracks] == sorted(ids)
        assert belief.t == k * 0.25 and belief.ego == EGO and tracker.belief is belief
    ages = {tr.id: tr.age for tr in belief.tracks}
    assert ages == {"a": 2, "c": 1}  # a updated twice after its start; b gone; c updated once
    track = belief.tracks[0]
    assert track.mean.shape == (6,) and track.cov.shape == (6, 6) and track.mu.shape == (2,)
    assert track.mu.sum() == pytest.approx(1.0) and track.heading == HEADING and track.length == 5.0


def test_new_track_prior_is_the_measurement() -> None:
    m = Measurement("a", 3.0, 4.0, HEADING, 10.0, 5.0, 1.8)
    belief = BeliefTracker(CONFIG, SENSOR).update(Observation(0.0, 0, EGO, (m,)), 0.0)
    (track,) = belief.tracks
    v = 10.0 * np.array([math.cos(HEADING), math.sin(HEADING)])
    np.testing.assert_allclose(track.mean, [3.0, v[0], 0.0, 4.0, v[1], 0.0])
    np.testing.assert_allclose(track.mu, [MU0_CV, 1 - MU0_CV])
    assert track.cov[2, 2] == pytest.approx(PRIOR_SIGMA_A**2) and track.age == 0


# --- prediction --------------------------------------------------------------------------------


def track_with(mean: list[float], mu: list[float]) -> Track:
    return Track(id="a", mean=np.array(mean, dtype=float), cov=np.eye(6), mu=np.array(mu),
                 heading=0.0, length=5.0, width=1.8)


def test_predict_positions_of_a_cv_track_is_x_plus_v_t() -> None:
    track = track_with([1.0, 10.0, 0.0, -2.0, 3.0, 0.0], [0.9, 0.1])
    k = np.arange(1, 16)[:, None] * 0.25
    np.testing.assert_allclose(predict_positions(track, 15, 0.25, CONFIG), [1.0, -2.0] + k * [10.0, 3.0])


def test_predict_positions_mixes_models_by_mu() -> None:
    """With p_stay = 1 the models never switch: the mean is mu_cv (x + v t) + mu_ca (x + v t + a t^2/2)."""
    config = BeliefConfig(p_stay=1.0)
    track = track_with([0.0, 10.0, -4.0, 0.0, 0.0, 2.0], [0.25, 0.75])
    t = np.arange(1, 11)[:, None] * 0.25
    cv, ca = t * [10.0, 0.0], t * [10.0, 0.0] + 0.5 * t**2 * [-4.0, 2.0]
    np.testing.assert_allclose(predict_positions(track, 10, 0.25, config), 0.25 * cv + 0.75 * ca)
    switching = predict_positions(track, 10, 0.25, CONFIG)  # p_stay < 1: mu drifts, so does the mean
    assert not np.allclose(switching, 0.25 * cv + 0.75 * ca)


def test_predict_tracks_is_predict_positions_for_every_track() -> None:
    rng = np.random.default_rng(5)
    tracker = BeliefTracker(CONFIG, SENSOR)
    for k in range(12):  # "b" brakes, so the two tracks differ in mean and mu
        ms = (measure("a", 0.0, 1.0 + SPEED * k * 0.25, SPEED, rng, heading=math.pi / 2),
              measure("b", 30.0 - 0.5 * k, 0.0, max(0.0, SPEED - k), rng, heading=math.pi))
        belief = tracker.update(Observation(k * 0.25, k, EGO, ms), 0.25)
    predictions = predict_tracks(belief, CONFIG)
    assert set(predictions) == {"a", "b"}
    for track in belief.tracks:
        assert predictions[track.id].shape == (CONFIG.horizons, 2)
        np.testing.assert_allclose(predictions[track.id],
                                   predict_positions(track, CONFIG.horizons, CONFIG.prediction_dt, CONFIG))
    assert predict_tracks(Belief(t=0.0, ego=EGO), CONFIG) == {}


def test_predict_positions_with_a_model_of_zero_probability() -> None:
    track = track_with([0.0, 10.0, 1.0, 0.0, 0.0, 0.0], [1.0, 0.0])
    xy = predict_positions(track, 4, 0.25, BeliefConfig(p_stay=1.0))
    np.testing.assert_allclose(xy[:, 0], 10.0 * 0.25 * np.arange(1, 5))  # pure CV: no acceleration


# --- prediction error ---------------------------------------------------------------------------


def test_prediction_ledger_pairs_horizon_errors() -> None:
    ledger = PredictionLedger(prediction_dt=0.25, tolerance=0.025)
    ledger.add(0.0, {"a": np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]),
                     "b": np.array([[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]])})
    ledger.add(0.25, {"a": np.array([[5.0, 0.0], [6.0, 0.0], [7.0, 0.0]])})
    found = []
    for step in range(1, 30):
        t = step * 0.05 + 1e-9 * step  # SUMO time drifts a little
        truth = {"a": (t * 4.0, 0.0)} | ({"b": (0.0, 0.0)} if t < 0.4 else {})  # b leaves at 0.4 s
        found += ledger.observe(t, truth)
    got = sorted((e.t_made, e.track_id, e.horizon) for e in found)
    assert got == [(0.0, "a", 1), (0.0, "a", 2), (0.0, "a", 3), (0.0, "b", 1),
                   (0.25, "a", 1), (0.25, "a", 2), (0.25, "a", 3)]
    e = next(e for e in found if (e.t_made, e.track_id, e.horizon) == (0.25, "a", 2))
    assert (e.pred_x, e.true_x) == (6.0, pytest.approx(3.0)) and e.error_m == pytest.approx(3.0)
    b = next(e for e in found if e.track_id == "b")
    assert b.error_m == pytest.approx(1.0) and len(ledger) == 0


def test_prediction_ledger_forgets_a_time_never_observed() -> None:
    ledger = PredictionLedger()
    ledger.add(0.0, {"a": np.zeros((2, 2))})
    assert ledger.observe(0.35, {"a": (0.0, 0.0)}) == []  # 0.25 s passed unobserved
    (e,) = ledger.observe(0.5, {"a": (3.0, 4.0)})
    assert e.horizon == 2 and e.error_m == pytest.approx(5.0)


def test_prediction_rmse_replays_trajectories() -> None:
    steady = straight_road(lambda t: 0.0, 10.0, 0.05)
    score = prediction_rmse([steady], CONFIG, horizons=10)
    assert score.count[0] == 40 and score.count[9] == 31  # 41 decisions, 0.25 s apart, in 10 s
    assert score.mean[9] < 0.6 and np.all(np.diff(score.mean) > -0.02)
    stopping = prediction_rmse([straight_road(braking, 10.0, 0.05)], CONFIG, horizons=10)
    assert stopping.mean[9] > 2 * score.mean[9]  # a manoeuvre is harder to predict
    assert np.all(stopping.rmse >= stopping.mean - 1e-12)
