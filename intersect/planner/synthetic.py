"""Synthetic paths and beliefs for tests and the bench, without SUMO.

The T-junction: the main road runs along x (eastbound lane at y = -lane/2, westbound at +lane/2),
the junction centre is the origin, and the ego comes up the minor road from the south in the
northbound lane (x = +lane/2), its front at the stop line (y = stop_y), heading north.
"""

from __future__ import annotations

import math

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath, resample_polyline
from intersect.state import Belief, EgoState, Track

EAST, WEST = 0.0, math.pi


def turn_path(turn: str, lane_width: float = 3.2, stop_y: float = -7.0, radius: float | None = None,
              back: float = 10.0, after: float = 40.0, ego_length: float = 4.5,
              goal_margin: float = 5.0) -> EgoPath:
    """An EgoPath for a right or left turn: straight approach, circular arc, straight exit.

    s = 0 at the stop line (= s_entry); s_exit is the end of the arc; s_goal = s_exit + ego_length +
    goal_margin, as intersect.world defines it.
    """
    x0 = lane_width / 2
    if turn == "right":
        r = radius if radius is not None else 4.0
        target_y = -lane_width / 2  # eastbound lane
        centre = (x0 + r, target_y - r)
        start_angle, end_angle = math.pi, math.pi / 2  # clockwise from west of the centre to north
    elif turn == "left":
        r = radius if radius is not None else 6.0
        target_y = lane_width / 2  # westbound lane
        centre = (x0 - r, target_y - r)
        start_angle, end_angle = 0.0, math.pi / 2  # counter-clockwise from east of the centre
    else:
        raise ValueError(f"turn must be 'right' or 'left', got {turn!r}")
    arc_start_y = centre[1]
    if arc_start_y < stop_y:
        raise ValueError("the arc would start before the stop line: use a smaller radius")
    angles = np.linspace(start_angle, end_angle, 40)
    arc = np.stack([centre[0] + r * np.cos(angles), centre[1] + r * np.sin(angles)], axis=1)
    direction = 1.0 if turn == "right" else -1.0
    end = arc[-1]
    points = np.vstack([
        [[x0, stop_y - back], [x0, stop_y]],
        arc,
        [[end[0] + direction * after, end[1]]],
    ])
    s, x, y, heading = resample_polyline(points, spacing=0.25)
    s = s - back
    s_exit = (arc_start_y - stop_y) + r * math.pi / 2
    return EgoPath(s=s, x=x, y=y, heading=heading, s_entry=0.0, s_exit=s_exit,
                   s_goal=s_exit + ego_length + goal_margin)


def ego_at(path: EgoPath, s: float = 0.0, speed: float = 0.0, length: float = 4.5,
           width: float = 1.8) -> EgoState:
    """The ego with its front at arc length s (centre and heading as intersect.world computes them)."""
    fx, fy, _ = path.pose(s)
    bx, by, _ = path.pose(s - length)
    heading = math.atan2(fy - by, fx - bx)
    return EgoState(s=s, x=fx - 0.5 * length * math.cos(heading), y=fy - 0.5 * length * math.sin(heading),
                    heading=heading, speed=speed, accel=0.0, length=length, width=width)


def car_track(track_id: str, x: float, lane: str, speed: float, mu_cv: float = 0.7,
              lane_width: float = 3.2, position_sigma: float = 0.08, speed_sigma: float = 0.3,
              accel_sigma: float = 1.0, accel: float = 0.0) -> Track:
    """A track on the main road: eastbound ("east", y = -lane/2) or westbound ("west", y = +lane/2)."""
    heading = EAST if lane == "east" else WEST
    y = -lane_width / 2 if lane == "east" else lane_width / 2
    sign = math.cos(heading)
    mean = np.array([x, sign * speed, sign * accel, y, 0.0, 0.0])
    stds = np.array([position_sigma, speed_sigma, accel_sigma, position_sigma, 0.05, 0.2])
    cov = np.diag(stds**2)
    # position and velocity along the road are correlated in a tracked car
    cov[0, 1] = cov[1, 0] = 0.3 * position_sigma * speed_sigma
    return Track(id=track_id, mean=mean, cov=cov, mu=np.array([mu_cv, 1.0 - mu_cv]), heading=heading,
                 length=5.0, width=1.8, age=20)


def six_track_belief(path: EgoPath, config: EpisodeConfig | None = None) -> Belief:
    """A realistic busy junction: three cars each way, some approaching, some gone past."""
    cfg = config or EpisodeConfig()
    tracks = (
        car_track("e1", -62.0, "east", 13.0),
        car_track("e2", -34.0, "east", 12.5, mu_cv=0.4, accel=-0.5),
        car_track("e3", 18.0, "east", 13.5),
        car_track("w1", 71.0, "west", 13.2),
        car_track("w2", 39.0, "west", 12.0, mu_cv=0.5, accel=0.3),
        car_track("w3", -24.0, "west", 13.0),
    )
    ego = ego_at(path, 0.0, 0.0, cfg.world.ego_length, cfg.world.ego_width)
    return Belief(t=0.0, ego=ego, tracks=tracks)
