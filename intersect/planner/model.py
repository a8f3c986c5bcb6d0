"""The planner's generative model of the intersection POMDP (Sections II-B and III), compiled by numba.

The kernels read two namedtuples numba compiles as structs (and caches, as it does not a jitclass):
`Model`, the POMDP's parameters (`model_of` builds it from a `Belief`, an `EgoPath` and an
`EpisodeConfig`), and `RootBelief`, the belief the particles are sampled from (`root_belief_of`).
They hold few arrays on purpose, as traffic.Scene does: numba reference-counts every array of a
struct at every call it is handed to, several times per simulated step, so the path is one table,
the actions another, and each car's shape one row of a third.

State of one sampled world (a "particle"):
* ego: arc length `s` of the front bumper along its path and speed `v` (its x, y and heading come
  from the path; the acceleration is the action);
* per car: the 6-vector [x, vx, ax, y, vy, ay] of its centre and its behaviour model (0 = CV,
  1 = CA). A car's heading, length and width are the track's and do not change.

One step of dt seconds under action `a`:
* ego, Eq. (1) along the path, speed kept in [0, v_max] (the step is split exactly where the
  speed reaches a bound, so the ego never rolls backwards);
* each car first switches model by the matrix p (row = current model), then moves by the new
  model's linear Gaussian dynamics x' = F x + L w, w ~ N(0, I), L L^T = Q;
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
from intersect.measures import CLOSING_EPS
from intersect.state import Belief

CV, CA = 0, 1
STATE_SIZE = 6
X, VX, AX, Y, VY, AY = range(6)

# TTC rollout rule constants (see ttc_rollout_action).
YIELD_LOOKAHEAD = 10.0  # m beyond its stopping distance at which a driver starts to yield to the ego
YIELD_CREEP = 1e-3  # m/s^2: a yielding driver that need not brake yet holds its speed, without noise

PATH_S, PATH_X, PATH_Y, PATH_HEADING = range(4)  # columns of Model.path
ACCEL, COST = 0, 1  # columns of Model.actions
CAR_HEADING, CAR_LENGTH, CAR_WIDTH = range(3)  # columns of Model.car_table


class Model(NamedTuple):
    """One decision's POMDP as the compiled kernels read it."""

    path: np.ndarray  # (points, 4): the ego's path by arc length (heading unwrapped)
    actions: np.ndarray  # (n_actions, 2): acceleration m/s^2, cost
    transition: np.ndarray  # (2, 6, 6) F_cv, F_ca
    noise_factor: np.ndarray  # (n, 2, 6, 6) per car and model: L L^T = the car's process noise
    car_table: np.ndarray  # (n, 3): each car's heading, length, width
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
    s_entry: float
    s_exit: float
    s_goal: float  # where the crossing reward is paid
    collision: float
    crossing: float
    discount: float
    ttc_threshold: float
    sigma_p: float
    sigma_v: float
    yielding: bool  # imagined drivers brake for the ego in their lane (yield_decel)
    yield_gap: float
    yield_decel: float
    no_reversing: bool  # imagined cars stop at rest instead of reversing (stop_at_rest)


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
    """Where the ego is when its front bumper is at arc length s: the front's path point (what the
    TTC rule measures from) and the rectangle's centre and heading (what collides)."""

    s: float
    front_x: float
    front_y: float
    front_heading: float
    x: float
    y: float
    heading: float


@njit(cache=True, inline="always")
def ego_pose(path: np.ndarray, s: float, length: float) -> EgoPose:
    """The ego's pose with its front bumper at s.

    As SUMO (and intersect.world) do: the heading is the chord from the back bumper's path point
    to the front's, and the centre lies half a length behind the front along that heading.
    """
    fx, fy, fh = path_point(path, s)
    bx, by, _ = path_point(path, s - length)
    dx, dy = fx - bx, fy - by
    heading = math.atan2(dy, dx) if dx * dx + dy * dy > 1e-12 else fh
    return EgoPose(s, fx, fy, fh, fx - 0.5 * length * math.cos(heading), fy - 0.5 * length * math.sin(heading),
                   heading)


@njit(cache=True, inline="always")
def ego_box(path: np.ndarray, s: float, length: float) -> tuple[float, float, float]:
    """(centre x, centre y, heading) of the ego's rectangle when its front bumper is at s."""
    pose = ego_pose(path, s, length)
    return pose.x, pose.y, pose.heading


@njit(cache=True, inline="always")
def car_shape(model: Model, i: int) -> tuple[float, float, float]:
    """(heading, length, width) of car i."""
    return model.car_table[i, CAR_HEADING], model.car_table[i, CAR_LENGTH], model.car_table[i, CAR_WIDTH]


@njit(cache=True, inline="always")
def rectangle_corners(x: float, y: float, heading: float, length: float, width: float,
                      out: np.ndarray) -> None:
    """The four corners of a centred rectangle into out (4, 2), in geometry.rectangle_corners' order."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    signs_l = (1.0, 1.0, -1.0, -1.0)
    signs_w = (1.0, -1.0, -1.0, 1.0)
    for k in range(4):
        u, w = signs_l[k] * hl, signs_w[k] * hw
        out[k, 0] = x + u * c - w * s
        out[k, 1] = y + u * s + w * c


@njit(cache=True)
def _separated_along_edges(poly: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    for k in range(4):
        j = (k + 1) % 4
        nx = -(poly[j, 1] - poly[k, 1])
        ny = poly[j, 0] - poly[k, 0]
        a_min = a_max = a[0, 0] * nx + a[0, 1] * ny
        b_min = b_max = b[0, 0] * nx + b[0, 1] * ny
        for m in range(1, 4):
            pa = a[m, 0] * nx + a[m, 1] * ny
            pb = b[m, 0] * nx + b[m, 1] * ny
            a_min = min(a_min, pa)
            a_max = max(a_max, pa)
            b_min = min(b_min, pb)
            b_max = max(b_max, pb)
        if a_max < b_min or b_max < a_min:
            return True
    return False


@njit(cache=True)
def quads_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals (4, 2): geometry.rectangles_overlap compiled."""
    return not (_separated_along_edges(a, a, b) or _separated_along_edges(b, a, b))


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


@njit(cache=True)
def seed(value: int) -> None:
    """Seed the compiled code's generator (numba's own, not numpy's), e.g. before calling
    `step_world` directly."""
    np.random.seed(value)


@njit(cache=True)
def work_space(n_cars: int) -> np.ndarray:
    """The scratch array step_world needs: 2 rows for step_cars, one per car for yielding."""
    return np.empty((2 + n_cars, STATE_SIZE + 1))


@njit(cache=True, inline="always")
def yield_decel(model: Model, car: np.ndarray, i: int, ego_x: float, ego_y: float, ego_heading: float) -> float:
    """Deceleration (>= 0) the driver of car i (state `car`) applies for the ego's rectangle at
    (ego_x, ego_y, ego_heading) standing in its lane ahead, or 0.

    The interaction the paper's independent CV/CA cars lack (`model.yielding` enables it): a car
    whose forward corridor holds the ego's rectangle brakes to stop `yield_gap` short of it, as
    SUMO's drivers do for a car on the junction, but never harder than `yield_decel`, so a car too
    close to stop still collides.
    """
    heading, length, width = car_shape(model, i)
    ego_length, ego_width, max_decel = model.ego_length, model.ego_width, model.yield_decel
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = ego_x - car[X], ego_y - car[Y]
    along = c * dx + s * dy
    lateral = -s * dx + c * dy
    rel = ego_heading - heading
    half_along = 0.5 * ego_length * abs(math.cos(rel)) + 0.5 * ego_width * abs(math.sin(rel))
    half_across = 0.5 * ego_length * abs(math.sin(rel)) + 0.5 * ego_width * abs(math.cos(rel))
    if along <= 0.0 or abs(lateral) > half_across + 0.5 * width:
        return 0.0
    gap = along - half_along - 0.5 * length - model.yield_gap
    v = max(c * car[VX] + s * car[VY], 0.0)
    if gap > YIELD_LOOKAHEAD + v * v / (2.0 * max_decel):
        return 0.0
    if gap <= 0.05:
        return max_decel  # at (or inside) the minimum gap: stop, or stay stopped
    return min(max(v * v / (2.0 * gap), YIELD_CREEP), max_decel)


@njit(cache=True, inline="always")
def brake_along_heading(car: np.ndarray, heading: float, decel: float, dt: float) -> None:
    """Deterministic braking at `decel` along the heading for dt (stops, never reverses)."""
    c, s = math.cos(heading), math.sin(heading)
    v = max(c * car[VX] + s * car[VY], 0.0)
    t_stop = v / decel
    if t_stop < dt:
        advance, v_next = 0.5 * v * t_stop, 0.0
    else:
        advance, v_next = v * dt - 0.5 * decel * dt * dt, v - decel * dt
    car[X] += advance * c
    car[Y] += advance * s
    car[VX], car[VY] = v_next * c, v_next * s
    car[AX], car[AY] = -decel * c, -decel * s


@njit(cache=True, inline="always")
def stop_at_rest(car: np.ndarray, before: np.ndarray, heading: float, dt: float) -> None:
    """A car whose speed along its heading went negative in this step stopped within it instead:
    placed where it came to rest (its along-heading speed falling linearly over the step), with no
    speed or acceleration. The linear CV/CA step would have it drive backwards, which drivers on
    a road do not do (beyond the paper: `belief.no_reversing`)."""
    c, s = math.cos(heading), math.sin(heading)
    v1 = c * car[VX] + s * car[VY]
    if v1 >= 0.0:
        return
    v0 = max(c * before[VX] + s * before[VY], 0.0)
    lateral = -s * (car[X] - before[X]) + c * (car[Y] - before[Y])
    advance = 0.5 * v0 * v0 * dt / (v0 - v1)  # v0 * t_stop / 2 with t_stop = dt v0 / (v0 - v1)
    car[X] = before[X] + advance * c - lateral * s
    car[Y] = before[Y] + advance * s + lateral * c
    car[VX] = car[VY] = car[AX] = car[AY] = 0.0


@njit(cache=True, inline="always")
def step_cars(model: Model, cars: np.ndarray, models: np.ndarray, scratch: np.ndarray) -> None:
    """Switch each car's model by p, then x' = F_m x + L_im w in place.

    model.noise_factor: (n, 2, 6, 6), per car and model (see car_noise_factors). scratch: (2, 6).
    """
    transition, noise_factor = model.transition, model.noise_factor
    for i in range(cars.shape[0]):
        m = models[i]
        if np.random.random() >= (model.stay_cv if m == CV else model.stay_ca):
            m = 1 - m
            models[i] = m
        for r in range(STATE_SIZE):
            scratch[0, r] = np.random.standard_normal()
        for r in range(STATE_SIZE):
            acc = 0.0
            for c in range(STATE_SIZE):
                acc += transition[m, r, c] * cars[i, c] + noise_factor[i, m, r, c] * scratch[0, c]
            scratch[1, r] = acc
        for r in range(STATE_SIZE):
            cars[i, r] = scratch[1, r]


@njit(cache=True, inline="always")
def ego_collides(model: Model, ego_x: float, ego_y: float, ego_heading: float, cars: np.ndarray,
                 corners: np.ndarray) -> bool:
    """Does the ego's rectangle overlap any car's? corners: (2, 4, 2) work space."""
    ego_length, ego_width = model.ego_length, model.ego_width
    ego_reach = 0.5 * math.hypot(ego_length, ego_width)
    filled = hit = False
    for i in range(cars.shape[0]):
        heading, length, width = car_shape(model, i)
        dx, dy = cars[i, X] - ego_x, cars[i, Y] - ego_y
        reach = ego_reach + 0.5 * math.hypot(length, width)
        if dx * dx + dy * dy > reach * reach:  # bounding circles apart: cannot overlap
            continue
        if not filled:
            rectangle_corners(ego_x, ego_y, ego_heading, ego_length, ego_width, corners[0])
            filled = True
        rectangle_corners(cars[i, X], cars[i, Y], heading, length, width, corners[1])
        if quads_overlap(corners[0], corners[1]):
            hit = True
            break
    return hit


@njit(cache=True, inline="always")
def sample_initial_state(root: RootBelief, cars: np.ndarray, models: np.ndarray) -> None:
    """A particle from the belief: per track a Gaussian sample N(mean, L L^T) and a model drawn
    from (mu_cv, mu_ca)."""
    mean, cov_factor, mu = root.track_mean, root.track_cov_factor, root.track_mu
    for i in range(mean.shape[0]):
        models[i] = CV if np.random.random() < mu[i, CV] else CA
        for r in range(STATE_SIZE):
            cars[i, r] = mean[i, r]
        for c in range(STATE_SIZE):
            w = np.random.standard_normal()
            for r in range(STATE_SIZE):
                cars[i, r] += cov_factor[i, r, c] * w


@njit(cache=True, inline="always")
def observe(model: Model, cars: np.ndarray, out: np.ndarray) -> None:
    """Gaussian measurement of each car's position and speed into out (n, 3): [x, y, speed]."""
    sigma_p, sigma_v = model.sigma_p, model.sigma_v
    for i in range(cars.shape[0]):
        out[i, 0] = cars[i, X] + sigma_p * np.random.standard_normal()
        out[i, 1] = cars[i, Y] + sigma_p * np.random.standard_normal()
        out[i, 2] = math.hypot(cars[i, VX], cars[i, VY]) + sigma_v * np.random.standard_normal()


@njit(cache=True, inline="always")
def min_time_to_line(model: Model, ego_x: float, ego_y: float, ego_heading: float, cars: np.ndarray) -> float:
    """Smallest time for a car to reach the line through the ego's front along its heading.

    For each car: its signed distance d to the line, less a clearance margin (half the car's length
    plus half the ego's width), over its closing speed. A car already within the margin has TTC 0;
    a car not approaching (closing speed below CLOSING_EPS) has TTC inf.
    """
    ego_width, car_table = model.ego_width, model.car_table
    ux, uy = math.cos(ego_heading), math.sin(ego_heading)
    best = math.inf
    for i in range(cars.shape[0]):
        d = ux * (cars[i, Y] - ego_y) - uy * (cars[i, X] - ego_x)
        lateral_speed = ux * cars[i, VY] - uy * cars[i, VX]
        gap = abs(d) - 0.5 * car_table[i, CAR_LENGTH] - 0.5 * ego_width
        if gap <= 0.0:
            best = 0.0
            break
        closing = -lateral_speed if d > 0.0 else lateral_speed
        if closing > CLOSING_EPS:
            best = min(best, gap / closing)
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
    elif min_time_to_line(model, pose.front_x, pose.front_y, pose.front_heading, cars) > model.ttc_threshold:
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


def dynamics_arrays(config: EpisodeConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F (2,6,6), L (2,6,6), p (2,2)) from the belief's own CV/CA models at the planner's step."""
    from intersect.belief import switching_matrix, transition_matrices

    dt = config.planner.period
    f_cv, q_cv, f_ca, q_ca = transition_matrices(dt, config.belief)
    transition = np.ascontiguousarray(np.stack([f_cv, f_ca]), dtype=np.float64)
    noise = np.ascontiguousarray(np.stack([psd_factor(q_cv), psd_factor(q_ca)]), dtype=np.float64)
    switching = np.ascontiguousarray(switching_matrix(dt, config.belief), dtype=np.float64)
    return transition, noise, switching


def car_noise_factors(noise: np.ndarray, headings: np.ndarray, lateral_noise: float) -> np.ndarray:
    """Per car and model noise factors (n, 2, 6, 6): the belief's L, across-heading part scaled.

    T = R(h) diag(1, lateral_noise) R(h)^T acts on each (position, velocity, acceleration) pair of
    axes; the car's process noise is T Q T^T, factor kron(T, I3) L. With lateral_noise = 1 this is
    the belief's own noise, unchanged, for every heading.
    """
    out = np.empty((headings.shape[0], *noise.shape))
    for i, h in enumerate(headings):
        c, s = math.cos(h), math.sin(h)
        rotation = np.array([[c, -s], [s, c]])
        t2 = rotation @ np.diag([1.0, lateral_noise]) @ rotation.T
        t6 = np.kron(t2, np.eye(3))
        for m in range(noise.shape[0]):
            out[i, m] = t6 @ noise[m]
    return np.ascontiguousarray(out)


def model_of(belief: Belief, path: EgoPath, config: EpisodeConfig) -> Model:
    """The planner's model of this decision: the belief's cars, the ego's path, the config."""
    world, reward, planner = config.world, config.reward, config.planner
    transition, noise, switching = dynamics_arrays(config)
    tracks = belief.tracks
    car_table = np.array([[t.heading, t.length, t.width] for t in tracks], dtype=np.float64).reshape(len(tracks), 3)
    accelerate, hold, brake, strong_brake = (int(i) for i in rollout_action_indices(config.actions))
    return Model(
        path=np.ascontiguousarray(np.column_stack([path.s, path.x, path.y, np.unwrap(path.heading)]), dtype=np.float64),
        actions=np.ascontiguousarray(np.column_stack([np.asarray(config.actions, float), action_costs(config)])),
        transition=transition,
        noise_factor=car_noise_factors(noise, car_table[:, CAR_HEADING], planner.lateral_noise),
        car_table=car_table,
        stay_cv=float(switching[CV, CV]),
        stay_ca=float(switching[CA, CA]),
        rollout_accelerate=accelerate, rollout_hold=hold, rollout_brake=brake, rollout_strong_brake=strong_brake,
        dt=float(planner.period),
        v_max=float(world.ego_max_speed),
        ego_length=float(belief.ego.length),
        ego_width=float(belief.ego.width),
        s_entry=float(path.s_entry),
        s_exit=float(path.s_exit),
        s_goal=float(path.s_goal if planner.crossing_at == "goal" else path.s_exit),
        collision=float(reward.collision),
        crossing=float(reward.crossing),
        discount=float(planner.discount),
        ttc_threshold=float(config.ttc.threshold),
        sigma_p=float(config.sensor.sigma_p),
        sigma_v=float(config.sensor.sigma_v),
        yielding=bool(planner.yielding),
        yield_gap=float(planner.yield_min_gap),
        yield_decel=float(planner.yield_max_decel),
        no_reversing=bool(config.belief.no_reversing),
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
             action: int, scratch: np.ndarray, corners: np.ndarray) -> tuple[EgoPose, float, float, bool]:
    """Advance the sampled world up to `steps` steps (cars and their models in place), the ego from
    `pose` (`ego_pose` at its s) at speed ego_v: the first step under `action`, or under the TTC
    rule (ttc_rollout_action) like every later step when action is TTC_RULE.

    Each step: drivers that yield decide (from where the ego is at the step's start: a reaction
    time of one step), the ego moves by Eq. (1), the cars by step_cars, then the rewards: the
    action's cost, plus the collision penalty if the ego's rectangle overlaps a car's (tested
    before crossing: a step that does both is a collision), else the crossing reward once its front
    reaches s_goal; either ends the episode.

    scratch: work_space(cars), corners: (2, 4, 2) work space. Returns (the ego's pose after the
    last step, its speed, the discounted return with the first step's reward undiscounted,
    terminal). The whole step is written out in this one loop, not handed to a helper per step:
    numba counted references to every array of the model at each such call, which cost more than
    the step's arithmetic (docs/planner.md, "Speed").
    """
    path, actions, car_table = model.path, model.actions, model.car_table
    dt, length, discount = model.dt, model.ego_length, model.discount
    total, weight, terminal = 0.0, 1.0, False
    for step in range(steps):
        a = action if step == 0 and action != TTC_RULE else ttc_rollout_action(model, cars, pose, ego_v)
        # scratch rows 2.. hold each car's state before the step (columns 0-5) and its braking (6).
        if model.yielding or model.no_reversing:
            for i in range(cars.shape[0]):  # element by element: a slice assignment would allocate
                for r in range(STATE_SIZE):
                    scratch[2 + i, r] = cars[i, r]
                scratch[2 + i, STATE_SIZE] = 0.0
        if model.yielding:
            for i in range(cars.shape[0]):
                scratch[2 + i, STATE_SIZE] = yield_decel(model, cars[i], i, pose.x, pose.y, pose.heading)
        s, ego_v = step_ego(pose.s, ego_v, actions[a, ACCEL], dt, model.v_max)
        step_cars(model, cars, models, scratch)
        if model.no_reversing:
            for i in range(cars.shape[0]):
                stop_at_rest(cars[i], scratch[2 + i], car_table[i, CAR_HEADING], dt)
        if model.yielding:
            for i in range(cars.shape[0]):
                if scratch[2 + i, STATE_SIZE] > 0.0:
                    for r in range(STATE_SIZE):
                        cars[i, r] = scratch[2 + i, r]
                    brake_along_heading(cars[i], car_table[i, CAR_HEADING], scratch[2 + i, STATE_SIZE], dt)
        reward = actions[a, COST]
        if s != pose.s:
            pose = ego_pose(path, s, length)
        if ego_collides(model, pose.x, pose.y, pose.heading, cars, corners):
            reward += model.collision
            terminal = True
        elif s >= model.s_goal:
            reward += model.crossing
            terminal = True
        total += weight * reward
        if terminal:
            break
        weight *= discount
    return pose, ego_v, total, terminal


@njit(cache=True)
def step_world(model: Model, cars: np.ndarray, models: np.ndarray, pose: EgoPose, ego_v: float, action: int,
               scratch: np.ndarray, corners: np.ndarray) -> tuple[EgoPose, float, float, bool]:
    """One step of the world under `action`: simulate's (pose, speed, reward, terminal)."""
    return simulate(model, cars, models, pose, ego_v, 1, action, scratch, corners)


@njit(cache=True)
def rollout(model: Model, cars: np.ndarray, models: np.ndarray, pose: EgoPose, ego_v: float, steps: int,
            scratch: np.ndarray, corners: np.ndarray) -> float:
    """Discounted return of `steps` steps of the TTC rule from this state (cars changed in place).

    The first step's reward is undiscounted; the caller discounts the whole rollout once.
    """
    return simulate(model, cars, models, pose, ego_v, steps, TTC_RULE, scratch, corners)[2]


@njit(cache=True)
def bare_rollouts(model: Model, root: RootBelief, count: int, steps: int, seed: int) -> float:
    """`count` rollouts of `steps` steps from fresh belief samples, no tree: the speed yardstick.

    Returns the mean return (so the work cannot be optimised away).
    """
    np.random.seed(seed)
    n = root.track_mean.shape[0]
    cars = np.empty((n, STATE_SIZE))
    models = np.empty(n, dtype=np.int64)
    scratch = work_space(n)
    corners = np.empty((2, 4, 2))
    start = ego_pose(model.path, root.ego_s, model.ego_length)
    total = 0.0
    for _ in range(count):
        sample_initial_state(root, cars, models)
        total += rollout(model, cars, models, start, root.ego_v, steps, scratch, corners)
    return total / max(count, 1)
