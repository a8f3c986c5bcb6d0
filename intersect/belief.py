"""The belief about the other cars (Section II-B.5): one IMM track per car.

Each track mixes two linear Gaussian kinematic models (Bar-Shalom, Li & Kirubarajan 2001, ch. 6)
with filterpy's `IMMEstimator`, both written in one state per car,

    s = [x, vx, ax, y, vy, ay]      (m, m/s, m/s^2; x east, y north)

because filterpy mixes the filters' states, so every filter must share one state size:

* CV, white-noise acceleration of spectral density q_cv = sigma_cv^2 on each axis. Inside the CA
  state the CV transition has zero acceleration rows: under CV the car's acceleration *is* zero,
  so after a CV prediction a = 0 with no variance, and the CV-conditioned estimate never carries an
  acceleration forward (a decaying acceleration would be a third model, Singer's, not CV).
* CA, Wiener-process acceleration (white-noise jerk) of spectral density q_ca = sigma_ca^2.

The models switch as a Markov chain: p_stay is the probability that a model persists over one
`prediction_dt` (0.25 s), converted to any other dt through the chain's continuous-time generator
(`switching_matrix`). The measurement is z = [x, y, vx, vy], with vx, vy from the measured speed
along the exactly known heading (`measurement_noise`). Tracks are associated by the simulator's
vehicle id, as the paper assumes it knows which measurement belongs to which car. See docs/belief.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter

from intersect.config import BeliefConfig, ConfigError, SensorConfig
from intersect.state import Belief, Measurement, Observation, Track

STATE = ("x", "vx", "ax", "y", "vy", "ay")
MODELS = ("cv", "ca")
POSITION = (0, 3)  # indices of x, y in the state
VELOCITY = (1, 4)  # indices of vx, vy
ACCELERATION = (2, 5)  # indices of ax, ay
# A new track's prior, which the fit does not touch: mu_CV (the models equally likely), the std of
# its unmeasured acceleration per axis (m/s^2); and the velocity noise floor across the (exact)
# heading (m/s) that keeps R positive definite.
MU0_CV = 0.5
PRIOR_SIGMA_A = 2.0
SIGMA_V_CROSS = 0.05

# z = H s picks [x, y, vx, vy] out of [x, vx, ax, y, vy, ay].
H = np.zeros((4, 6))
H[0, 0] = H[1, 3] = H[2, 1] = H[3, 4] = 1.0
H.flags.writeable = False

_DT_DIGITS = 9  # dt is rounded to a nanosecond before it keys the matrix caches


# ----------------------------------------------------------------------------------------------
# Dynamics
# ----------------------------------------------------------------------------------------------


def _per_axis(block: np.ndarray) -> np.ndarray:
    """The same 3x3 (position, velocity, acceleration) block on the x and the y axis."""
    return np.kron(np.eye(2), block)


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.flags.writeable = False
    return arrays


@lru_cache(maxsize=64)
def _transition(dt: float, sigma_cv: float, sigma_ca: float) -> tuple[np.ndarray, ...]:
    q_cv, q_ca = sigma_cv**2, sigma_ca**2
    f_cv = np.array([[1.0, dt, 0.0],
                     [0.0, 1.0, 0.0],
                     [0.0, 0.0, 0.0]])
    g_cv = q_cv * np.array([[dt**3 / 3, dt**2 / 2, 0.0],
                            [dt**2 / 2, dt, 0.0],
                            [0.0, 0.0, 0.0]])
    f_ca = np.array([[1.0, dt, dt**2 / 2],
                     [0.0, 1.0, dt],
                     [0.0, 0.0, 1.0]])
    g_ca = q_ca * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                            [dt**3 / 6, dt**2 / 2, dt]])
    return _frozen(_per_axis(f_cv), _per_axis(g_cv), _per_axis(f_ca), _per_axis(g_ca))


def transition_matrices(
    dt: float, config: BeliefConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(F_cv, Q_cv, F_ca, Q_ca), each 6x6 in [x, vx, ax, y, vy, ay], for a step of dt seconds.

    s' = F s + w, w ~ N(0, Q), the discretised continuous-time models of Bar-Shalom et al.
    (2001, sec. 6.2.2 and 6.2.3): per axis, with q = sigma^2,

        CV:  F = [[1, dt, 0], [0, 1, 0], [0, 0, 0]]
             Q = q_cv [[dt^3/3, dt^2/2, 0], [dt^2/2, dt, 0], [0, 0, 0]]
        CA:  F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
             Q = q_ca [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

    The returned arrays are cached per dt and read-only; copy before changing them.
    """
    if dt <= 0:
        raise ValueError(f"dt={dt} must be positive")
    f_cv, q_cv, f_ca, q_ca = _transition(round(dt, _DT_DIGITS), config.sigma_cv, config.sigma_ca)
    return f_cv, q_cv, f_ca, q_ca


@lru_cache(maxsize=64)
def _switching(dt: float, p_stay: float, step: float) -> np.ndarray:
    if not 0.5 <= p_stay <= 1.0:
        raise ConfigError(f"belief.p_stay={p_stay} must lie in [0.5, 1]: below 0.5 the two-model "
                          "chain has no continuous-time generator, so no matrix for another dt")
    stay = 0.5 + 0.5 * (2.0 * p_stay - 1.0) ** (dt / step)
    (m,) = _frozen(np.array([[stay, 1.0 - stay], [1.0 - stay, stay]]))
    return m


def switching_matrix(dt: float, config: BeliefConfig) -> np.ndarray:
    """p[i, j] = Pr(model j after dt | model i now), i, j in (CV, CA); rows sum to one.

    config.p_stay is defined over one prediction_dt (0.25 s). The symmetric two-state chain with
    switching rate lam has p_stay(dt) = 1/2 + 1/2 exp(-2 lam dt), so
    p_stay(dt) = 1/2 + 1/2 (2 p_stay - 1)^(dt / prediction_dt), which is p^(dt/prediction_dt) as a
    matrix power: two steps of 0.125 s compose exactly into one of 0.25 s.
    This is also filterpy's convention (its code uses M[i, j] as i -> j, whatever its docstring says).
    """
    if dt <= 0:
        raise ValueError(f"dt={dt} must be positive")
    return _switching(round(dt, _DT_DIGITS), config.p_stay, config.prediction_dt)


# ----------------------------------------------------------------------------------------------
# Measurement
# ----------------------------------------------------------------------------------------------


def measurement_vector(m: Measurement) -> np.ndarray:
    """z = [x, y, speed cos(heading), speed sin(heading)] as a (4, 1) column."""
    return np.array([[m.x], [m.y], [m.speed * math.cos(m.heading)], [m.speed * math.sin(m.heading)]])


def measurement_noise(heading: float, sensor: SensorConfig, config: BeliefConfig) -> np.ndarray:
    """R (4x4) for z = [x, y, vx, vy].

    Position: sigma_p^2 on x and y. Velocity: the speed error n ~ N(0, sigma_v^2) lies along the
    known heading u = (cos h, sin h), so Cov(v) = sigma_v^2 u u^T, plus sigma_cross^2 n n^T across
    it (n = u rotated by 90 deg) so R stays positive definite and absorbs the small mismatch between
    a car's heading and its direction of travel. R is the paper's diagonal R in (x, y, speed),
    rotated into Cartesian velocity. The noise is the one the belief assumes: the sensor's times
    belief.noise_scale (1 by default: the sensor's own).
    """
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    r = np.zeros((4, 4))
    sigma_p, sigma_v = sensor.sigma_p * config.noise_scale, sensor.sigma_v * config.noise_scale
    r[0, 0] = r[1, 1] = sigma_p**2
    r[2:, 2:] = sigma_v**2 * np.outer(u, u) + SIGMA_V_CROSS**2 * np.outer(n, n)
    return r


# ----------------------------------------------------------------------------------------------
# Tracks
# ----------------------------------------------------------------------------------------------


def prior(m: Measurement, sensor: SensorConfig, config: BeliefConfig) -> tuple[np.ndarray, np.ndarray]:
    """A new track's mean (6, 1) and covariance (6, 6) from its first measurement.

    Position and velocity are the measurement, with the measurement's covariance; the acceleration
    is unmeasured: zero mean, std PRIOR_SIGMA_A per axis, uncorrelated with the rest.
    """
    z = measurement_vector(m).ravel()
    r = measurement_noise(m.heading, sensor, config)
    mean = np.zeros((6, 1))
    mean[list(POSITION), 0] = z[:2]
    mean[list(VELOCITY), 0] = z[2:]
    observed = [POSITION[0], POSITION[1], VELOCITY[0], VELOCITY[1]]
    cov = np.zeros((6, 6))
    cov[np.ix_(observed, observed)] = r
    cov[list(ACCELERATION), list(ACCELERATION)] = PRIOR_SIGMA_A**2
    return mean, cov


_LOG_2PI = math.log(2.0 * math.pi)


class GaussianKalmanFilter(KalmanFilter):
    """filterpy's KalmanFilter with the innovation log-likelihood in closed form.

    log N(y; 0, S) = -(y^T S^-1 y + log det S + dim_z log 2 pi) / 2, with the S^-1 that filterpy's
    update has already computed, instead of scipy's multivariate_normal, which rebuilds an
    eigendecomposition on every call and was half the cost of an IMM update (bench_belief.py).
    """

    @property
    def log_likelihood(self) -> float:
        if self._log_likelihood is None:
            y = self.y.ravel()
            _, log_det = np.linalg.slogdet(self.S)
            self._log_likelihood = -0.5 * float(y @ self.SI @ y + log_det + y.size * _LOG_2PI)
        return self._log_likelihood


def _kalman_filter(mean: np.ndarray, cov: np.ndarray) -> KalmanFilter:
    kf = GaussianKalmanFilter(dim_x=6, dim_z=4)
    kf.x = mean.copy()
    kf.P = cov.copy()
    kf.H = H
    return kf


@dataclass
class _TrackFilter:
    """One car's IMM and the latest measurement's exact attributes."""

    imm: IMMEstimator
    heading: float
    length: float
    width: float
    age: int = 0

    @property
    def cv(self) -> KalmanFilter:
        return self.imm.filters[0]

    @property
    def ca(self) -> KalmanFilter:
        return self.imm.filters[1]


def _start(m: Measurement, sensor: SensorConfig, config: BeliefConfig) -> _TrackFilter:
    """A new IMM: both filters at the prior, mu = (MU0_CV, 1 - MU0_CV). M is set per dt in _predict."""
    mean, cov = prior(m, sensor, config)
    mu = np.array([MU0_CV, 1.0 - MU0_CV])
    imm = IMMEstimator([_kalman_filter(mean, cov), _kalman_filter(mean, cov)], mu,
                       switching_matrix(config.prediction_dt, config))
    return _TrackFilter(imm=imm, heading=m.heading, length=m.length, width=m.width)


def _predict(track: _TrackFilter, dt: float, config: BeliefConfig) -> None:
    """IMM mixing and prediction over dt (skipped for dt = 0: the state has not moved)."""
    if dt <= 0:
        return
    f_cv, q_cv, f_ca, q_ca = transition_matrices(dt, config)
    track.cv.F, track.cv.Q = f_cv, q_cv
    track.ca.F, track.ca.Q = f_ca, q_ca
    track.imm.M = switching_matrix(dt, config)
    track.imm._compute_mixing_probabilities()  # mixing weights for this dt's switching matrix
    track.imm.predict()


def _correct(track: _TrackFilter, m: Measurement, sensor: SensorConfig, config: BeliefConfig) -> None:
    """IMM update with one measurement: both Kalman updates, then model probabilities."""
    r = measurement_noise(m.heading, sensor, config)
    track.cv.R = r
    track.ca.R = r
    track.imm.update(measurement_vector(m))
    track.heading, track.length, track.width = m.heading, m.length, m.width
    track.age += 1


def _snapshot(track_id: str, track: _TrackFilter) -> Track:
    return Track(id=track_id, mean=track.imm.x.ravel().copy(), cov=track.imm.P.copy(),
                 mu=np.asarray(track.imm.mu, dtype=float).copy(), heading=track.heading,
                 length=track.length, width=track.width, age=track.age)


class BeliefTracker:
    """The belief updater: one IMM per car id, predicted and corrected at every observation."""

    def __init__(self, belief: BeliefConfig, sensor: SensorConfig, coast_sigma: float = 0.0) -> None:
        self.config = belief
        self.sensor = sensor
        self.coast_sigma = coast_sigma  # m; 0: a track ends when its car is not measured
        self._tracks: dict[str, _TrackFilter] = {}
        self._belief: Belief | None = None

    def update(self, obs: Observation, dt: float) -> Belief:
        """Predict every track by dt, correct it with its car's measurement, start a track for each
        new id, and drop each track whose id is no longer measured (the car left the area)."""
        measured = {m.id: m for m in obs.measurements}
        self._tracks = {i: t for i, t in self._tracks.items() if i in measured or self._coasts(t, dt)}
        for track_id, m in measured.items():
            track = self._tracks.get(track_id)
            if track is None:
                self._tracks[track_id] = _start(m, self.sensor, self.config)
                continue
            _predict(track, dt, self.config)
            _correct(track, m, self.sensor, self.config)
        tracks = tuple(_snapshot(i, self._tracks[i]) for i in sorted(self._tracks))
        self._belief = Belief(t=obs.t, ego=obs.ego, tracks=tracks)
        return self._belief

    def _coasts(self, track: _TrackFilter, dt: float) -> bool:
        """Whether an unmeasured track is kept (on an occluded junction: its car may be hidden, not
        gone): predicted by dt, kept while it is in range and its position's standard deviation is
        within coast_sigma, dropped once its uncertainty says the car could be anywhere."""
        if self.coast_sigma <= 0:
            return False
        _predict(track, dt, self.config)
        mean = track.imm.x.ravel()
        x, y = mean[0], mean[3]
        spread = math.sqrt(max(track.imm.P[0, 0], track.imm.P[3, 3]))
        return math.hypot(x, y) <= self.sensor.range and spread <= self.coast_sigma

    @property
    def belief(self) -> Belief:
        """The latest belief; before the first update, an error (there is no ego state yet)."""
        if self._belief is None:
            raise RuntimeError("BeliefTracker.belief is read before the first update(obs, dt)")
        return self._belief


# ----------------------------------------------------------------------------------------------
# Prediction
# ----------------------------------------------------------------------------------------------


def _expected_positions(means: np.ndarray, mu: np.ndarray, horizons: int, dt: float,
                        config: BeliefConfig) -> np.ndarray:
    """(N, horizons, 2) expected positions of N cars, from their means (N, 6) and mu (N, 2).

    One IMM interaction and prediction per step, without measurements: with
    omega[i, j] = Pr(model i before | model j after) = p[i, j] mu[i] / cbar[j], cbar = mu p,
    the model-conditioned means follow m_j <- F_j sum_i omega[i, j] m_i and mu <- cbar.
    """
    f_cv, _, f_ca, _ = transition_matrices(dt, config)
    f = np.stack([f_cv, f_ca])  # (model, 6, 6)
    p = switching_matrix(dt, config)
    conditioned = np.repeat(means[:, None, :], 2, axis=1)  # (car, model, 6): both start at the mean
    out = np.empty((len(means), horizons, 2))
    for k in range(horizons):
        cbar = np.maximum(mu @ p, 1e-300)  # a model with no probability gets no mass (p_stay = 1)
        omega = p[None] * mu[:, :, None] / cbar[:, None, :]
        mixed = np.einsum("nij,nis->njs", omega, conditioned)
        conditioned = np.einsum("jab,njb->nja", f, mixed)
        mu = cbar
        out[:, k] = np.einsum("nj,njs->ns", mu, conditioned)[:, list(POSITION)]
    return out


def predict_positions(track: Track, horizons: int, dt: float, config: BeliefConfig) -> np.ndarray:
    """(horizons, 2): the expected x, y of the car at k dt, k = 1..horizons.

    The exact mean of the jump-Markov model the planner samples: the state starts at track.mean,
    the model at track.mu; at each step the model first switches with switching_matrix(dt), then
    the state moves with the new model's F (and Q, which does not move the mean). The prediction
    is the mu-weighted mixture of the model-conditioned means (`_expected_positions`).
    """
    means = np.asarray(track.mean, dtype=float)[None]
    return _expected_positions(means, np.asarray(track.mu, dtype=float)[None], horizons, dt, config)[0]


def predict_tracks(belief: Belief, config: BeliefConfig) -> dict[str, np.ndarray]:
    """id -> (config.horizons, 2) predicted positions at k prediction_dt, for every track."""
    if not belief.tracks:
        return {}
    means = np.stack([t.mean for t in belief.tracks]).astype(float)
    mu = np.stack([t.mu for t in belief.tracks]).astype(float)
    xy = _expected_positions(means, mu, config.horizons, config.prediction_dt, config)
    return {t.id: xy[n] for n, t in enumerate(belief.tracks)}
