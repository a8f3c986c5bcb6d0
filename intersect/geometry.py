"""Ego path geometry and the oriented-rectangle collision test shared by world and planner."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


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
        array of them).

        SUMO orients a car along the chord from its front to its back (both on the path), so the
        rectangle's centre is the chord's midpoint, not the path point at s - length/2."""
        s = np.asarray(s, float)
        fx, fy = np.interp(s, self.s, self.x), np.interp(s, self.s, self.y)
        bx, by = np.interp(s - length, self.s, self.x), np.interp(s - length, self.s, self.y)
        return (fx + bx) / 2, (fy + by) / 2, np.arctan2(fy - by, fx - bx)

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


CORNER_SIGNS = ((1, 1), (1, -1), (-1, -1), (-1, 1))  # (along, across) the heading: front-left first


def corners(x: float, y: float, heading: float, length: float, width: float) -> list[tuple[float, float]]:
    """The four corners of an oriented rectangle centred at (x, y), in CORNER_SIGNS order, as plain
    floats (for one box at a time numpy's call overhead costs more than the arithmetic)."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = length / 2, width / 2
    return [(x + a * hl * c - b * hw * s, y + a * hl * s + b * hw * c) for a, b in CORNER_SIGNS]


def box_corners(x: ArrayLike, y: ArrayLike, heading: ArrayLike, length: ArrayLike, width: ArrayLike) -> np.ndarray:
    """`corners` of many rectangles at once: (..., 4, 2) for arrays of centres, headings and sizes."""
    x, y, heading, length, width = (np.asarray(v, float)[..., None] for v in (x, y, heading, length, width))
    a, b = np.array(CORNER_SIGNS, float).T
    c, s = np.cos(heading), np.sin(heading)
    along, across = a * length / 2, b * width / 2
    return np.stack([x + along * c - across * s, y + along * s + across * c], axis=-1)


def rectangle_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """The four corners (4, 2) of a rectangle centred at (x, y): `corners` as an array (the world's
    collision check calls this per car per step; box_corners' broadcasting costs 6x more here)."""
    return np.array(corners(x, y, heading, length, width))


def rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals given as (4, 2) corners."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa = a @ normals.T
        pb = b @ normals.T
        if np.any((pa.max(axis=0) < pb.min(axis=0)) | (pb.max(axis=0) < pa.min(axis=0))):
            return False
    return True
