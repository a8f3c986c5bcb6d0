"""Kinematics written once, compiled: the scalar functions the world, the TTC policy, the interaction
measures and both planners call (numba, inlined into the planners' kernels; each dispatcher's
`py_func` takes numpy arrays too, for the vectorised callers).

- A car is an oriented rectangle: its centre, its heading's (cos, sin), its length and width.
- A car's pose follows SUMO's convention: the heading is the chord from its back bumper's path point
  to its front's, the centre half a length behind the front along it (`path_pose`, `centre_behind`).
- Time to a line: a point at signed distance d from a line, moving across it, reaches it less a
  `clearance` (0 for the paper's TTC rule on measured centres; half the car's length plus half the
  ego's width for the planners' rollout rule on imagined cars).
- IDM (Treiber, Hennecke and Helbing 2000), the desired gap s* = s0 + max(0, v T + v dv / (2 sqrt(a b))).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from intersect.measures import CLOSING_EPS

Corners = tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]
Box = tuple[float, float, float, float, float, float]  # an oriented rectangle: x, y, cos, sin, length, width


@njit(cache=True)
def box_corners(x: float, y: float, c: float, s: float, length: float, width: float) -> Corners:
    """The four corners of a rectangle centred at (x, y) heading (c, s) = (cos, sin): front-left,
    front-right, back-right, back-left; values, not an array (nothing to reference-count)."""
    ul, us, wl, ws = 0.5 * length * c, 0.5 * length * s, 0.5 * width * c, 0.5 * width * s
    return ((x + ul - ws, y + us + wl), (x + ul + ws, y + us - wl), (x - ul + ws, y - us - wl),
            (x - ul - ws, y - us + wl))


@njit(cache=True)
def _separated(a: Box, b: Box) -> bool:
    """Is one of a's two edge normals a separating axis of rectangles a and b?"""
    ax, ay, ca, sa, al, aw = a
    bx, by, cb, sb, bl, bw = b
    dx, dy = bx - ax, by - ay
    for axis in range(2):
        nx, ny = (ca, sa) if axis == 0 else (-sa, ca)
        half_a = 0.5 * al if axis == 0 else 0.5 * aw
        half_b = 0.5 * bl * abs(nx * cb + ny * sb) + 0.5 * bw * abs(-nx * sb + ny * cb)
        if abs(dx * nx + dy * ny) > half_a + half_b:
            return True
    return False


@njit(cache=True)
def boxes_overlap(a: Box, b: Box) -> bool:
    """Separating-axis test of two oriented rectangles, in closed form: the four edge normals, each
    rectangle's half-extent projected on them."""
    return not (_separated(a, b) or _separated(b, a))


@njit(cache=True)
def centre_behind(front_x: float, front_y: float, c: float, s: float, length: float) -> tuple[float, float]:
    """The centre of a car of this length heading (c, s) whose front bumper is at (front_x, front_y)."""
    return front_x - 0.5 * length * c, front_y - 0.5 * length * s


@njit(cache=True)
def path_pose(front_x: float, front_y: float, back_x: float, back_y: float,
              length: float) -> tuple[float, float, float, float]:
    """(centre x, centre y, cos, sin) of a car of this length whose front and back bumpers are at
    these points of its path: heading along the chord from back to front, centre half a length
    behind the front along it (SUMO's angle, and the world's centre: intersect.world)."""
    dx, dy = front_x - back_x, front_y - back_y
    chord = np.sqrt(dx * dx + dy * dy)
    c, s = dx / chord, dy / chord
    x, y = centre_behind(front_x, front_y, c, s, length)
    return x, y, c, s


def path_poses(front_x: np.ndarray, front_y: np.ndarray, back_x: np.ndarray, back_y: np.ndarray,
               length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`path_pose` of arrays of bumper points. Where front and back are one point (a front at the
    path's first point, whose back is clamped there too) there is no chord to head along: that pose
    is nan, without a division by zero."""
    dx, dy = front_x - back_x, front_y - back_y
    chord = np.sqrt(dx * dx + dy * dy)
    c = np.divide(dx, chord, out=np.full_like(chord, np.nan), where=chord > 0.0)
    s = np.divide(dy, chord, out=np.full_like(chord, np.nan), where=chord > 0.0)
    x, y = centre_behind(front_x, front_y, c, s, length)  # compiled, as path_pose's own call
    return x, y, c, s


@njit(cache=True)
def closing_speed(d: float, lateral_speed: float) -> float:
    """Speed towards a line of a point at signed distance d (positive: left of it) moving across it
    at lateral_speed (positive: leftwards)."""
    return -lateral_speed if d > 0.0 else lateral_speed


@njit(cache=True)
def time_to_line(d: float, lateral_speed: float, clearance: float) -> float:
    """Seconds until the point comes within `clearance` of the line: 0 if it is already, inf if it
    is not closing (closing speed at most CLOSING_EPS)."""
    gap = abs(d) - clearance
    closing = closing_speed(d, lateral_speed)
    if gap <= 0.0:
        return 0.0
    return gap / closing if closing > CLOSING_EPS else math.inf


@njit(cache=True)
def idm_accel(v: float, v0: float, gap: float, lead_v: float, a_max: float, b: float, tau: float, s0: float,
              delta: float) -> float:
    """IDM: a (1 - (v / v0)^delta - (s* / gap)^2), the gap at least 0.1 m (inf: free road)."""
    ratio = v / max(v0, 0.1)
    free = 1.0 - (ratio * ratio * ratio * ratio if delta == 4.0 else ratio**delta)
    s_star = s0 + max(0.0, v * tau + v * (v - lead_v) / (2.0 * math.sqrt(a_max * b)))
    g = max(gap, 0.1)
    return a_max * (free - (s_star / g) ** 2)
