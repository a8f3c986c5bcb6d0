"""The paper model's state and structs (`Model`, `RootBelief`) and the ego's pose on its path, compiled."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from intersect.kinematics import path_pose

CV, CA = 0, 1
STATE_SIZE = 6
X, VX, AX, Y, VY, AY = range(6)

PATH_S, PATH_X, PATH_Y, PATH_HEADING = range(4)  # columns of Model.path
ACCEL, COST = 0, 1  # columns of Model.actions
# columns of Model.car_table: the track's heading, length and width, the heading's cos and sin, and
# half the rectangle's diagonal (the radius of the circle it lies in)
CAR_HEADING, CAR_LENGTH, CAR_WIDTH, CAR_COS, CAR_SIN, CAR_REACH = range(6)


class Model(NamedTuple):
    """One decision's POMDP as the compiled kernels read it."""

    path: np.ndarray  # (points, 4): the ego's path by arc length (heading unwrapped)
    actions: np.ndarray  # (n_actions, 2): acceleration m/s^2, cost
    axis_noise: np.ndarray  # (2, 3, 3) CV, CA: lower-triangular L with L L^T = one axis's process noise
    car_table: np.ndarray  # (n, 6): each car's heading, length, width, cos, sin, reach (CAR_*)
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
    ego_reach: float  # half the ego's diagonal
    s_entry: float
    s_exit: float
    s_goal: float  # where the crossing reward is paid
    collision: float
    crossing: float
    discount: float
    ttc_threshold: float
    sigma_p: float
    sigma_v: float


class RootBelief(NamedTuple):
    """The belief at the root, as the compiled kernels sample particles from it."""

    track_mean: np.ndarray  # (n, 6)
    track_cov_factor: np.ndarray  # (n, 6, 6)
    track_mu: np.ndarray  # (n, 2)
    ego_s: float  # the ego, known exactly
    ego_v: float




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
    """Where the ego is when its front bumper is at arc length s: the front's path point and the
    path's direction there (what the TTC rule measures from), and the rectangle's centre and
    heading's cos and sin (what collides)."""

    s: float
    front_x: float
    front_y: float
    front_cos: float
    front_sin: float
    x: float
    y: float
    cos: float
    sin: float


@njit(cache=True, inline="always")
def ego_pose(path: np.ndarray, s: float, length: float) -> EgoPose:
    """The ego's pose with its front bumper at s.

    As SUMO (and intersect.world) do: kinematics.path_pose of its front and back bumpers' path points.
    """
    fx, fy, fh = path_point(path, s)
    bx, by, _ = path_point(path, s - length)
    x, y, c, sn = path_pose(fx, fy, bx, by, length)
    return EgoPose(s, fx, fy, math.cos(fh), math.sin(fh), x, y, c, sn)


@njit(cache=True, inline="always")
def ego_box(path: np.ndarray, s: float, length: float) -> tuple[float, float, float]:
    """(centre x, centre y, heading) of the ego's rectangle when its front bumper is at s."""
    pose = ego_pose(path, s, length)
    return pose.x, pose.y, math.atan2(pose.sin, pose.cos)
