"""The reactive driver model's columns and structs (`Scene`, `RootBelief`), and the scene of one decision,
built in Python (`scene_of`, `belief_lane_states`)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.config import DriverModel, EpisodeConfig
from intersect.geometry import EgoPath
from intersect.kinematics import path_poses
from intersect.planner.model.setup import action_costs, rollout_action_indices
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
STANDING = 0.5  # m/s: a car slower than this stands (DriverModel.standing_desired)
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
    yield_follow: bool  # SUMO's junction leader rule (DriverModel.yield_rule "follow") instead
    clear_offset: float  # m: the ego counts as clear of a lane this much before its body leaves it
    merge_offset: float  # m: a merging ego counts as a leader this much further back
    yield_prob: float  # each driver yields to the ego on the junction with this probability ("follow")
    yield_spread: float  # m: sd of each driver's SHIFT ("follow")
    yield_decel_limit: float  # m/s^2: a driver that cannot stop where it yields braking this hard goes on (0: none)
    desired_cap: float  # m/s (0: none)
    distracted_ignore: float  # a distracted driver is blind at each revision with this probability
    cruise_equilibrium: bool  # a cruising follower's desired speed from IDM's equilibrium
    standing_drawn: bool  # ... but a standing one's drawn (DriverModel.standing_desired "drawn")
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


class RootBelief(NamedTuple):
    """The belief at the root, as the compiled kernels sample particles from it (model.RootBelief's
    counterpart): per car a Gaussian over its lane state [u, v, a], the drivers' desired speeds."""

    means: np.ndarray  # (n, 3)
    factors: np.ndarray  # (n, 3, 3): square-root factors of the covariances
    desired: np.ndarray  # [mean, spread] of the desired speeds
    ego_s: float  # the ego, known exactly
    ego_v: float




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


def driver_fields(drivers: DriverModel, s_entry: float) -> dict[str, float | bool | int]:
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
        **driver_fields(DriverModel.of(p.drivers, world.idm), float(path.s_entry)),
        distracted_ignore=float(world.kinds.distracted_ignore),
        dt=float(config.planner.period), substeps=collision_checks(config), v_max=float(world.speed_limit),
        ego_length=float(ego.length), ego_width=float(ego.width),
        ego_radius=0.5 * math.hypot(ego.length, ego.width),
        s_entry=float(path.s_entry), s_exit=float(path.s_exit),
        s_cross=float(path.s_exit),
        collision=float(config.reward.collision), crossing=float(config.reward.crossing),
        discount=float(config.planner.discount), politeness=float(p.politeness),
        braking_cost=float(p.braking_cost),
        waiting_cost=float(p.waiting_cost), ttc_threshold=float(p.rollout_threshold),
        obs_sigma_p=float(p.obs_sigma_p),
        obs_sigma_v=float(p.obs_sigma_v))


def collision_checks(config: EpisodeConfig) -> int:
    """Collision tests per planner step: one per world step, as SUMO tests (0.25 s / 0.05 s = 5)."""
    return max(1, round(config.planner.period / config.world.step_length))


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
