"""The one geometry module: a rectangle's corners computed one at a time (plain floats) and many at
once (numpy) agree, and the ego's body follows SUMO's pose on a bent path (half a length behind
the front along the chord from back to front)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intersect.geometry import EgoPath, corner_arrays, corners, rectangle_corners
from intersect.kinematics import boxes_overlap


def test_scalar_and_array_corners_agree() -> None:
    rng = np.random.default_rng(3)
    boxes = np.column_stack([rng.uniform(-50, 50, 200), rng.uniform(-50, 50, 200), rng.uniform(-4, 4, 200),
                             rng.uniform(2, 6, 200), rng.uniform(1, 2.5, 200)])
    many = corner_arrays(*boxes.T)
    assert many.shape == (200, 4, 2)
    for box, got in zip(boxes, many, strict=True):
        assert np.array(corners(*box)) == pytest.approx(got, abs=1e-12)
        assert rectangle_corners(*box) == pytest.approx(got, abs=1e-12)


def test_corners_of_an_axis_aligned_box_and_the_overlap_test() -> None:
    got = rectangle_corners(1.0, 2.0, 0.0, 4.0, 2.0)
    assert got.tolist() == [[3.0, 3.0], [3.0, 1.0], [-1.0, 1.0], [-1.0, 3.0]]  # front-left first
    assert boxes_overlap((1.0, 2.0, 1.0, 0.0, 4.0, 2.0), (3.8, 2.0, 0.0, 1.0, 4.0, 2.0))
    assert not boxes_overlap((1.0, 2.0, 1.0, 0.0, 4.0, 2.0), (4.5, 2.0, 1.0, 0.0, 2.0, 2.0))


def test_the_body_lies_half_a_length_behind_the_front_along_the_chord() -> None:
    # a quarter circle of radius 10: the chord is shorter than the 4 m car, so the centre lies
    # behind the chord's midpoint, inside the arc
    angle = np.linspace(0.0, math.pi / 2, 200)
    s = 10.0 * angle
    path = EgoPath(s, 10.0 * np.sin(angle), 10.0 - 10.0 * np.cos(angle), angle, 0.0, 10.0, 15.0)
    x, y, heading = path.body(np.array([5.0, 10.0]), 4.0)
    front = np.column_stack([np.interp([5.0, 10.0], s, path.x), np.interp([5.0, 10.0], s, path.y)])
    back = np.column_stack([np.interp([1.0, 6.0], s, path.x), np.interp([1.0, 6.0], s, path.y)])
    chord = front - back
    unit = chord / np.hypot(*chord.T)[:, None]
    assert np.column_stack([x, y]) == pytest.approx(front - 2.0 * unit)
    assert heading == pytest.approx(np.arctan2(*chord.T[::-1]))
    assert (np.hypot(*((front + back) / 2 - np.column_stack([x, y])).T) > 0.005).all()  # not the midpoint
    assert np.hypot(x - 0.0, y - 10.0) == pytest.approx(np.full(2, 10.0), abs=0.3) and (np.hypot(x, y - 10) < 10).all()
