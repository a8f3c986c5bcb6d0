"""Sampling particles from the root belief (tracked cars and, on an occluded junction, hidden ones),
what the ego sees of them, the planning observation and its weight, compiled."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from intersect.planner.traffic.drivers import car_position, ego_pose
from intersect.planner.traffic.scene import (
    ABSENT,
    BLIND,
    COS,
    DISTRACTED,
    FRONT_X,
    HIDDEN,
    KIND,
    LEADER,
    LENGTH,
    P_BLIND,
    P_DISTRACTED,
    SHIFT,
    SIN,
    STANDING,
    V0,
    WIDTH,
    YIELDING,
    A,
    Scene,
    U,
    V,
)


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
