"""The `pomcpow` planner's generative model: reactive IDM drivers on their lanes (beyond the paper).

The paper's imagined cars move by the IMM's CV/CA models and never react to the ego; SUMO's
drivers follow their leader by IDM and brake for the ego once it is on the junction. Here each car
is a point on its lane (along-lane position u of its centre, speed v >= 0, acceleration a) with a
desired speed v0 drawn per particle; every planner step each driver picks its IDM acceleration
(Treiber et al. 2000) for the nearest obstacle ahead in its lane:

* the car ahead of it in the same lane (cars in one lane never overtake, so the leader is fixed
  per decision), at that car's speed;
* the ego's body where it lies in the car's lane corridor, at the ego's speed along the lane;
* once the ego's front is past the junction's entry, the nearest point where
  the ego's REMAINING path enters the lane, standing, `conflict_offset` metres nearer: SUMO's
  drivers yield to a foe already on the junction;

plus white noise of `accel_noise` m/s^2, clamped to [-max_decel, accel]. The ego moves along its
path by Eq. (1). Collisions are tested `substeps` times per step on the oriented rectangles (the
world's 0.05 s at the defaults), so nothing passes through the ego between planner steps.

Everything the kernels read is one `Scene`, a namedtuple numba compiles as a struct. It holds few
arrays on purpose: numba reference-counts every array of a struct at every call it is handed to,
and with the twenty arrays of a first version that counting was most of a step's cost. So the
ego's poses along its path are one table on a uniform arc-length grid (`ego_table`), where it lies
in each car's lane is one table on the same grid (`lanes`), and each car's constants one row of
`cars`. A particle is the ego's (s, v) and a (cars, CAR_SIZE) array of [u, v, a, v0, ...].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.config import DriverModelConfig, EpisodeConfig
from intersect.geometry import EgoPath
from intersect.kinematics import boxes_overlap, closing_speed, idm_accel, path_poses, time_to_line
from intersect.measures import BRAKING_THRESHOLD, CLOSING_EPS
from intersect.planner.model import action_costs, rollout_action_indices, step_ego
from intersect.state import Belief

# a car's columns in a particle: SHIFT, how much further on than the model's conflict this driver
# yields to the ego (inf: it does not); KIND, the driver's kind (YIELDING, BLIND, DISTRACTED:
# config.KINDS), drawn per particle from its track's kind posterior
U, V, A, V0, SHIFT, KIND = range(6)
CAR_SIZE = 6
YIELDING, BLIND, DISTRACTED = 0.0, 1.0, 2.0
# columns of Scene.cars (P_BLIND, P_DISTRACTED: the track's kind posterior, 0 where the planner assumes
# every driver yields; HIDDEN: for a hidden-car slot of an occluded junction its lane's index, else -1)
COS, SIN, LATERAL, LENGTH, WIDTH, RADIUS, LEADER, CLEAR, ENTER, P_BLIND, P_DISTRACTED, HIDDEN = range(12)
# columns of Scene.ego_table, per grid point (the ego's front at that arc length)
BODY_X, BODY_Y, BODY_COS, BODY_SIN, FRONT_X, FRONT_Y, FRONT_COS, FRONT_SIN = range(8)
BODY, REMAINING = 0, 1  # Scene.lanes[0]: where the body enters each lane; [1]: over the rest of the path
SAME_LANE_COS = 0.9  # cos of the largest heading difference of two cars in one lane
FOLLOW_COS = 0.7  # the ego's body counts as a moving leader when aligned with the lane this well
NO_OBSTACLE = 1e9  # m: a gap standing for "nothing ahead"
STANDING = 0.5  # m/s: a car slower than this stands (DriverModelConfig.standing_desired)
GRID = 0.1  # m between the tables' arc lengths
TELLING_SPEED = 2.0  # m/s: a car slower than this tells the kinds apart no more (kind_accelerations)
ABSENT = -1e5  # along-lane u of a hidden-car slot this particle leaves empty (far upstream, inert)


class Scene(NamedTuple):
    """One decision's model, as the compiled kernels read it."""

    ego_table: np.ndarray  # (points, 8): the ego's body and front pose with its front at s0 + k GRID
    lanes: np.ndarray  # (2, cars, points): along-lane u where the body enters the lane (inf: it does not)
    cars: np.ndarray  # (cars, 11): cos, sin, lateral of the lane line, length, width, radius, leader,
    # the ego's front arc lengths at which its body leaves the lane for good (CLEAR) and first
    # enters it (ENTER), and Pr(blind), Pr(distracted) of the driver
    actions: np.ndarray  # (n_actions, 2): acceleration, cost
    s0: float  # arc length of the tables' first point
    rollout_accelerate: int
    rollout_hold: int
    rollout_brake: int
    rollout_strong_brake: int
    idm_accel: float
    idm_decel: float
    idm_tau: float
    idm_min_gap: float
    idm_delta: float
    max_decel: float
    accel_noise: float
    dt: float
    substeps: int
    v_max: float
    ego_length: float
    ego_width: float
    ego_radius: float
    s_entry: float
    s_exit: float
    s_cross: float  # where the crossing reward is paid
    conflict_offset: float
    yield_margin: float  # s: a driver yields unless it reaches the conflict this long after the ego has left it
    yield_follow: bool  # SUMO's junction leader rule (DriverModelConfig.yield_rule "follow") instead
    clear_offset: float  # m: the ego counts as clear of a lane this much before its body leaves it
    merge_offset: float  # m: a merging ego counts as a leader this much further back
    yield_prob: float  # each driver yields to the ego on the junction with this probability ("follow")
    yield_spread: float  # m: sd of each driver's SHIFT ("follow")
    yield_decel_limit: float  # m/s^2: a driver that cannot stop where it yields braking this hard goes on (0: none)
    desired_cap: float  # m/s (0: none)
    distracted_ignore: float  # a distracted driver is blind at each revision with this probability
    cruise_equilibrium: bool  # a cruising follower's desired speed from IDM's equilibrium
    standing_drawn: bool  # ... but a standing one's drawn (DriverModelConfig.standing_desired "drawn")
    collision: float
    crossing: float
    discount: float
    politeness: float
    braking_cost: float
    waiting_cost: float
    ttc_threshold: float
    obs_sigma_p: float
    obs_sigma_v: float
    # An occluded junction (intersect.planner.hidden): rows hidden_first.. of `cars` are slots for cars
    # nobody has seen, which each particle fills from the birth model over the lanes' occluded
    # stretches (lane index, u from, u to); a slot's car is observed only once a line from the ego's
    # front reaches it past the occluders (edges ax, ay, bx, by). Without: no rows, no slots.
    occluders: np.ndarray = np.zeros((0, 4))
    stretches: np.ndarray = np.zeros((0, 3))
    hidden_first: int = 1 << 30
    birth_rate: float = 0.0  # hidden cars per metre of occluded lane
    birth_speed: float = 0.0  # m/s, their desired speeds' mean and spread
    birth_speed_dev: float = 0.0


# ----------------------------------------------------------------------------------------------
# The scene of one decision (setup)
# ----------------------------------------------------------------------------------------------


def ego_poses(path: EgoPath, s: np.ndarray, length: float) -> np.ndarray:
    """(len(s), 8) table: the ego's body centre and heading (kinematics.path_pose, as EgoPath.body)
    and its front point and heading, with its front at each arc length s."""
    heading = np.unwrap(path.heading)
    fx, fy = np.interp(s, path.s, path.x), np.interp(s, path.s, path.y)
    bx, by = np.interp(s - length, path.s, path.x), np.interp(s - length, path.s, path.y)
    x, y, c, sn = path_poses(fx, fy, bx, by, length)
    front = np.interp(s, path.s, heading)
    return np.ascontiguousarray(np.column_stack([x, y, c, sn, fx, fy, np.cos(front), np.sin(front)]))


@njit(cache=True)
def lane_occupancy(ego_table: np.ndarray, cars: np.ndarray, ego_length: float, ego_width: float,
                   half_lane: float) -> np.ndarray:
    """(2, cars, points): the smallest along-lane coordinate of the ego's rectangle within each
    car's lane corridor (|lateral| < half_lane), inf where it does not reach into it; and its
    minimum over the rest of the path."""
    n, k = cars.shape[0], ego_table.shape[0]
    out = np.full((2, n, k), np.inf)
    corners = np.empty((4, 2))
    signs_l = (1.0, 1.0, -1.0, -1.0)
    signs_w = (1.0, -1.0, -1.0, 1.0)
    for j in range(k):
        x, y, c, s = ego_table[j, BODY_X], ego_table[j, BODY_Y], ego_table[j, BODY_COS], ego_table[j, BODY_SIN]
        for i in range(n):
            lc, ls = cars[i, COS], cars[i, SIN]
            for m in range(4):
                px = x + signs_l[m] * 0.5 * ego_length * c - signs_w[m] * 0.5 * ego_width * s
                py = y + signs_l[m] * 0.5 * ego_length * s + signs_w[m] * 0.5 * ego_width * c
                corners[m, 0] = px * lc + py * ls
                corners[m, 1] = -px * ls + py * lc - cars[i, LATERAL]
            best = math.inf
            for m in range(4):
                u0, w0 = corners[m, 0], corners[m, 1]
                u1, w1 = corners[(m + 1) % 4, 0], corners[(m + 1) % 4, 1]
                if abs(w0) < half_lane:
                    best = min(best, u0)
                for edge in (-half_lane, half_lane):  # where the side crosses the lane's borders
                    if (w0 - edge) * (w1 - edge) < 0.0:
                        best = min(best, u0 + (edge - w0) / (w1 - w0) * (u1 - u0))
            out[BODY, i, j] = best
    for i in range(n):
        running = math.inf
        for j in range(k - 1, -1, -1):
            running = min(running, out[BODY, i, j])
            out[REMAINING, i, j] = running
    return out


def leaders(headings: np.ndarray, laterals: np.ndarray, along: np.ndarray, half_lane: float) -> np.ndarray:
    """Per car the index of the nearest car ahead of it in its lane, or -1."""
    out = np.full(len(headings), -1, dtype=np.int64)
    for i in range(len(headings)):
        best = math.inf
        for j in range(len(headings)):
            same_lane = (math.cos(headings[i] - headings[j]) >= SAME_LANE_COS
                         and abs(laterals[j] - laterals[i]) <= half_lane)
            if j != i and same_lane and along[i] < along[j] < best:
                best, out[i] = along[j], j
    return out


def clear_points(body: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Per car the ego's front arc length past which its body never again lies in the car's lane
    (the path's end if it stays there, as after a merge; -inf if it never enters)."""
    out = np.full(body.shape[0], -np.inf)
    for i, row in enumerate(body):
        inside = np.flatnonzero(np.isfinite(row))
        if inside.size:
            out[i] = np.inf if inside[-1] == len(s) - 1 else s[inside[-1]]
    return out


def entry_points(body: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Per car the ego's front arc length at which its body first lies in the car's lane (inf if never)."""
    out = np.full(body.shape[0], np.inf)
    for i, row in enumerate(body):
        inside = np.flatnonzero(np.isfinite(row))
        if inside.size:
            out[i] = s[inside[0]]
    return out


def driver_fields(drivers: DriverModelConfig, s_entry: float) -> dict[str, float | bool | int]:
    """The Scene's fields set by the driver model (scene_of, and the fit's replacements)."""
    return {
        "idm_accel": drivers.accel, "idm_decel": drivers.decel, "idm_tau": drivers.tau,
        "idm_min_gap": drivers.min_gap, "idm_delta": drivers.delta, "max_decel": drivers.max_decel,
        "accel_noise": drivers.accel_noise,
        "conflict_offset": float(drivers.conflict_offset), "yield_margin": float(drivers.yield_margin),
        "yield_follow": drivers.yield_rule == "follow", "clear_offset": float(drivers.clear_offset),
        "merge_offset": float(drivers.merge_offset), "yield_prob": float(drivers.yield_prob),
        "yield_spread": float(drivers.yield_spread), "yield_decel_limit": float(drivers.yield_decel_limit),
        "desired_cap": float(drivers.desired_cap),
        "cruise_equilibrium": drivers.cruise_desired == "equilibrium",
        "standing_drawn": drivers.standing_desired == "drawn"}


def car_table(belief: Belief, half_lane: float) -> np.ndarray:
    """(cars, 7) constants of each track's car: heading cos/sin, lane line, size, bounding radius, leader."""
    headings = np.array([t.heading for t in belief.tracks], dtype=np.float64)
    means = np.array([np.asarray(t.mean, float) for t in belief.tracks]).reshape(-1, 6)
    c, s = np.cos(headings), np.sin(headings)
    laterals = -means[:, 0] * s + means[:, 3] * c
    lengths = np.array([t.length for t in belief.tracks], dtype=np.float64)
    widths = np.array([t.width for t in belief.tracks], dtype=np.float64)
    lead = leaders(headings, laterals, means[:, 0] * c + means[:, 3] * s, half_lane)
    return np.ascontiguousarray(np.column_stack(
        [c, s, laterals, lengths, widths, 0.5 * np.hypot(lengths, widths), lead.astype(np.float64)]))


def scene_of(belief: Belief, path: EgoPath, config: EpisodeConfig) -> Scene:
    """The model of this decision: the ego's path, the belief's cars on their lanes, the config."""
    p, world = config.pomcpow, config.world
    ego = belief.ego
    s = np.arange(float(path.s[0]), float(path.s[-1]) + GRID, GRID)
    table = ego_poses(path, s, ego.length)
    cars = car_table(belief, world.lane_width / 2)
    rollout = rollout_action_indices(config.actions)
    lanes = lane_occupancy(table, cars, ego.length, ego.width, world.lane_width / 2)
    return Scene(
        ego_table=table,
        lanes=lanes,
        cars=np.ascontiguousarray(np.column_stack([cars, clear_points(lanes[BODY], s), entry_points(lanes[BODY], s),
                                                   kind_columns(belief, p.kind_belief),
                                                   np.full(len(belief.tracks), -1.0)])),
        actions=np.ascontiguousarray(np.column_stack([np.asarray(config.actions, float), action_costs(config)])),
        s0=float(s[0]),
        rollout_accelerate=int(rollout[0]), rollout_hold=int(rollout[1]), rollout_brake=int(rollout[2]),
        rollout_strong_brake=int(rollout[3]),
        **driver_fields(p.drivers, float(path.s_entry)),
        distracted_ignore=float(world.kinds.distracted_ignore),
        dt=float(config.planner.period), substeps=int(p.substeps), v_max=float(world.ego_max_speed),
        ego_length=float(ego.length), ego_width=float(ego.width),
        ego_radius=0.5 * math.hypot(ego.length, ego.width),
        s_entry=float(path.s_entry), s_exit=float(path.s_exit),
        s_cross=float(path.s_goal if config.planner.crossing_at == "goal" else path.s_exit),
        collision=float(config.reward.collision), crossing=float(config.reward.crossing),
        discount=float(config.planner.discount), politeness=float(p.politeness),
        braking_cost=float(p.braking_cost),
        waiting_cost=float(p.waiting_cost), ttc_threshold=float(p.rollout_threshold),
        obs_sigma_p=float(p.obs_sigma_p),
        obs_sigma_v=float(p.obs_sigma_v))


def kind_columns(belief: Belief, kind_belief: bool) -> np.ndarray:
    """(cars, 2): each driver's Pr(blind), Pr(distracted) from its track's kind posterior; zeros
    (every driver yields) without one, or with the kind belief switched off."""
    out = np.zeros((len(belief.tracks), 2))
    if kind_belief:
        for i, t in enumerate(belief.tracks):
            if t.kinds is not None:
                out[i] = t.kinds[1], t.kinds[2]
    return out


def belief_lane_states(belief: Belief) -> tuple[np.ndarray, np.ndarray]:
    """Per track the Gaussian over [u, v, a] along its heading: (means (n, 3), factors (n, 3, 3)).

    Only the along-lane part of the IMM's estimate is used: a car keeps its lane, so the filter's
    sideways acceleration uncertainty (2 m/s^2 for a new track) imagines no phantom swerves."""
    n = len(belief.tracks)
    means, factors = np.zeros((n, 3)), np.zeros((n, 3, 3))
    for i, t in enumerate(belief.tracks):
        c, s = math.cos(t.heading), math.sin(t.heading)
        project = np.zeros((3, 6))
        project[0, 0], project[0, 3] = c, s
        project[1, 1], project[1, 4] = c, s
        project[2, 2], project[2, 5] = c, s
        means[i] = project @ np.asarray(t.mean, float)
        cov = project @ np.asarray(t.cov, float) @ project.T
        values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
        factors[i] = vectors * np.sqrt(np.clip(values, 0.0, None))
    return means, factors


# ----------------------------------------------------------------------------------------------
# Drivers and the step (compiled)
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def grid_point(scene: Scene, s: float) -> tuple[int, float]:
    """(k, t): arc length s lies t of the way from table point k to k + 1 (clamped to the table)."""
    last = scene.ego_table.shape[0] - 1
    x = (s - scene.s0) / GRID
    if x <= 0.0:
        return 0, 0.0
    k = int(x)
    if k >= last:
        return last - 1, 1.0
    return k, x - k


@njit(cache=True)
def ego_pose(scene: Scene, s: float, first: int) -> tuple[float, float, float, float]:
    """(x, y, cos, sin) interpolated from the table's columns first..first+3 (BODY_X: the body,
    FRONT_X: the front point) at arc length s."""
    k, t = grid_point(scene, s)
    e = scene.ego_table
    x = e[k, first] + t * (e[k + 1, first] - e[k, first])
    y = e[k, first + 1] + t * (e[k + 1, first + 1] - e[k, first + 1])
    c = e[k, first + 2] + t * (e[k + 1, first + 2] - e[k, first + 2])
    sn = e[k, first + 3] + t * (e[k + 1, first + 3] - e[k, first + 3])
    norm = math.sqrt(c * c + sn * sn)
    return x, y, c / norm, sn / norm


@njit(cache=True)
def time_to_cover(distance: float, v: float, accel: float, v_max: float) -> float:
    """Seconds to cover `distance` from speed v accelerating at `accel` up to v_max."""
    if distance <= 0.0:
        return 0.0
    if distance == math.inf or accel <= 0.0:
        return distance / max(v, 0.1)
    t_top = (v_max - v) / accel
    d_top = v * t_top + 0.5 * accel * t_top * t_top
    if distance >= d_top:
        return t_top + (distance - d_top) / v_max
    return (-v + math.sqrt(v * v + 2.0 * accel * distance)) / accel


@njit(cache=True)
def junction_yield(scene: Scene, i: int, v: float, v0: float, front: float, remaining: float, ego_s: float,
                   ego_v: float) -> float:
    """SUMO's junction leader (yield_rule "follow"): IDM behind the ego seen as a leader on the
    driver's lane at the ego's speed, its rear as far before the nearest point where the ego's
    remaining path enters the lane as the ego has yet to go: until its body leaves the lane, less
    `clear_offset`, where it crosses it (then IDM's stop short of that point, `conflict_offset`
    nearer, if gentler: the driver need not wait behind an ego that is about to clear); until its
    body first enters the lane, plus `merge_offset`, where it merges into it."""
    table = scene.cars
    crossing = table[i, CLEAR] < math.inf
    if crossing:
        to_go = table[i, CLEAR] - ego_s - scene.clear_offset
    else:
        to_go = table[i, ENTER] - ego_s + scene.merge_offset
    behind = idm_accel(v, v0, remaining - max(to_go, 0.0) - front, ego_v, scene.idm_accel, scene.idm_decel,
                       scene.idm_tau, scene.idm_min_gap, scene.idm_delta)
    if not crossing:
        return behind
    stop = idm_accel(v, v0, max(remaining - front - scene.conflict_offset, 0.0), 0.0, scene.idm_accel,
                     scene.idm_decel, scene.idm_tau, scene.idm_min_gap, scene.idm_delta)
    return max(stop, behind)


@njit(cache=True)
def drive(scene: Scene, cars: np.ndarray, ego_s: float, ego_v: float) -> float:
    """Set each car's acceleration for the coming step (column A, noise included); return the
    politeness cost the ego causes over the step: the speed it takes from drivers (m/s: IDM with
    the ego less IDM without it, where the ego is the nearer obstacle), the driver-seconds of
    braking harder than the metrics' BRAKING_THRESHOLD and of standing for it, each weighted."""
    table, lanes = scene.cars, scene.lanes
    k, t = grid_point(scene, ego_s)
    j = k if t < 0.5 else k + 1
    committed = ego_s > scene.s_entry  # an ego standing at the stop line is not yet on the junction
    _, _, ec, es = ego_pose(scene, ego_s, BODY_X)
    imposed, braking, waiting = 0.0, 0.0, 0.0
    for i in range(cars.shape[0]):
        u, v, v0 = cars[i, U], cars[i, V], cars[i, V0]
        if u <= 0.5 * ABSENT:
            cars[i, A] = 0.0  # an empty hidden-car slot
            continue
        front = u + 0.5 * table[i, LENGTH]
        # a blind driver (and a distracted one at a look that misses the ego) sees the ego only as
        # a leader in its own lane, never as a foe on the junction
        blind = cars[i, KIND] == BLIND or (cars[i, KIND] == DISTRACTED and np.random.random() < scene.distracted_ignore)
        gap, lead_v = NO_OBSTACLE, 0.0
        leader = int(table[i, LEADER])
        if leader >= 0:
            gap, lead_v = cars[leader, U] - front - 0.5 * table[leader, LENGTH], cars[leader, V]
        egap, ego_lead_v = NO_OBSTACLE, 0.0
        body = lanes[BODY, i, j]
        remaining = lanes[REMAINING, i, j]
        along = ec * table[i, COS] + es * table[i, SIN]
        # with yield_rule "follow" a body across the lane is the junction rule's to handle, until
        # the driver is past where it yields (a late stop, nose in the junction)
        if u < body < math.inf and (along > FOLLOW_COS or not blind and (
                not scene.yield_follow or front >= remaining + max(0.0, -scene.conflict_offset))):
            egap = body - front
            ego_lead_v = ego_v * along if along > FOLLOW_COS else 0.0
        yielding = math.inf
        if blind:
            pass  # no foe on the junction: yielding stays inf, egap the ego's body in its lane only
        elif scene.yield_follow:
            claim = remaining + cars[i, SHIFT]  # this driver's idea of where the ego's path enters its lane
            stop_at = claim - scene.conflict_offset
            if committed and front < max(claim, stop_at) and claim < math.inf and (
                    scene.yield_decel_limit <= 0.0 or v * v < 2.0 * scene.yield_decel_limit * (stop_at - front)):
                yielding = junction_yield(scene, i, v, v0, front, claim, ego_s, ego_v)
        elif committed and front < remaining < math.inf and remaining - front - scene.conflict_offset < egap:
            arrive = (remaining - front) / max(v, 0.1)
            leave = time_to_cover(table[i, CLEAR] - ego_s, ego_v, scene.actions[scene.rollout_accelerate, 0],
                                  scene.v_max)
            if arrive < leave + scene.yield_margin:
                egap, ego_lead_v = remaining - front - scene.conflict_offset, 0.0
        accel = idm_accel(v, v0, gap, lead_v, scene.idm_accel, scene.idm_decel, scene.idm_tau,
                          scene.idm_min_gap, scene.idm_delta)
        with_ego = yielding
        if egap < gap:
            with_ego = min(with_ego, idm_accel(v, v0, max(egap, 0.0), ego_lead_v, scene.idm_accel, scene.idm_decel,
                                               scene.idm_tau, scene.idm_min_gap, scene.idm_delta))
        if with_ego < accel:
            imposed += (min(accel, scene.idm_accel) - max(with_ego, -scene.max_decel)) * scene.dt
            accel = with_ego
            if with_ego < -BRAKING_THRESHOLD:
                braking += scene.dt
            if v < 0.1:
                waiting += scene.dt
        accel += scene.accel_noise * np.random.standard_normal()
        cars[i, A] = min(max(accel, -scene.max_decel), scene.idm_accel)
    return scene.politeness * imposed + scene.braking_cost * braking + scene.waiting_cost * waiting


@njit(cache=True)
def kind_accelerations(scene: Scene, cars: np.ndarray, ego_s: float, ego_v: float) -> np.ndarray:
    """(cars, 3): each car's acceleration `drive` would choose as a yielding and as a blind driver
    (the belief over kinds, intersect.planner.kinds; give a scene without noise), and whether the two kinds
    are told apart by it (1.0) or not (0.0): only while the ego is on the junction and would still
    be in the car's lane when the car, going on, reached its path (a driver that would arrive after
    the ego has left has nothing to yield to, and SUMO's drivers then go on, whatever the ego's body
    still does in their lane), while the car could still stop short of that path braking at
    `max_decel` (SUMO's drivers past that point go on), and while it is not already creeping
    (below TELLING_SPEED a car has slowed for the ego already, and where it comes to a stop the model
    places only roughly)."""
    out = np.zeros((cars.shape[0], 3))
    for column, kind in enumerate((YIELDING, BLIND)):
        trial = cars.copy()
        trial[:, KIND] = kind
        drive(scene, trial, ego_s, ego_v)
        out[:, column] = trial[:, A]
    if ego_s <= scene.s_entry:
        return out
    k, t = grid_point(scene, ego_s)
    j = k if t < 0.5 else k + 1
    for i in range(cars.shape[0]):
        front = cars[i, U] + 0.5 * scene.cars[i, LENGTH]
        remaining = scene.lanes[REMAINING, i, j]
        if not front < remaining < math.inf or scene.cars[i, CLEAR] <= ego_s:
            continue
        v = cars[i, V]
        arrive = (remaining - front) / max(v, 0.1)
        leave = time_to_cover(scene.cars[i, CLEAR] - ego_s, ego_v, scene.actions[scene.rollout_accelerate, 0],
                              scene.v_max)
        can_stop = v * v <= 2.0 * scene.max_decel * (remaining - front)
        if arrive < leave and can_stop and v >= TELLING_SPEED:
            out[i, 2] = 1.0
    return out


@njit(cache=True)
def car_position(scene: Scene, cars: np.ndarray, i: int) -> tuple[float, float]:
    c, s, w = scene.cars[i, COS], scene.cars[i, SIN], scene.cars[i, LATERAL]
    return cars[i, U] * c - w * s, cars[i, U] * s + w * c


@njit(cache=True)
def hits(scene: Scene, cars: np.ndarray, ego_s: float) -> bool:
    """Does the ego's rectangle (front at ego_s) overlap any car's?"""
    table = scene.cars
    bx, by, bc, bs = ego_pose(scene, ego_s, BODY_X)
    for i in range(cars.shape[0]):
        x, y = car_position(scene, cars, i)
        r = scene.ego_radius + table[i, RADIUS]
        if (x - bx) ** 2 + (y - by) ** 2 <= r * r and boxes_overlap(
                (bx, by, bc, bs, scene.ego_length, scene.ego_width),
                (x, y, table[i, COS], table[i, SIN], table[i, LENGTH], table[i, WIDTH])):
            return True
    return False


@njit(cache=True)
def within_reach(scene: Scene, cars: np.ndarray, ego_s: float) -> bool:
    """Could any car touch the ego within one step (however both move)?"""
    bx, by, _, _ = ego_pose(scene, ego_s, BODY_X)
    reach = 2.0 * (scene.v_max + 20.0) * scene.dt + scene.ego_radius
    for i in range(cars.shape[0]):
        x, y = car_position(scene, cars, i)
        if (x - bx) ** 2 + (y - by) ** 2 < (reach + scene.cars[i, RADIUS]) ** 2:
            return True
    return False


@njit(cache=True)
def move_cars(cars: np.ndarray, dt: float) -> None:
    """Each car dt seconds at its acceleration along its lane, stopping (never reversing) at rest."""
    for i in range(cars.shape[0]):
        v, a = cars[i, V], cars[i, A]
        if v + a * dt < 0.0:
            t = -v / a
            cars[i, U] += v * t + 0.5 * a * t * t
            cars[i, V] = 0.0
        else:
            cars[i, U] += v * dt + 0.5 * a * dt * dt
            cars[i, V] = v + a * dt


@njit(cache=True)
def step(scene: Scene, cars: np.ndarray, ego_s: float, ego_v: float, action: int) -> tuple[float, float, float, bool]:
    """One planner step under `action` (cars in place): (ego_s', ego_v', reward, terminal).

    Drivers choose their accelerations at the step's start (a reaction time of one step); the step
    is integrated in `substeps` pieces with a collision test after each (skipped while no car is
    within reach). Reward: the action's cost, the politeness costs, and the collision penalty or
    the crossing reward (terminal; a step that both collides and crosses is a collision).
    """
    reward = scene.actions[action, 1] - drive(scene, cars, ego_s, ego_v)
    check = within_reach(scene, cars, ego_s)
    h = scene.dt / scene.substeps
    s, v = ego_s, ego_v
    for _ in range(scene.substeps):
        s, v = step_ego(s, v, scene.actions[action, 0], h, scene.v_max)
        move_cars(cars, h)
        if check and hits(scene, cars, s):
            return s, v, reward + scene.collision, True
    if s >= scene.s_cross:
        return s, v, reward + scene.crossing, True
    return s, v, reward, False


# ----------------------------------------------------------------------------------------------
# Sampling, observing, rolling out (compiled)
# ----------------------------------------------------------------------------------------------


@njit(cache=True)
def sample_cars(means: np.ndarray, factors: np.ndarray, desired: float, desired_dev: float,
                out: np.ndarray) -> None:
    """A particle's cars from the belief: [u, v, a] ~ N(mean, L L^T) (speed kept >= 0), and a
    desired speed: its own speed for a car cruising (|a| < 0.3 m/s^2 in the belief), else a draw
    of the drivers' spread but no slower than it goes now."""
    for i in range(means.shape[0]):
        for r in range(3):
            out[i, r] = means[i, r]
        for c in range(3):
            w = np.random.standard_normal()
            for r in range(3):
                out[i, r] += factors[i, r, c] * w
        out[i, V] = max(out[i, V], 0.0)
        if abs(means[i, 2]) < 0.3:
            out[i, V0] = max(out[i, V], 0.5)
        else:
            out[i, V0] = max(desired + desired_dev * np.random.standard_normal(), out[i, V], 0.5)


@njit(cache=True)
def equilibrium_desired(scene: Scene, cars: np.ndarray, i: int) -> float:
    """The desired speed at which IDM keeps car i cruising at its speed behind its leader at their
    gap (1 - (v/v0)^delta = (s*/gap)^2); inf when no desired speed would (no leader, or too close)."""
    leader = int(scene.cars[i, LEADER])
    if leader < 0:
        return math.inf
    v = cars[i, V]
    gap = cars[leader, U] - cars[i, U] - 0.5 * (scene.cars[i, LENGTH] + scene.cars[leader, LENGTH])
    s_star = scene.idm_min_gap + max(0.0, v * scene.idm_tau + v * (v - cars[leader, V])
                                     / (2.0 * math.sqrt(scene.idm_accel * scene.idm_decel)))
    held = (s_star / gap) ** 2 if gap > 0.0 else 1.0
    if held >= 1.0:
        return math.inf
    return v / (1.0 - held) ** (1.0 / scene.idm_delta)


@njit(cache=True)
def sample_state(scene: Scene, means: np.ndarray, factors: np.ndarray, desired: np.ndarray,
                 out: np.ndarray) -> None:
    """A particle's cars (sample_cars; desired: [mean, spread] of desired speeds), then what the driver
    model adds: a cruising follower's desired speed from IDM's equilibrium (a draw of the spread
    where none fits, or for a free car far slower than drivers go), the cap on desired speeds,
    whether each driver yields to the ego at all and where (SHIFT), its kind (KIND, from its track's kind posterior).
    At the model's defaults, without a kind posterior, nothing is added and nothing more is drawn."""
    sample_cars(means, factors, desired[0], desired[1], out)
    for i in range(means.shape[0]):
        out[i, SHIFT] = 0.0
        if scene.cruise_equilibrium and abs(means[i, 2]) < 0.3:
            # a follower wants what keeps it at its gap; a free car far slower than drivers go is
            # waiting (for the ego), not cruising: it wants a driver's speed (drawn, as one not seen);
            # with standing_drawn so does a standing follower (at a standstill IDM's equilibrium
            # holds at any gap, so the equilibrium desired speed says nothing)
            v0 = equilibrium_desired(scene, out, i) if scene.cars[i, LEADER] >= 0 else math.inf
            if scene.standing_drawn and out[i, V] < STANDING:
                v0 = math.inf
            if v0 == math.inf and (scene.cars[i, LEADER] >= 0 or out[i, V] < desired[0] - 3.0 * desired[1]):
                v0 = desired[0] + desired[1] * np.random.standard_normal()
            if v0 < math.inf:
                out[i, V0] = max(v0, out[i, V], 0.5)
        if scene.desired_cap > 0.0:
            out[i, V0] = max(min(out[i, V0], scene.desired_cap), 0.5)
        if scene.yield_spread > 0.0:
            out[i, SHIFT] = scene.yield_spread * np.random.standard_normal()
        if scene.yield_prob < 1.0 and np.random.random() >= scene.yield_prob:
            out[i, SHIFT] = math.inf
        out[i, KIND] = YIELDING
        p_blind, p_distracted = scene.cars[i, P_BLIND], scene.cars[i, P_DISTRACTED]
        if p_blind + p_distracted > 0.0:
            draw = np.random.random()
            out[i, KIND] = BLIND if draw < p_blind else DISTRACTED if draw < p_blind + p_distracted else YIELDING
    if scene.hidden_first < means.shape[0]:
        sample_hidden(scene, out)


@njit(cache=True)
def stretch_point(scene: Scene, lane: int, at: float) -> float:
    """The u at `at` metres into lane `lane`'s occluded stretches, taken one after another."""
    u = 0.0
    for r in range(scene.stretches.shape[0]):
        if scene.stretches[r, 0] != lane:
            continue
        length = scene.stretches[r, 2] - scene.stretches[r, 1]
        u = scene.stretches[r, 1] + min(at, length)
        if at <= length:
            break
        at -= length
    return u


@njit(cache=True)
def sample_hidden(scene: Scene, out: np.ndarray) -> None:
    """Fill a particle's hidden-car slots from the birth model: per lane a Poisson number (at most
    its slots) of cars uniform over its occluded stretches, at desired speeds drawn as SUMO's are,
    cruising; the slots filled nearest the junction first (each follows the one before it), the
    rest left empty (ABSENT)."""
    n = out.shape[0]
    for lane in range(2):
        total = 0.0
        for r in range(scene.stretches.shape[0]):
            if scene.stretches[r, 0] == lane:
                total += scene.stretches[r, 2] - scene.stretches[r, 1]
        slots = 0
        for i in range(scene.hidden_first, n):
            if scene.cars[i, HIDDEN] == lane:
                slots += 1
        if slots == 0:
            continue
        count = min(np.random.poisson(scene.birth_rate * total), slots) if total > 0.0 else 0
        where = np.empty(count)
        for m in range(count):
            where[m] = stretch_point(scene, lane, total * np.random.random())
        where.sort()
        m = 0
        for i in range(scene.hidden_first, n):
            if scene.cars[i, HIDDEN] != lane:
                continue
            out[i, A] = 0.0
            if m < count:
                out[i, U] = where[count - 1 - m]  # nearest the junction first: the largest u
                out[i, V] = max(scene.birth_speed + scene.birth_speed_dev * np.random.standard_normal(), 0.0)
                out[i, V0] = max(out[i, V], 0.5)
            else:
                out[i, U], out[i, V], out[i, V0] = ABSENT, 0.0, 0.5
            m += 1


@njit(cache=True, inline="always")
def crosses(px: float, py: float, tx: float, ty: float, e: np.ndarray) -> bool:
    """Does the sight line (px, py) -> (tx, ty) properly cross the edge e = (ax, ay, bx, by)?"""
    ax, ay, bx, by = e[0], e[1], e[2], e[3]
    d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    d2 = (bx - ax) * (ty - ay) - (by - ay) * (tx - ax)
    d3 = (tx - px) * (ay - py) - (ty - py) * (ax - px)
    d4 = (tx - px) * (by - py) - (ty - py) * (bx - px)
    return d1 * d2 < 0.0 and d3 * d4 < 0.0


@njit(cache=True)
def in_sight(scene: Scene, cars: np.ndarray, i: int, ego_s: float) -> bool:
    """Does a line from the ego's front (front at ego_s) reach any of car i's centre and four
    corners past every occluder (as intersect.sight.seen_mask)?"""
    px, py, _, _ = ego_pose(scene, ego_s, FRONT_X)
    x, y = car_position(scene, cars, i)
    c, s = scene.cars[i, COS], scene.cars[i, SIN]
    hl, hw = 0.5 * scene.cars[i, LENGTH], 0.5 * scene.cars[i, WIDTH]
    for k in range(5):
        fl = 0.0 if k == 0 else (1.0 if k < 3 else -1.0)
        fw = 0.0 if k == 0 else (1.0 if k % 2 == 1 else -1.0)
        tx, ty = x + fl * hl * c - fw * hw * s, y + fl * hl * s + fw * hw * c
        blocked = False
        for e in range(scene.occluders.shape[0]):
            if crosses(px, py, tx, ty, scene.occluders[e]):
                blocked = True
                break
        if not blocked:
            return True
    return False


@njit(cache=True, inline="always")
def hidden_seen(scene: Scene, cars: np.ndarray, i: int, ego_s: float) -> bool:
    """Is hidden-car slot i filled and in the ego's sight?"""
    return cars[i, U] > 0.5 * ABSENT and in_sight(scene, cars, i, ego_s)


@njit(cache=True)
def observe(scene: Scene, cars: np.ndarray, ego_s: float, out: np.ndarray) -> None:
    """A planning observation of each car: along-lane position and speed, Gaussian; of a hidden-car
    slot, the same once its car is in sight, else "nothing seen" (NaN)."""
    for i in range(cars.shape[0]):
        if i >= scene.hidden_first and not hidden_seen(scene, cars, i, ego_s):
            out[i, 0], out[i, 1] = math.nan, math.nan
            continue
        out[i, 0] = cars[i, U] + scene.obs_sigma_p * np.random.standard_normal()
        out[i, 1] = cars[i, V] + scene.obs_sigma_v * np.random.standard_normal()


@njit(cache=True)
def observation_weight(scene: Scene, cars: np.ndarray, ego_s: float, observation: np.ndarray) -> float:
    """Z(o | s'): the planning observation density, up to a constant factor. "Nothing seen" of a
    hidden-car slot is evidence: 0 for a particle whose car there would be in sight, as for one
    with no car in sight where the observation saw one."""
    total = 0.0
    for i in range(cars.shape[0]):
        if i >= scene.hidden_first:
            seen = hidden_seen(scene, cars, i, ego_s)
            if seen == math.isnan(observation[i, 0]):
                return 0.0
            if not seen:
                continue
        zp = (observation[i, 0] - cars[i, U]) / scene.obs_sigma_p
        zv = (observation[i, 1] - cars[i, V]) / scene.obs_sigma_v
        total += zp * zp + zv * zv
    return math.exp(-0.5 * total)


@njit(cache=True, inline="always")  # called at every rollout step: no call, no reference counting
def time_to_path(scene: Scene, cars: np.ndarray, ego_s: float, passing_blocks: bool) -> float:
    """The paper's TTC (model.ttc_rollout_action) on lane coordinates, counting only the cars whose
    lanes the ego's remaining path enters (the right turn never meets the far lane): the least time
    of such a car to the line through the ego's front, less the clearance (inf: none closing). A car
    across that line counts as 0 while it closes, and also while it moves away if `passing_blocks`
    (the rollout rule: it is in front of the ego)."""
    fx, fy, ux, uy = ego_pose(scene, ego_s, FRONT_X)
    k, t = grid_point(scene, ego_s)
    j = k if t < 0.5 else k + 1
    best = math.inf
    for i in range(cars.shape[0]):
        if scene.lanes[REMAINING, i, j] == math.inf:
            continue  # the ego's remaining path never enters this car's lane
        x, y = car_position(scene, cars, i)
        d = ux * (y - fy) - uy * (x - fx)
        lateral_speed = cars[i, V] * (ux * scene.cars[i, SIN] - uy * scene.cars[i, COS])
        clearance = 0.5 * scene.cars[i, LENGTH] + 0.5 * scene.ego_width
        if abs(d) > clearance:
            best = min(best, time_to_line(d, lateral_speed, clearance))
        elif passing_blocks or closing_speed(d, lateral_speed) > CLOSING_EPS:
            return 0.0
    return best


@njit(cache=True)
def rollout_action(scene: Scene, cars: np.ndarray, ego_s: float, ego_v: float) -> int:
    """The rollout policy: committed past the junction's middle, or every car whose lane the ego's
    path enters further than the rollout threshold away in time (time_to_path): accelerate; else
    hold at rest, or brake (moderately if that stops the ego before the entry)."""
    if ego_s > 0.5 * (scene.s_entry + scene.s_exit):
        return scene.rollout_accelerate
    best = time_to_path(scene, cars, ego_s, True)
    if best > scene.ttc_threshold:
        return scene.rollout_accelerate
    if ego_v <= 1e-9:
        return scene.rollout_hold
    needed = ego_v * ego_v / (2.0 * max(scene.s_entry - ego_s, 0.1))
    if needed <= -scene.actions[scene.rollout_brake, 0]:
        return scene.rollout_brake
    return scene.rollout_strong_brake


@njit(cache=True)
def progress_value(scene: Scene, ego_s: float, ego_v: float) -> float:
    """The value beyond the horizon: the crossing reward discounted to the earliest step the ego
    could reach the crossing point at full acceleration (optimistic)."""
    a = scene.actions[scene.rollout_accelerate, 0]
    s, v, steps = ego_s, ego_v, 0
    while s < scene.s_cross and steps < 200:
        s, v = step_ego(s, v, a, scene.dt, scene.v_max)
        steps += 1
    return scene.crossing * scene.discount**steps


@njit(cache=True)
def rollout(scene: Scene, cars: np.ndarray, ego_s: float, ego_v: float, steps: int) -> float:
    """Discounted return of `steps` steps of the TTC rule from this state (cars changed in place),
    then the value beyond the horizon. The first step's reward is undiscounted."""
    total, weight = 0.0, 1.0
    for _ in range(steps):
        a = rollout_action(scene, cars, ego_s, ego_v)
        ego_s, ego_v, reward, terminal = step(scene, cars, ego_s, ego_v, a)
        total += weight * reward
        if terminal:
            return total
        weight *= scene.discount
    return total + weight * progress_value(scene, ego_s, ego_v)


@njit(cache=True)
def bare_rollouts(scene: Scene, means: np.ndarray, factors: np.ndarray, desired: np.ndarray, ego_s: float,
                  ego_v: float, count: int, steps: int, seed: int) -> float:
    """`count` rollouts of `steps` steps from fresh belief samples, no tree: the speed yardstick.
    desired: [mean, spread] of the drivers' desired speeds. Returns the mean return."""
    np.random.seed(seed)
    cars = np.empty((means.shape[0], CAR_SIZE))
    total = 0.0
    for _ in range(count):
        sample_state(scene, means, factors, desired, cars)
        total += rollout(scene, cars, ego_s, ego_v, steps)
    return total / max(count, 1)


@njit(cache=True)
def imagine(scene: Scene, cars: np.ndarray, ego_s: np.ndarray, ego_v: np.ndarray) -> np.ndarray:
    """The drivers' along-lane positions over len(ego_s) - 1 steps while the ego follows the given
    trajectory (its front's arc length and speed at each step), cars changed in place: (steps, cars).
    What the planner imagines, replayed against a recorded ego for `intersect fit-model`."""
    out = np.empty((ego_s.shape[0] - 1, cars.shape[0]))
    for k in range(ego_s.shape[0] - 1):
        drive(scene, cars, ego_s[k], ego_v[k])
        move_cars(cars, scene.dt)
        out[k] = cars[:, U]
    return out


@njit(cache=True)
def imagine_many(scene: Scene, means: np.ndarray, factors: np.ndarray, desired: np.ndarray,
                 ego_s: np.ndarray, ego_v: np.ndarray, samples: int, seed: int) -> np.ndarray:
    """`samples` draws of `imagine` from the belief (as the planner samples it, noise included):
    (samples, steps, cars) along-lane positions."""
    np.random.seed(seed)
    out = np.empty((samples, ego_s.shape[0] - 1, means.shape[0]))
    cars = np.empty((means.shape[0], CAR_SIZE))
    for m in range(samples):
        sample_state(scene, means, factors, desired, cars)
        out[m] = imagine(scene, cars, ego_s, ego_v)
    return out
