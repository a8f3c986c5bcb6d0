"""One step of the paper's POMDP and the rollout, compiled: `simulate` (the one loop `step_world` and
`rollout` call) and the bench's `bare_rollouts`."""

from __future__ import annotations

import numpy as np
from numba import njit

from intersect.planner.model.dynamics import ego_collides, sample_initial_state, step_cars, step_ego, ttc_rollout_action
from intersect.planner.model.state import ACCEL, COST, STATE_SIZE, EgoPose, Model, RootBelief, ego_pose
from intersect.planner.rng import RngState, seeded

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
