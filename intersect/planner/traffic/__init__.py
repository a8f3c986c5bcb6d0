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

The model is split by concern: `scene` (the columns, the `Scene` and `RootBelief` structs and the
scene's set-up in Python), `drivers` (the drivers' accelerations and the step), `sampling` (the
particles, what the ego sees of them, the planning observation) and `rollout` (the rollout rule and
rollout, the imagined futures); this package re-exports their names.
"""

from __future__ import annotations

from intersect.planner.traffic.drivers import (  # noqa: F401
    car_position,
    drive,
    ego_pose,
    grid_point,
    hits,
    junction_yield,
    kind_accelerations,
    move_cars,
    step,
    time_to_cover,
    within_reach,
)
from intersect.planner.traffic.rollout import (  # noqa: F401
    bare_rollouts,
    imagine,
    imagine_many,
    progress_value,
    rollout,
    rollout_action,
    time_to_path,
)
from intersect.planner.traffic.sampling import (  # noqa: F401
    crosses,
    equilibrium_desired,
    hidden_seen,
    in_sight,
    observation_weight,
    observe,
    sample_cars,
    sample_hidden,
    sample_state,
    stretch_point,
)
from intersect.planner.traffic.scene import (  # noqa: F401
    ABSENT,
    BLIND,
    BODY,
    BODY_COS,
    BODY_SIN,
    BODY_X,
    BODY_Y,
    CAR_SIZE,
    CLEAR,
    COS,
    DISTRACTED,
    ENTER,
    FOLLOW_COS,
    FRONT_COS,
    FRONT_SIN,
    FRONT_X,
    FRONT_Y,
    GRID,
    HIDDEN,
    KIND,
    LATERAL,
    LEADER,
    LENGTH,
    NO_OBSTACLE,
    P_BLIND,
    P_DISTRACTED,
    RADIUS,
    REMAINING,
    SAME_LANE_COS,
    SHIFT,
    SIN,
    STANDING,
    TELLING_SPEED,
    V0,
    WIDTH,
    YIELDING,
    A,
    RootBelief,
    Scene,
    U,
    V,
    belief_lane_states,
    car_table,
    clear_points,
    driver_fields,
    ego_poses,
    entry_points,
    kind_columns,
    lane_occupancy,
    leaders,
    scene_of,
)
