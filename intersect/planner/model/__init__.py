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

The model is split by concern: `state` (the structs and the ego's pose on its path), `dynamics`
(the ego's and the cars' steps, collision, sampling the root, observing, the TTC rollout rule),
`setup` (the model of one decision, built in Python) and `step` (the simulated step and rollout);
this package re-exports their names, so `intersect.planner.model.X` reaches each.
"""

from __future__ import annotations

from intersect.planner.model.dynamics import (  # noqa: F401
    axis_noise_draw,
    ego_collides,
    lower_entries,
    min_time_to_line,
    observe,
    sample_initial_state,
    step_cars,
    step_ego,
    ttc_rollout_action,
)
from intersect.planner.model.setup import (  # noqa: F401
    action_costs,
    axis_noise_factors,
    car_table_of,
    kinematic_transitions,
    model_of,
    psd_factor,
    rollout_action_indices,
    root_belief_of,
)
from intersect.planner.model.state import (  # noqa: F401
    ACCEL,
    AX,
    AY,
    CA,
    CAR_COS,
    CAR_HEADING,
    CAR_LENGTH,
    CAR_REACH,
    CAR_SIN,
    CAR_WIDTH,
    COST,
    CV,
    PATH_HEADING,
    PATH_S,
    PATH_X,
    PATH_Y,
    STATE_SIZE,
    VX,
    VY,
    EgoPose,
    Model,
    RootBelief,
    X,
    Y,
    ego_box,
    ego_pose,
    path_point,
)
from intersect.planner.model.step import (  # noqa: F401
    TTC_RULE,
    bare_rollouts,
    rollout,
    simulate,
    step_world,
)
