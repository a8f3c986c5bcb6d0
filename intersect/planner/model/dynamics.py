"""The paper model's dynamics, compiled: the ego along its path, the imagined cars' CV/CA steps, collision,
sampling the root belief, observing, and the TTC rollout rule."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from intersect.kinematics import boxes_overlap, time_to_line
from intersect.planner.model.state import (
    ACCEL,
    AX,
    AY,
    CA,
    CAR_COS,
    CAR_LENGTH,
    CAR_REACH,
    CAR_SIN,
    CAR_WIDTH,
    CV,
    STATE_SIZE,
    VX,
    VY,
    EgoPose,
    Model,
    RootBelief,
    X,
    Y,
)
from intersect.planner.rng import RngState, normal, uniform


@njit(cache=True, inline="always")
def step_ego(s: float, v: float, accel: float, dt: float, v_max: float) -> tuple[float, float]:
    """Eq. (1) along the path for dt seconds, the speed kept in [0, v_max]."""
    v = min(max(v, 0.0), v_max)
    v_next = v + accel * dt
    if v_next < 0.0:  # stops within the step, then stays stopped
        t = -v / accel
        return s + v * t + 0.5 * accel * t * t, 0.0
    if v_next > v_max:  # reaches the speed limit within the step, then cruises
        t = (v_max - v) / accel if accel > 0.0 else 0.0
        return s + v * t + 0.5 * accel * t * t + v_max * (dt - t), v_max
    return s + v * dt + 0.5 * accel * dt * dt, v_next


@njit(cache=True, inline="always")
def axis_noise_draw(factor: tuple[float, float, float, float, float, float], rank: int,
                    rng: RngState) -> tuple[float, float, float, RngState]:
    """One axis's (position, velocity, acceleration) noise L z, z ~ N(0, I_rank), L lower-triangular
    given by its six entries (l00, l10, l11, l20, l21, l22): CV's has rank 2 (no acceleration
    noise), CA's 3, so a CV car draws 2 normals per axis and a CA car 3."""
    l00, l10, l11, l20, l21, l22 = factor
    z0, rng = normal(rng)
    z1, rng = normal(rng)
    acceleration = 0.0
    if rank == 3:
        z2, rng = normal(rng)
        acceleration = l20 * z0 + l21 * z1 + l22 * z2
    return l00 * z0, l10 * z0 + l11 * z1, acceleration, rng


@njit(cache=True, inline="always")
def lower_entries(noise: np.ndarray, m: int) -> tuple[float, float, float, float, float, float]:
    return noise[m, 0, 0], noise[m, 1, 0], noise[m, 1, 1], noise[m, 2, 0], noise[m, 2, 1], noise[m, 2, 2]


@njit(cache=True, inline="always")
def step_cars(model: Model, cars: np.ndarray, models: np.ndarray, rng: RngState) -> RngState:
    """Switch each car's model by p, then move it by the model: x' = F x + w, w ~ N(0, T Q T^T).

    F and Q act on each axis alone (intersect.belief.transition_matrices: Q = kron(I2, Q_axis)),
    and T = R(h) diag(1, 0) R(h)^T, so T Q T^T = kron(u u^T, Q_axis) with u the car's heading: the
    paper's car state moves along its known heading, so its noise is along-track only, u (x) L z
    (L from axis_noise_factors), the same Gaussian as six normals through a full 6x6 factor, drawn
    from 2 (CV) or 3 (CA). (Isotropic noise spread imagined CA cars ~5 m sideways in 2 s, onto an
    ego standing at the stop line: docs/planner.md.)
    """
    car_table, dt = model.car_table, model.dt
    factor_cv, factor_ca = lower_entries(model.axis_noise, CV), lower_entries(model.axis_noise, CA)
    for i in range(cars.shape[0]):
        m = models[i]
        u, rng = uniform(rng)
        if u >= (model.stay_cv if m == CV else model.stay_ca):
            m = 1 - m
            models[i] = m
        factor, rank = (factor_cv, 2) if m == CV else (factor_ca, 3)
        c, s = car_table[i, CAR_COS], car_table[i, CAR_SIN]
        p, v, a, rng = axis_noise_draw(factor, rank, rng)
        dx, dvx, dax, dy, dvy, day = c * p, c * v, c * a, s * p, s * v, s * a
        if m == CV:  # the CV rows of F: position += dt velocity, acceleration zero
            cars[i, X] += dt * cars[i, VX] + dx
            cars[i, VX] += dvx
            cars[i, AX] = dax
            cars[i, Y] += dt * cars[i, VY] + dy
            cars[i, VY] += dvy
            cars[i, AY] = day
        else:  # CA: constant acceleration over the step
            cars[i, X] += dt * (cars[i, VX] + 0.5 * dt * cars[i, AX]) + dx
            cars[i, VX] += dt * cars[i, AX] + dvx
            cars[i, AX] += dax
            cars[i, Y] += dt * (cars[i, VY] + 0.5 * dt * cars[i, AY]) + dy
            cars[i, VY] += dt * cars[i, AY] + dvy
            cars[i, AY] += day
    return rng


@njit(cache=True, inline="always")
def ego_collides(model: Model, ego: EgoPose, cars: np.ndarray) -> bool:
    """Does the ego's rectangle (at `ego`) overlap any car's?"""
    table = model.car_table
    hit = False
    for i in range(cars.shape[0]):
        dx, dy = cars[i, X] - ego.x, cars[i, Y] - ego.y
        reach = model.ego_reach + table[i, CAR_REACH]
        if dx * dx + dy * dy > reach * reach:  # bounding circles apart: cannot overlap
            continue
        if boxes_overlap((ego.x, ego.y, ego.cos, ego.sin, model.ego_length, model.ego_width),
                         (cars[i, X], cars[i, Y], table[i, CAR_COS], table[i, CAR_SIN],
                          table[i, CAR_LENGTH], table[i, CAR_WIDTH])):
            hit = True
            break
    return hit


@njit(cache=True, inline="always")
def sample_initial_state(root: RootBelief, cars: np.ndarray, models: np.ndarray, rng: RngState) -> RngState:
    """A particle from the belief: per track a Gaussian sample N(mean, L L^T) and a model drawn
    from (mu_cv, mu_ca)."""
    mean, cov_factor, mu = root.track_mean, root.track_cov_factor, root.track_mu
    for i in range(mean.shape[0]):
        u, rng = uniform(rng)
        models[i] = CV if u < mu[i, CV] else CA
        for r in range(STATE_SIZE):
            cars[i, r] = mean[i, r]
        for c in range(STATE_SIZE):
            w, rng = normal(rng)
            for r in range(STATE_SIZE):
                cars[i, r] += cov_factor[i, r, c] * w
    return rng


@njit(cache=True, inline="always")
def observe(model: Model, cars: np.ndarray, out: np.ndarray, rng: RngState) -> RngState:
    """Gaussian measurement of each car's position and speed into out (n, 3): [x, y, speed]."""
    sigma_p, sigma_v = model.sigma_p, model.sigma_v
    for i in range(cars.shape[0]):
        zx, rng = normal(rng)
        zy, rng = normal(rng)
        zv, rng = normal(rng)
        out[i, 0] = cars[i, X] + sigma_p * zx
        out[i, 1] = cars[i, Y] + sigma_p * zy
        out[i, 2] = math.hypot(cars[i, VX], cars[i, VY]) + sigma_v * zv
    return rng


@njit(cache=True, inline="always")
def min_time_to_line(model: Model, ego_x: float, ego_y: float, ux: float, uy: float, cars: np.ndarray) -> float:
    """Smallest time for a car to reach the line through (ego_x, ego_y) along the direction (ux, uy).

    For each car kinematics.time_to_line of its signed distance to the line, with the clearance
    half the car's length plus half the ego's width: 0 within it, inf while not closing.
    """
    ego_width, car_table = model.ego_width, model.car_table
    best = math.inf
    for i in range(cars.shape[0]):
        d = ux * (cars[i, Y] - ego_y) - uy * (cars[i, X] - ego_x)
        lateral_speed = ux * cars[i, VY] - uy * cars[i, VX]
        best = min(best, time_to_line(d, lateral_speed, 0.5 * car_table[i, CAR_LENGTH] + 0.5 * ego_width))
        if best == 0.0:
            break
    return best


@njit(cache=True, inline="always")
def ttc_rollout_action(model: Model, cars: np.ndarray, pose: EgoPose, v: float) -> int:
    """The rollout policy: index of the action to take in this sampled state (the ego at `pose`).

    * committed (front past the middle of the junction, (s_entry + s_exit) / 2): accelerate, as
      the TTC policy's crossing phase never turns back; before that point the ego can still stop
      short of (or inside the near side of) the junction, so it does not commit;
    * else if the smallest time-to-line exceeds the threshold: accelerate;
    * else if stopped: hold;
    * else brake: the moderate brake if it stops the ego before s_entry, the strong one otherwise.
    """
    s, s_entry = pose.s, model.s_entry
    if s > 0.5 * (s_entry + model.s_exit):
        action = model.rollout_accelerate
    elif min_time_to_line(model, pose.front_x, pose.front_y, pose.front_cos, pose.front_sin,
                          cars) > model.ttc_threshold:
        action = model.rollout_accelerate
    elif v <= 1e-9:
        action = model.rollout_hold
    elif v * v / (2.0 * max(s_entry - s, 0.1)) <= -model.actions[model.rollout_brake, ACCEL]:
        action = model.rollout_brake
    else:
        action = model.rollout_strong_brake
    return action
