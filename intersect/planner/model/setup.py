"""The paper model of one decision, built in Python from a `Belief`, an `EgoPath` and an `EpisodeConfig`
(`model_of`, `root_belief_of`) and read in compiled code."""

from __future__ import annotations

import math

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.planner.model.state import CA, CV, Model, RootBelief
from intersect.state import Belief


def psd_factor(matrix: np.ndarray) -> np.ndarray:
    """A matrix L with L L^T = matrix for a symmetric positive SEMI-definite matrix.

    Cholesky where it succeeds; otherwise the symmetric square root from the eigendecomposition
    (negative round-off eigenvalues clipped to zero). The CV process noise written in the CA state
    has zero acceleration rows, so Cholesky alone would fail on it.
    """
    sym = 0.5 * (matrix + matrix.T)
    try:
        return np.linalg.cholesky(sym)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(sym)
        return vectors * np.sqrt(np.clip(values, 0.0, None))


def action_costs(config: EpisodeConfig) -> np.ndarray:
    """Cost per configured action (Table III): +2 accelerate, 0 maintain, -2 moderate, -4 strong."""
    r = config.reward
    table = {2.0: r.accelerate, 0.0: r.maintain, -2.0: r.moderate_brake, -4.0: r.strong_brake}
    costs = []
    for a in config.actions:
        nearest = min(table, key=lambda k: abs(k - a))
        costs.append(table[nearest])
    return np.array(costs, dtype=np.float64)


def rollout_action_indices(actions: tuple[float, ...]) -> np.ndarray:
    """Indices of the actions the TTC rollout uses: accelerate, hold, moderate and strong brake."""
    arr = np.asarray(actions, dtype=np.float64)
    accelerate = int(np.argmax(arr))
    hold = int(np.argmin(np.abs(arr)))
    strong = int(np.argmin(arr))
    negative = np.where(arr < 0.0, arr, -np.inf)
    moderate = int(np.argmax(negative)) if np.any(arr < 0.0) else hold
    return np.array([accelerate, hold, moderate, strong], dtype=np.int64)


def kinematic_transitions(dt: float) -> np.ndarray:
    """The F (2, 6, 6) step_cars applies: CV moves at constant velocity with zero acceleration, CA
    at constant acceleration, each axis alone."""
    per_axis = (np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]),
                np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]]))
    return np.stack([np.kron(np.eye(2), f) for f in per_axis])


def axis_noise_factors(covariances: np.ndarray) -> np.ndarray:
    """(2, 3, 3) lower-triangular L per model with L L^T = the model's per-axis noise, from its
    full process noise (2, 6, 6), which must be kron(I2, Q_axis) (raises otherwise).

    Cholesky of the block's leading part of full rank: CV's acceleration row is zero, so its L has
    a zero last row, as step_cars assumes; a zero noise (sigma 0) gives a zero L.
    """
    out = np.zeros((2, 3, 3))
    for m, covariance in enumerate(covariances):
        block = covariance[:3, :3]
        if not np.allclose(covariance, np.kron(np.eye(2), block), rtol=1e-12, atol=0.0):
            raise ValueError("the process noise does not act on each axis alone")
        rank = 2 if m == CV else 3
        if np.any(block[rank:, :] != 0.0):
            raise ValueError("CV's process noise has an acceleration part")
        if np.any(block[:rank, :rank] != 0.0):
            out[m, :rank, :rank] = np.linalg.cholesky(block[:rank, :rank])
    return out


def car_table_of(shapes: np.ndarray) -> np.ndarray:
    """Model.car_table from each car's (heading, length, width): those, the heading's cos and sin,
    and half the diagonal."""
    heading, length, width = np.asarray(shapes, dtype=np.float64).reshape(-1, 3).T
    return np.ascontiguousarray(np.column_stack([heading, length, width, np.cos(heading), np.sin(heading),
                                                 0.5 * np.hypot(length, width)]))


def model_of(belief: Belief, path: EgoPath, config: EpisodeConfig) -> Model:
    """The planner's model of this decision: the belief's cars, the ego's path, the config."""
    from intersect.belief import switching_matrix, transition_matrices

    world, reward, planner = config.world, config.reward, config.planner
    dt = float(planner.period)
    f_cv, q_cv, f_ca, q_ca = transition_matrices(dt, config.belief)
    if not np.allclose(np.stack([f_cv, f_ca]), kinematic_transitions(dt), rtol=1e-12, atol=0.0):
        raise ValueError("the belief's CV/CA transitions are not the kinematics step_cars applies")
    switching = switching_matrix(dt, config.belief)
    accelerate, hold, brake, strong_brake = (int(i) for i in rollout_action_indices(config.actions))
    return Model(
        path=np.ascontiguousarray(np.column_stack([path.s, path.x, path.y, np.unwrap(path.heading)]), dtype=np.float64),
        actions=np.ascontiguousarray(np.column_stack([np.asarray(config.actions, float), action_costs(config)])),
        axis_noise=axis_noise_factors(np.stack([q_cv, q_ca])),
        car_table=car_table_of(np.array([[t.heading, t.length, t.width] for t in belief.tracks])),
        stay_cv=float(switching[CV, CV]),
        stay_ca=float(switching[CA, CA]),
        rollout_accelerate=accelerate, rollout_hold=hold, rollout_brake=brake, rollout_strong_brake=strong_brake,
        dt=dt,
        v_max=float(world.speed_limit),
        ego_length=float(belief.ego.length),
        ego_width=float(belief.ego.width),
        ego_reach=0.5 * math.hypot(belief.ego.length, belief.ego.width),
        s_entry=float(path.s_entry),
        s_exit=float(path.s_exit),
        s_goal=float(path.s_exit),  # the crossing reward is paid at the junction's exit (docs/planner.md)
        collision=float(reward.collision),
        crossing=float(reward.crossing),
        discount=float(planner.discount),
        ttc_threshold=float(config.ttc.threshold),
        sigma_p=float(config.sensor.sigma_p),
        sigma_v=float(config.sensor.sigma_v),
    )


def root_belief_of(belief: Belief) -> RootBelief:
    """The belief's tracks (each a Gaussian and its model probabilities) and its ego, as arrays."""
    tracks = belief.tracks

    def stacked(values: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
        if not values:
            return np.zeros((0, *shape))
        return np.ascontiguousarray(np.stack(values), dtype=np.float64)

    return RootBelief(
        track_mean=stacked([np.asarray(t.mean, float).reshape(6) for t in tracks], (6,)),
        track_cov_factor=stacked([psd_factor(np.asarray(t.cov, float)) for t in tracks], (6, 6)),
        track_mu=stacked([np.asarray(t.mu, float).reshape(2) for t in tracks], (2,)),
        ego_s=float(belief.ego.s),
        ego_v=float(belief.ego.speed),
    )
