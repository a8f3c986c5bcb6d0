"""Every compiled planner kernel that has a numpy twin gives the twin's answer on random inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intersect import belief as imm
from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath, rectangle_corners, rectangles_overlap
from intersect.planner import model as pm
from intersect.planner import traffic
from intersect.planner.synthetic import car_track, ego_at, turn_path
from intersect.policies.ttc import time_to_line
from intersect.state import Belief, EgoState, Measurement


@pytest.fixture(scope="module")
def left() -> EgoPath:
    return turn_path("left")


@pytest.fixture(scope="module")
def one_car_model(left: EgoPath) -> pm.Model:
    """A POMCP model with one track: the kernels below replace its sizes and headings."""
    config = EpisodeConfig(policy="pomcp")
    belief = Belief(0.0, ego_at(left), (car_track("c", -20.0, "east", 10.0),))
    return pm.model_of(belief, left, config)


def random_box(rng: np.random.Generator, spread: float) -> tuple[float, float, float, float, float]:
    """(x, y, heading, length, width) of a random rectangle."""
    x, y = rng.uniform(-spread, spread, 2)
    heading, length, width = rng.uniform(-math.pi, math.pi), rng.uniform(1, 6), rng.uniform(0.5, 2.5)
    return float(x), float(y), float(heading), float(length), float(width)


def test_compiled_corners_and_overlap_agree_with_geometry(one_car_model: pm.Model) -> None:
    """model.rectangle_corners, quads_overlap and the whole ego_collides (bounding-circle shortcut
    included) against geometry.rectangle_corners and rectangles_overlap."""
    rng = np.random.default_rng(0)
    outcomes = []
    for _ in range(3000):
        x, y, h1, l1, w1 = random_box(rng, 0.0)  # the ego at the origin
        cx, cy, h2, l2, w2 = random_box(rng, 4.0)
        a, b = np.empty((4, 2)), np.empty((4, 2))
        pm.rectangle_corners(x, y, h1, l1, w1, a)
        pm.rectangle_corners(cx, cy, h2, l2, w2, b)
        np.testing.assert_allclose(a, rectangle_corners(x, y, h1, l1, w1), atol=1e-12)
        np.testing.assert_allclose(b, rectangle_corners(cx, cy, h2, l2, w2), atol=1e-12)
        expected = rectangles_overlap(rectangle_corners(x, y, h1, l1, w1), rectangle_corners(cx, cy, h2, l2, w2))
        assert pm.quads_overlap(a, b) == expected
        model = one_car_model._replace(ego_length=l1, ego_width=w1, car_table=np.array([[h2, l2, w2]]))
        cars = np.array([[cx, 0.0, 0.0, cy, 0.0, 0.0]])
        assert pm.ego_collides(model, x, y, h1, cars, np.empty((2, 4, 2))) == expected
        outcomes.append(expected)
    assert 0.2 < np.mean(outcomes) < 0.8  # both answers are exercised


def test_closed_form_box_overlap_agrees_with_geometry() -> None:
    rng = np.random.default_rng(7)
    outcomes = []
    for _ in range(2000):
        a, b = random_box(rng, 3.0), random_box(rng, 3.0)
        expected = rectangles_overlap(rectangle_corners(*a), rectangle_corners(*b))
        got = traffic.boxes_overlap((a[0], a[1], math.cos(a[2]), math.sin(a[2]), a[3], a[4]),
                                    (b[0], b[1], math.cos(b[2]), math.sin(b[2]), b[3], b[4]))
        assert got == expected
        outcomes.append(expected)
    assert 0.2 < np.mean(outcomes) < 0.8


def test_stop_at_rest_agrees_with_the_belief_twin() -> None:
    """model.stop_at_rest (one car in place) against belief.stop_at_rest (all cars at once), on
    random linear steps of which about half reverse."""
    rng = np.random.default_rng(3)
    n, dt = 400, 0.25
    headings = rng.uniform(-math.pi, math.pi, n)
    before = rng.normal(0.0, 3.0, (n, 6))
    after = before + rng.normal(0.0, 2.0, (n, 6))
    expected = imm.stop_at_rest(after[:, None, :], before[:, None, :], headings, dt)[:, 0]
    got = after.copy()
    for i in range(n):
        pm.stop_at_rest(got[i], before[i], headings[i], dt)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    changed = np.any(got != after, axis=1).mean()
    assert 0.2 < changed < 0.8


def test_time_to_line_agrees_with_the_ttc_policy(one_car_model: pm.Model) -> None:
    """model.min_time_to_line without clearance margins (car length and ego width 0) is the TTC
    policy's time_to_line, minimised over the cars."""
    rng = np.random.default_rng(11)
    finite = 0
    for _ in range(500):
        n = int(rng.integers(1, 5))
        ex, ey, eh = *rng.uniform(-20, 20, 2), float(rng.uniform(-math.pi, math.pi))
        ego = EgoState(s=0.0, x=float(ex), y=float(ey), heading=eh, speed=0.0, accel=0.0, length=4.5, width=1.8)
        x, y = rng.uniform(-40, 40, (2, n))
        heading, speed = rng.uniform(-math.pi, math.pi, n), rng.uniform(0, 15, n)
        measured = [Measurement(str(i), float(x[i]), float(y[i]), float(heading[i]), float(speed[i]), 5.0, 1.8)
                    for i in range(n)]
        cars = np.zeros((n, 6))
        cars[:, pm.X], cars[:, pm.Y] = x, y
        cars[:, pm.VX], cars[:, pm.VY] = speed * np.cos(heading), speed * np.sin(heading)
        model = one_car_model._replace(ego_width=0.0, car_table=np.zeros((n, 3)))
        expected = min(time_to_line(ego, m) for m in measured)
        got = pm.min_time_to_line(model, ego.x, ego.y, ego.heading, cars)
        assert got == pytest.approx(expected, rel=1e-9)
        finite += math.isfinite(expected)
    assert 100 < finite < 450


def test_path_point_agrees_with_the_path(left: EgoPath, one_car_model: pm.Model) -> None:
    """model.path_point against EgoPath.pose along the path (beyond its ends the path clamps and
    the kernel continues straight)."""
    for s in np.random.default_rng(5).uniform(left.s[0], left.s[-1], 500):
        np.testing.assert_allclose(pm.path_point(one_car_model.path, s), left.pose(s), atol=1e-9)


def test_body_table_agrees_with_the_path(left: EgoPath) -> None:
    """traffic.ego_pose (the compiled lookup of the ego's body on a 0.1 m grid) against EgoPath.body."""
    config = EpisodeConfig(policy="pomcpow")
    belief = Belief(0.0, ego_at(left), (car_track("c", -20.0, "east", 10.0),))
    scene = traffic.scene_of(belief, left, config)
    length = belief.ego.length
    for s in np.random.default_rng(6).uniform(left.s[0] + length, left.s[-1], 500):
        x, y, c, sn = traffic.ego_pose(scene, s, traffic.BODY_X)
        bx, by, bh = left.body(s, length)
        np.testing.assert_allclose((x, y), (bx, by), atol=2e-3)
        assert abs(math.remainder(math.atan2(sn, c) - bh, 2 * math.pi)) < 1e-3
