"""The planner's generative model of the intersection POMDP (Sections II-B and III), compiled by numba.

The kernels read two namedtuples numba compiles as structs (and caches, as it does not a jitclass):
`Model`, the POMDP's parameters (`model_of` builds it from a `Belief`, an `EgoPath` and an
`EpisodeConfig`), and `RootBelief`, the belief the particles are sampled from (`root_belief_of`).
They hold few arrays on purpose, as traffic.Scene does: numba reference-counts the arrays a
function is handed wherever it cannot prove the count unneeded, so the path is one table, the
actions another, each car's constants one row of a third.

What must be fast is written for speed (docs/planner.md, "Speed"): the whole simulated step is
one loop in `simulate`, not helpers handed arrays per step (numba counted references at each such
call, which cost more than the step); the random numbers are the planner's own (intersect.planner.
rng, a value-typed xoshiro256++ state with ziggurat normals: numba's np.random cost ~28 ns a
normal); each car's noise is drawn at its rank (2 normals per CV car and step, 3 per CA car)
rather than six through a full factor; the ego's pose is computed once per
position and reused while it stands still.

State of one sampled world (a "particle"):
* ego: arc length `s` of the front bumper along its path and speed `v` (its x, y and heading come
  from the path; the acceleration is the action);
* per car: the 6-vector [x, vx, ax, y, vy, ay] of its centre and its behaviour model (0 = CV,
  1 = CA). A car's heading, length and width are the track's and do not change.

One step of dt seconds under action `a`:
* ego, Eq. (1) along the path, speed kept in [0, v_max] (the step is split exactly where the
  speed reaches a bound, so the ego never rolls backwards);
* each car first switches model by the matrix p (row = current model), then moves by the new
  model's linear Gaussian dynamics x' = F x + w, w ~ N(0, T Q T^T) (Q the belief's noise, T its
  projection on the car's heading; see step_cars);
* reward: the action's cost, plus the collision penalty (terminal) if the ego's rectangle overlaps
  any car's, else the crossing reward (terminal) once the ego's front reaches s_goal.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.kinematics import boxes_overlap, path_pose, time_to_line
from intersect.planner.rng import RngState, normal, seeded, uniform
from intersect.state import Belief

CV, CA = 0, 1
STATE_SIZE = 6
X, VX, AX, Y, VY, AY = range(6)

PATH_S, PATH_X, PATH_Y, PATH_HEADING = range(4)  # columns of Model.path
ACCEL, COST = 0, 1  # columns of Model.actions
# columns of Model.car_table: the track's heading, length and width, the heading's cos and sin, and
# half the rectangle's diagonal (the radius of the circle it lies in)
CAR_HEADING, CAR_LENGTH, CAR_WIDTH, CAR_COS, CAR_SIN, CAR_REACH = range(6)


class Model(NamedTuple):
    """One decision's POMDP as the compiled kernels read it."""

    path: np.ndarray  # (points, 4): the ego's path by arc length (heading unwrapped)
    actions: np.ndarray  # (n_actions, 2): acceleration m/s^2, cost
    axis_noise: np.ndarray  # (2, 3, 3) CV, CA: lower-triangular L with L L^T = one axis's process noise
    car_table: np.ndarray  # (n, 6): each car's heading, length, width, cos, sin, reach (CAR_*)
    stay_cv: float  # p[CV, CV], the chance a CV car stays CV over one step
    stay_ca: float  # p[CA, CA]
    rollout_accelerate: int  # the actions the TTC rollout uses (indices into actions)
    rollout_hold: int
    rollout_brake: int
    rollout_strong_brake: int
    dt: float
    v_max: float
    ego_length: float
    ego_width: float
    ego_reach: float  # half the ego's diagonal
    s_entry: float
    s_exit: float
    s_goal: float  # where the crossing reward is paid
    collision: float
    crossing: float
    discount: float
    ttc_threshold: float
    sigma_p: float
    sigma_v: float


class RootBelief(NamedTuple):
    """The belief at the root, as the compiled kernels sample particles from it."""

    track_mean: np.ndarray  # (n, 6)
    track_cov_factor: np.ndarray  # (n, 6, 6)
    track_mu: np.ndarray  # (n, 2)
    ego_s: float  # the ego, known exactly
    ego_v: float


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def path_point(path: np.ndarray, s: float) -> tuple[float, float, float]:
    """(x, y, heading) at arc length s on Model.path; beyond either end the path continues straight.

    One return, as the other compiled helpers have where they can: numba has to keep counting
    references to the arrays of a helper inlined with several exits (docs/planner.md, "Speed").
    """
    last = path.shape[0] - 1
    if s <= path[0, PATH_S] or s >= path[last, PATH_S]:
        end = 0 if s <= path[0, PATH_S] else last
        d = s - path[end, PATH_S]
        h = path[end, PATH_HEADING]
        x, y = path[end, PATH_X] + d * math.cos(h), path[end, PATH_Y] + d * math.sin(h)
    else:
        i, above = 0, last  # path[i] <= s < path[above]: bisect to the last point at or before s
        while above - i > 1:
            middle = (i + above) // 2
            if path[middle, PATH_S] <= s:
                i = middle
            else:
                above = middle
        t = (s - path[i, PATH_S]) / (path[i + 1, PATH_S] - path[i, PATH_S])
        x = path[i, PATH_X] + t * (path[i + 1, PATH_X] - path[i, PATH_X])
        y = path[i, PATH_Y] + t * (path[i + 1, PATH_Y] - path[i, PATH_Y])
        h = path[i, PATH_HEADING] + t * (path[i + 1, PATH_HEADING] - path[i, PATH_HEADING])
    return x, y, h


class EgoPose(NamedTuple):
    """Where the ego is when its front bumper is at arc length s: the front's path point and the
    path's direction there (what the TTC rule measures from), and the rectangle's centre and
    heading's cos and sin (what collides)."""

    s: float
    front_x: float
    front_y: float
    front_cos: float
    front_sin: float
    x: float
    y: float
    cos: float
    sin: float


@njit(cache=True, inline="always")
def ego_pose(path: np.ndarray, s: float, length: float) -> EgoPose:
    """The ego's pose with its front bumper at s.

    As SUMO (and intersect.world) do: kinematics.path_pose of its front and back bumpers' path points.
    """
    fx, fy, fh = path_point(path, s)
    bx, by, _ = path_point(path, s - length)
    x, y, c, sn = path_pose(fx, fy, bx, by, length)
    return EgoPose(s, fx, fy, math.cos(fh), math.sin(fh), x, y, c, sn)


@njit(cache=True, inline="always")
def ego_box(path: np.ndarray, s: float, length: float) -> tuple[float, float, float]:
    """(centre x, centre y, heading) of the ego's rectangle when its front bumper is at s."""
    pose = ego_pose(path, s, length)
    return pose.x, pose.y, math.atan2(pose.sin, pose.cos)


# ----------------------------------------------------------------------------------------------
# Dynamics
# ----------------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------------
# The model of one decision (built in Python, read in compiled code)
# ----------------------------------------------------------------------------------------------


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
        v_max=float(world.ego_max_speed),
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


# ----------------------------------------------------------------------------------------------
# One step of the POMDP, and the rollout
# ----------------------------------------------------------------------------------------------


TTC_RULE = -1  # simulate's `action` when every step follows the rollout policy


@njit(cache=True)
def simulate(model: Model, cars: np.ndarray, models: np.ndarray, pose: EgoPose, ego_v: float, steps: int,
             action: int, rng: RngState) -> tuple[EgoPose, float, float, bool, RngState]:
    """Advance the sampled world up to `steps` steps (cars and their models in place), the ego from
    `pose` (`ego_pose` at its s) at speed ego_v: the first step under `action`, or under the TTC
    rule (ttc_rollout_action) like every later step when action is TTC_RULE.

    Each step: the ego moves by Eq. (1), the cars by step_cars, then the rewards: the
    action's cost, plus the collision penalty if the ego's rectangle overlaps a car's (tested
    before crossing: a step that does both is a collision), else the crossing reward once its front
    reaches s_goal; either ends the episode.

    rng: the generator's state (intersect.planner.rng). Returns (the
    ego's pose after the last step, its speed, the discounted return with the first step's reward
    undiscounted, terminal, the generator's state). The whole step is written out in this one loop,
    not handed to a helper per step: numba counted references to every array of the model at each
    such call, which cost more than the step's arithmetic (docs/planner.md, "Speed").
    """
    path, actions = model.path, model.actions
    dt, length, discount = model.dt, model.ego_length, model.discount
    total, weight, terminal = 0.0, 1.0, False
    for step in range(steps):
        a = action if step == 0 and action != TTC_RULE else ttc_rollout_action(model, cars, pose, ego_v)
        s, ego_v = step_ego(pose.s, ego_v, actions[a, ACCEL], dt, model.v_max)
        rng = step_cars(model, cars, models, rng)
        reward = actions[a, COST]
        if s != pose.s:
            pose = ego_pose(path, s, length)
        if ego_collides(model, pose, cars):
            reward += model.collision
            terminal = True
        elif s >= model.s_goal:
            reward += model.crossing
            terminal = True
        total += weight * reward
        if terminal:
            break
        weight *= discount
    return pose, ego_v, total, terminal, rng


@njit(cache=True)
def step_world(model: Model, cars: np.ndarray, models: np.ndarray, pose: EgoPose, ego_v: float, action: int,
               rng: RngState) -> tuple[EgoPose, float, float, bool, RngState]:
    """One step of the world under `action`: simulate's (pose, speed, reward, terminal, rng)."""
    return simulate(model, cars, models, pose, ego_v, 1, action, rng)


@njit(cache=True)
def rollout(model: Model, cars: np.ndarray, models: np.ndarray, pose: EgoPose, ego_v: float, steps: int,
            rng: RngState) -> tuple[float, RngState]:
    """Discounted return of `steps` steps of the TTC rule from this state (cars changed in place),
    and the generator's state after them.

    The first step's reward is undiscounted; the caller discounts the whole rollout once.
    """
    _, _, total, _, rng = simulate(model, cars, models, pose, ego_v, steps, TTC_RULE, rng)
    return total, rng


@njit(cache=True)
def bare_rollouts(model: Model, root: RootBelief, count: int, steps: int, seed: int) -> float:
    """`count` rollouts of `steps` steps from fresh belief samples, no tree: the speed yardstick.

    Returns the mean return (so the work cannot be optimised away).
    """
    rng = seeded(seed)
    n = root.track_mean.shape[0]
    cars = np.empty((n, STATE_SIZE))
    models = np.empty(n, dtype=np.int64)
    start = ego_pose(model.path, root.ego_s, model.ego_length)
    total = 0.0
    for _ in range(count):
        rng = sample_initial_state(root, cars, models, rng)
        value, rng = rollout(model, cars, models, start, root.ego_v, steps, rng)
        total += value
    return total / max(count, 1)
