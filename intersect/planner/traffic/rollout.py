"""The rollout rule (the TTC rule on the driver model), the value beyond the horizon, the rollout, and the
imagined futures of the bench and the driver-model fit, compiled."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from intersect.kinematics import closing_speed, time_to_line
from intersect.measures import CLOSING_EPS
from intersect.planner.model.dynamics import step_ego
from intersect.planner.traffic.drivers import car_position, drive, ego_pose, grid_point, move_cars, step
from intersect.planner.traffic.sampling import sample_state
from intersect.planner.traffic.scene import CAR_SIZE, COS, FRONT_X, LENGTH, REMAINING, SIN, Scene, U, V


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
