"""The ego's path, and the corners of oriented rectangles (intersect.kinematics, vectorised)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from intersect.kinematics import box_corners, path_poses


@dataclass(frozen=True)
class EgoPath:
    """The ego's nominal path as a polyline sampled by arc length.

    s = 0 is the stop line (the ego's front bumper at the start). `s_entry`/`s_exit` bound the
    junction's internal lane; `s_goal` is where the ego's front must be for success.
    """

    s: np.ndarray  # (n,) arc length, strictly increasing, metres
    x: np.ndarray  # (n,)
    y: np.ndarray  # (n,)
    heading: np.ndarray  # (n,) radians, counter-clockwise from east
    s_entry: float
    s_exit: float
    s_goal: float

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) of the point at arc length s (clamped to the path)."""
        x = float(np.interp(s, self.s, self.x))
        y = float(np.interp(s, self.s, self.y))
        heading = float(np.interp(s, self.s, np.unwrap(self.heading)))
        return x, y, heading

    def body(self, s: ArrayLike, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, heading) of the ego's rectangle when its front is at arc length s (a number or an
        array of them): kinematics.path_pose, SUMO's pose (heading along the chord from the back
        bumper's path point to the front's, the centre half a length behind the front)."""
        s = np.asarray(s, float)
        fx, fy = np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)
        bx, by = np.interp(s - length, self.s, self.x), np.interp(s - length, self.s, self.y)
        x, y, c, sn = path_poses(fx, fy, bx, by, length)
        return x, y, np.arctan2(sn, c)

    def to_dict(self) -> dict[str, object]:
        return {"s": self.s.tolist(), "x": self.x.tolist(), "y": self.y.tolist(),
                "heading": self.heading.tolist(), "s_entry": self.s_entry,
                "s_exit": self.s_exit, "s_goal": self.s_goal}

    @staticmethod
    def from_dict(data: dict) -> EgoPath:
        return EgoPath(s=np.asarray(data["s"], float), x=np.asarray(data["x"], float),
                       y=np.asarray(data["y"], float), heading=np.asarray(data["heading"], float),
                       s_entry=float(data["s_entry"]), s_exit=float(data["s_exit"]),
                       s_goal=float(data["s_goal"]))


def resample_polyline(points: np.ndarray, spacing: float = 0.5) -> tuple[np.ndarray, ...]:
    """Arc-length samples (s, x, y, heading) every `spacing` metres of a polyline (m, 2)."""
    seg = np.diff(points, axis=0)
    keep = np.hypot(seg[:, 0], seg[:, 1]) > 1e-6
    points = np.vstack([points[:1], points[1:][keep]])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    s = np.arange(0.0, cum[-1], spacing)
    s = np.append(s, cum[-1]) if cum[-1] - s[-1] > 1e-6 else s
    x = np.interp(s, cum, points[:, 0])
    y = np.interp(s, cum, points[:, 1])
    heading = np.unwrap(np.arctan2(np.gradient(y, s), np.gradient(x, s)))
    return s, x, y, heading


def corners(x: float, y: float, heading: float, length: float, width: float) -> list[tuple[float, float]]:
    """The four corners of an oriented rectangle centred at (x, y) (kinematics.box_corners' order:
    front-left first), as plain floats (for one box at a time numpy's call overhead costs more than
    the arithmetic)."""
    return list(box_corners.py_func(x, y, math.cos(heading), math.sin(heading), length, width))


def corner_arrays(x: ArrayLike, y: ArrayLike, heading: ArrayLike, length: ArrayLike, width: ArrayLike) -> np.ndarray:
    """`corners` of many rectangles at once: (..., 4, 2) for arrays of centres, headings and sizes."""
    x, y, heading, length, width = np.broadcast_arrays(*(np.asarray(v, float) for v in (x, y, heading, length, width)))
    return np.moveaxis(np.array(box_corners.py_func(x, y, np.cos(heading), np.sin(heading), length, width)), (0, 1),
                       (-2, -1))


def rectangle_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """The four corners (4, 2) of a rectangle centred at (x, y): `corners` as an array."""
    return np.array(corners(x, y, heading, length, width))
