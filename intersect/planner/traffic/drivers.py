"""The reactive drivers and the step, compiled: each driver's IDM acceleration for its nearest obstacle
(leader, the ego's body, the ego's remaining path once it is on the junction), the kinds' accelerations,
collision, and one planner step of the world (`step`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from intersect.kinematics import boxes_overlap, idm_accel
from intersect.measures import BRAKING_THRESHOLD
from intersect.planner.model.dynamics import step_ego
from intersect.planner.traffic.scene import (
    ABSENT,
    BLIND,
    BODY,
    BODY_X,
    CLEAR,
    COS,
    DISTRACTED,
    ENTER,
    FOLLOW_COS,
    GRID,
    KIND,
    LATERAL,
    LEADER,
    LENGTH,
    NO_OBSTACLE,
    RADIUS,
    REMAINING,
    SHIFT,
    SIN,
    TELLING_SPEED,
    V0,
    WIDTH,
    YIELDING,
    A,
    Scene,
    U,
    V,
)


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
