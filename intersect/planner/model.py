"""The planner's generative model of the intersection POMDP (Sections II-B and III), compiled by numba.

Everything here runs inside `@njit(cache=True)` code on plain arrays; the Python helpers at the
bottom turn a `Belief`, an `EgoPath` and an `EpisodeConfig` into those arrays (`ModelArrays`).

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
from dataclasses import dataclass

import numpy as np
from numba import njit

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath
from intersect.state import Belief

CV, CA = 0, 1
STATE_SIZE = 6
X, VX, AX, Y, VY, AY = range(6)

# Which of the configured actions the TTC rollout uses, as indices into the actions array.
ROLLOUT_ACCELERATE, ROLLOUT_HOLD, ROLLOUT_BRAKE, ROLLOUT_STRONG_BRAKE = range(4)

# TTC rollout rule constants (see ttc_rollout_action).
CLOSING_EPS = 0.1  # m/s: a slower closing speed counts as not approaching (as the TTC policy)
YIELD_LOOKAHEAD = 10.0  # m beyond its stopping distance at which a driver starts to yield to the ego
YIELD_CREEP = 1e-3  # m/s^2: a yielding driver that need not brake yet holds its speed, without noise


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def path_point(path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray, path_heading: np.ndarray,
               s: float) -> tuple[float, float, float]:
    """(x, y, heading) at arc length s; beyond either end the path continues straight."""
    last = path_s.shape[0] - 1
    if s <= path_s[0]:
        d = s - path_s[0]
        h = path_heading[0]
        return path_x[0] + d * math.cos(h), path_y[0] + d * math.sin(h), h
    if s >= path_s[last]:
        d = s - path_s[last]
        h = path_heading[last]
        return path_x[last] + d * math.cos(h), path_y[last] + d * math.sin(h), h
    i = np.searchsorted(path_s, s, side="right") - 1
    t = (s - path_s[i]) / (path_s[i + 1] - path_s[i])
    return (path_x[i] + t * (path_x[i + 1] - path_x[i]),
            path_y[i] + t * (path_y[i + 1] - path_y[i]),
            path_heading[i] + t * (path_heading[i + 1] - path_heading[i]))


@njit(cache=True, inline="always")
def ego_box(path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray, path_heading: np.ndarray,
            s: float, length: float) -> tuple[float, float, float]:
    """(centre x, centre y, heading) of the ego's rectangle when its front bumper is at s.

    As SUMO (and intersect.world) do: the heading is the chord from the back bumper's path point
    to the front's, and the centre lies half a length behind the front along that heading.
    """
    fx, fy, fh = path_point(path_s, path_x, path_y, path_heading, s)
    bx, by, _ = path_point(path_s, path_x, path_y, path_heading, s - length)
    dx, dy = fx - bx, fy - by
    heading = math.atan2(dy, dx) if dx * dx + dy * dy > 1e-12 else fh
    return fx - 0.5 * length * math.cos(heading), fy - 0.5 * length * math.sin(heading), heading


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
def yield_decel(car: np.ndarray, heading: float, length: float, width: float, ego_x: float, ego_y: float,
                ego_heading: float, ego_length: float, ego_width: float, min_gap: float,
                max_decel: float) -> float:
    """Deceleration (>= 0) a driver applies for the ego standing in its lane ahead, or 0.

    The interaction the paper's independent CV/CA cars lack (scalar P_YIELD enables it): a car whose
    forward corridor holds the ego's rectangle brakes to stop `min_gap` short of it, as SUMO's
    drivers do for a car on the junction, but never harder than `max_decel`, so a car too close to
    stop still collides.
    """
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = ego_x - car[X], ego_y - car[Y]
    along = c * dx + s * dy
    lateral = -s * dx + c * dy
    rel = ego_heading - heading
    half_along = 0.5 * ego_length * abs(math.cos(rel)) + 0.5 * ego_width * abs(math.sin(rel))
    half_across = 0.5 * ego_length * abs(math.sin(rel)) + 0.5 * ego_width * abs(math.cos(rel))
    if along <= 0.0 or abs(lateral) > half_across + 0.5 * width:
        return 0.0
    gap = along - half_along - 0.5 * length - min_gap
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
def step_cars(cars: np.ndarray, models: np.ndarray, transition: np.ndarray, noise_factor: np.ndarray,
              switching: np.ndarray, scratch: np.ndarray) -> None:
    """Switch each car's model by p, then x' = F_m x + L_im w in place.

    noise_factor: (n, 2, 6, 6), per car and model (see car_noise_factors). scratch: (2, 6).
    """
    for i in range(cars.shape[0]):
        m = models[i]
        if np.random.random() >= switching[m, m]:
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
def ego_collides(ego_x: float, ego_y: float, ego_heading: float, ego_length: float, ego_width: float,
                 cars: np.ndarray, car_heading: np.ndarray, car_length: np.ndarray, car_width: np.ndarray,
                 corners: np.ndarray) -> bool:
    """Does the ego's rectangle overlap any car's? corners: (2, 4, 2) work space."""
    ego_reach = 0.5 * math.hypot(ego_length, ego_width)
    filled = False
    for i in range(cars.shape[0]):
        dx, dy = cars[i, X] - ego_x, cars[i, Y] - ego_y
        reach = ego_reach + 0.5 * math.hypot(car_length[i], car_width[i])
        if dx * dx + dy * dy > reach * reach:  # bounding circles apart: cannot overlap
            continue
        if not filled:
            rectangle_corners(ego_x, ego_y, ego_heading, ego_length, ego_width, corners[0])
            filled = True
        rectangle_corners(cars[i, X], cars[i, Y], car_heading[i], car_length[i], car_width[i], corners[1])
        if quads_overlap(corners[0], corners[1]):
            return True
    return False


@njit(cache=True, inline="always")
def sample_initial_state(mean: np.ndarray, cov_factor: np.ndarray, mu: np.ndarray,
                         cars: np.ndarray, models: np.ndarray) -> None:
    """Per track a Gaussian sample N(mean, L L^T) and a model drawn from (mu_cv, mu_ca)."""
    for i in range(mean.shape[0]):
        models[i] = CV if np.random.random() < mu[i, CV] else CA
        for r in range(STATE_SIZE):
            cars[i, r] = mean[i, r]
        for c in range(STATE_SIZE):
            w = np.random.standard_normal()
            for r in range(STATE_SIZE):
                cars[i, r] += cov_factor[i, r, c] * w


@njit(cache=True, inline="always")
def observe(cars: np.ndarray, sigma_p: float, sigma_v: float, out: np.ndarray) -> None:
    """Gaussian measurement of each car's position and speed into out (n, 3): [x, y, speed]."""
    for i in range(cars.shape[0]):
        out[i, 0] = cars[i, X] + sigma_p * np.random.standard_normal()
        out[i, 1] = cars[i, Y] + sigma_p * np.random.standard_normal()
        out[i, 2] = math.hypot(cars[i, VX], cars[i, VY]) + sigma_v * np.random.standard_normal()


@njit(cache=True, inline="always")
def min_time_to_line(ego_x: float, ego_y: float, ego_heading: float, ego_width: float, cars: np.ndarray,
                     car_length: np.ndarray) -> float:
    """Smallest time for a car to reach the line through the ego's front along its heading.

    For each car: its signed distance d to the line, less a clearance margin (half the car's length
    plus half the ego's width), over its closing speed. A car already within the margin has TTC 0;
    a car not approaching (closing speed below CLOSING_EPS) has TTC inf.
    """
    ux, uy = math.cos(ego_heading), math.sin(ego_heading)
    best = math.inf
    for i in range(cars.shape[0]):
        d = ux * (cars[i, Y] - ego_y) - uy * (cars[i, X] - ego_x)
        lateral_speed = ux * cars[i, VY] - uy * cars[i, VX]
        gap = abs(d) - 0.5 * car_length[i] - 0.5 * ego_width
        if gap <= 0.0:
            return 0.0
        closing = -lateral_speed if d > 0.0 else lateral_speed
        if closing > CLOSING_EPS:
            best = min(best, gap / closing)
    return best


@njit(cache=True, inline="always")
def ttc_rollout_action(s: float, v: float, path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray,
                       path_heading: np.ndarray, s_entry: float, s_exit: float, ego_width: float,
                       cars: np.ndarray,
                       car_length: np.ndarray, threshold: float, actions: np.ndarray,
                       rollout_actions: np.ndarray) -> int:
    """The rollout policy: index of the action to take in this sampled state.

    * committed (front past the middle of the junction, (s_entry + s_exit) / 2): accelerate, as
      the TTC policy's crossing phase never turns back; before that point the ego can still stop
      short of (or inside the near side of) the junction, so it does not commit;
    * else if the smallest time-to-line exceeds the threshold: accelerate;
    * else if stopped: hold;
    * else brake: the moderate brake if it stops the ego before s_entry, the strong one otherwise.
    """
    if s > 0.5 * (s_entry + s_exit):
        return rollout_actions[ROLLOUT_ACCELERATE]
    fx, fy, fh = path_point(path_s, path_x, path_y, path_heading, s)
    if min_time_to_line(fx, fy, fh, ego_width, cars, car_length) > threshold:
        return rollout_actions[ROLLOUT_ACCELERATE]
    if v <= 1e-9:
        return rollout_actions[ROLLOUT_HOLD]
    needed = v * v / (2.0 * max(s_entry - s, 0.1))
    if needed <= -actions[rollout_actions[ROLLOUT_BRAKE]]:
        return rollout_actions[ROLLOUT_BRAKE]
    return rollout_actions[ROLLOUT_STRONG_BRAKE]


# ----------------------------------------------------------------------------------------------
# The model's parameters as arrays (built in Python, read in compiled code)
# ----------------------------------------------------------------------------------------------

# Indices into the `scalars` array handed to compiled code.
(P_DT, P_V_MAX, P_EGO_LENGTH, P_EGO_WIDTH, P_S_ENTRY, P_S_GOAL, P_COLLISION, P_CROSSING,
 P_DISCOUNT, P_TTC_THRESHOLD, P_SIGMA_P, P_SIGMA_V, P_S_EXIT, P_YIELD, P_YIELD_GAP,
 P_YIELD_DECEL, P_NO_REVERSING) = range(17)
N_SCALARS = 17


@dataclass(frozen=True)
class ModelArrays:
    """The generative model as arrays, ready for the compiled kernels."""

    path_s: np.ndarray
    path_x: np.ndarray
    path_y: np.ndarray
    path_heading: np.ndarray  # unwrapped
    scalars: np.ndarray  # (N_SCALARS,), see the P_* indices
    actions: np.ndarray  # (n_actions,) m/s^2
    action_cost: np.ndarray  # (n_actions,)
    rollout_actions: np.ndarray  # (4,) int64: accelerate, hold, brake, strong brake indices
    transition: np.ndarray  # (2, 6, 6) F_cv, F_ca
    noise_factor: np.ndarray  # (n, 2, 6, 6) per car and model: L L^T = the car's process noise
    switching: np.ndarray  # (2, 2) p[i, j] = Pr(j next | i now)
    ego_s: float
    ego_v: float
    track_mean: np.ndarray  # (n, 6)
    track_cov_factor: np.ndarray  # (n, 6, 6)
    track_mu: np.ndarray  # (n, 2)
    car_heading: np.ndarray  # (n,)
    car_length: np.ndarray  # (n,)
    car_width: np.ndarray  # (n,)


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


def model_arrays(belief: Belief, path: EgoPath, config: EpisodeConfig) -> ModelArrays:
    """The planner's model of this decision: the belief's tracks, the ego's path, the config."""
    world, reward, planner = config.world, config.reward, config.planner
    scalars = np.zeros(N_SCALARS)
    scalars[P_DT] = planner.period
    scalars[P_V_MAX] = world.ego_max_speed
    scalars[P_EGO_LENGTH] = belief.ego.length
    scalars[P_EGO_WIDTH] = belief.ego.width
    scalars[P_S_ENTRY] = path.s_entry
    scalars[P_S_GOAL] = path.s_goal if planner.crossing_at == "goal" else path.s_exit
    scalars[P_S_EXIT] = path.s_exit
    scalars[P_COLLISION] = reward.collision
    scalars[P_CROSSING] = reward.crossing
    scalars[P_DISCOUNT] = planner.discount
    scalars[P_TTC_THRESHOLD] = config.ttc.threshold
    scalars[P_SIGMA_P] = config.sensor.sigma_p
    scalars[P_SIGMA_V] = config.sensor.sigma_v
    scalars[P_YIELD] = 1.0 if planner.yielding else 0.0
    scalars[P_YIELD_GAP] = planner.yield_min_gap
    scalars[P_YIELD_DECEL] = planner.yield_max_decel
    scalars[P_NO_REVERSING] = 1.0 if config.belief.no_reversing else 0.0
    transition, noise, switching = dynamics_arrays(config)
    tracks = belief.tracks
    n = len(tracks)
    car_heading = np.array([t.heading for t in tracks], dtype=np.float64).reshape(n)

    def stacked(values: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
        if not values:
            return np.zeros((0, *shape))
        return np.ascontiguousarray(np.stack(values), dtype=np.float64)

    return ModelArrays(
        path_s=np.ascontiguousarray(path.s, dtype=np.float64),
        path_x=np.ascontiguousarray(path.x, dtype=np.float64),
        path_y=np.ascontiguousarray(path.y, dtype=np.float64),
        path_heading=np.ascontiguousarray(np.unwrap(path.heading), dtype=np.float64),
        scalars=scalars,
        actions=np.asarray(config.actions, dtype=np.float64),
        action_cost=action_costs(config),
        rollout_actions=rollout_action_indices(config.actions),
        transition=transition,
        noise_factor=car_noise_factors(noise, car_heading, planner.lateral_noise),
        switching=switching,
        ego_s=float(belief.ego.s),
        ego_v=float(belief.ego.speed),
        track_mean=stacked([np.asarray(t.mean, float).reshape(6) for t in tracks], (6,)),
        track_cov_factor=stacked([psd_factor(np.asarray(t.cov, float)) for t in tracks], (6, 6)),
        track_mu=stacked([np.asarray(t.mu, float).reshape(2) for t in tracks], (2,)),
        car_heading=car_heading,
        car_length=np.array([t.length for t in tracks], dtype=np.float64).reshape(n),
        car_width=np.array([t.width for t in tracks], dtype=np.float64).reshape(n),
    )


# ----------------------------------------------------------------------------------------------
# One step of the POMDP, and the rollout
# ----------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def step_world(ego_s: float, ego_v: float, action: int, cars: np.ndarray, models: np.ndarray,
               path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray, path_heading: np.ndarray,
               scalars: np.ndarray, actions: np.ndarray, action_cost: np.ndarray,
               transition: np.ndarray, noise_factor: np.ndarray, switching: np.ndarray,
               car_heading: np.ndarray, car_length: np.ndarray, car_width: np.ndarray,
               scratch: np.ndarray, corners: np.ndarray) -> tuple[float, float, float, bool]:
    """Advance the sampled world one step under `action` (cars in place).

    Returns (ego_s', ego_v', reward, terminal). Collision is tested before crossing: a step that
    both collides and reaches the goal is a collision.
    """
    length, width = scalars[P_EGO_LENGTH], scalars[P_EGO_WIDTH]
    # scratch rows 2.. hold each car's state before the step (columns 0-5) and its braking (6).
    if scalars[P_YIELD] > 0.0 or scalars[P_NO_REVERSING] > 0.0:
        for i in range(cars.shape[0]):
            scratch[2 + i, :STATE_SIZE] = cars[i]
            scratch[2 + i, STATE_SIZE] = 0.0
    if scalars[P_YIELD] > 0.0:
        # Drivers react to where the ego is at the start of the step (a reaction time of one step).
        px, py, ph = ego_box(path_s, path_x, path_y, path_heading, ego_s, length)
        for i in range(cars.shape[0]):
            scratch[2 + i, STATE_SIZE] = yield_decel(
                cars[i], car_heading[i], car_length[i], car_width[i], px, py, ph, length, width,
                scalars[P_YIELD_GAP], scalars[P_YIELD_DECEL])
    s, v = step_ego(ego_s, ego_v, actions[action], scalars[P_DT], scalars[P_V_MAX])
    step_cars(cars, models, transition, noise_factor, switching, scratch)
    if scalars[P_NO_REVERSING] > 0.0:
        for i in range(cars.shape[0]):
            stop_at_rest(cars[i], scratch[2 + i], car_heading[i], scalars[P_DT])
    if scalars[P_YIELD] > 0.0:
        for i in range(cars.shape[0]):
            if scratch[2 + i, STATE_SIZE] > 0.0:
                cars[i] = scratch[2 + i, :STATE_SIZE]
                brake_along_heading(cars[i], car_heading[i], scratch[2 + i, STATE_SIZE], scalars[P_DT])
    reward = action_cost[action]
    ex, ey, eh = ego_box(path_s, path_x, path_y, path_heading, s, length)
    if ego_collides(ex, ey, eh, length, width, cars, car_heading, car_length, car_width, corners):
        return s, v, reward + scalars[P_COLLISION], True
    if s >= scalars[P_S_GOAL]:
        return s, v, reward + scalars[P_CROSSING], True
    return s, v, reward, False


@njit(cache=True)
def rollout(ego_s: float, ego_v: float, cars: np.ndarray, models: np.ndarray, steps: int,
            path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray, path_heading: np.ndarray,
            scalars: np.ndarray, actions: np.ndarray, action_cost: np.ndarray,
            rollout_actions: np.ndarray, transition: np.ndarray, noise_factor: np.ndarray,
            switching: np.ndarray, car_heading: np.ndarray, car_length: np.ndarray,
            car_width: np.ndarray, scratch: np.ndarray, corners: np.ndarray) -> float:
    """Discounted return of `steps` steps of the TTC rule from this state (cars changed in place).

    The first step's reward is undiscounted; the caller discounts the whole rollout once.
    """
    total = 0.0
    weight = 1.0
    discount = scalars[P_DISCOUNT]
    for _ in range(steps):
        a = ttc_rollout_action(ego_s, ego_v, path_s, path_x, path_y, path_heading, scalars[P_S_ENTRY],
                               scalars[P_S_EXIT], scalars[P_EGO_WIDTH], cars, car_length,
                               scalars[P_TTC_THRESHOLD], actions, rollout_actions)
        ego_s, ego_v, reward, terminal = step_world(
            ego_s, ego_v, a, cars, models, path_s, path_x, path_y, path_heading, scalars, actions,
            action_cost, transition, noise_factor, switching, car_heading, car_length, car_width,
            scratch, corners)
        total += weight * reward
        if terminal:
            break
        weight *= discount
    return total


@njit(cache=True)
def bare_rollouts(count: int, steps: int, seed: int, ego_s: float, ego_v: float,
                  track_mean: np.ndarray, track_cov_factor: np.ndarray, track_mu: np.ndarray,
                  path_s: np.ndarray, path_x: np.ndarray, path_y: np.ndarray, path_heading: np.ndarray,
                  scalars: np.ndarray, actions: np.ndarray, action_cost: np.ndarray,
                  rollout_actions: np.ndarray, transition: np.ndarray, noise_factor: np.ndarray,
                  switching: np.ndarray, car_heading: np.ndarray, car_length: np.ndarray,
                  car_width: np.ndarray) -> float:
    """`count` rollouts of `steps` steps from fresh belief samples, no tree: the speed yardstick.

    Returns the mean return (so the work cannot be optimised away).
    """
    np.random.seed(seed)
    n = track_mean.shape[0]
    cars = np.empty((n, STATE_SIZE))
    models = np.empty(n, dtype=np.int64)
    scratch = work_space(track_mean.shape[0])
    corners = np.empty((2, 4, 2))
    total = 0.0
    for _ in range(count):
        sample_initial_state(track_mean, track_cov_factor, track_mu, cars, models)
        total += rollout(ego_s, ego_v, cars, models, steps, path_s, path_x, path_y, path_heading,
                         scalars, actions, action_cost, rollout_actions, transition, noise_factor,
                         switching, car_heading, car_length, car_width, scratch, corners)
    return total / max(count, 1)


def run_bare_rollouts(model: ModelArrays, count: int, steps: int, seed: int) -> float:
    """Python entry to `bare_rollouts` for a `ModelArrays`."""
    m = model
    return bare_rollouts(count, steps, seed, m.ego_s, m.ego_v, m.track_mean, m.track_cov_factor,
                         m.track_mu, m.path_s, m.path_x, m.path_y, m.path_heading, m.scalars,
                         m.actions, m.action_cost, m.rollout_actions, m.transition, m.noise_factor,
                         m.switching, m.car_heading, m.car_length, m.car_width)
