"""Every compiled planner kernel that has a numpy twin gives the twin's answer on random inputs."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numba import njit

from intersect import belief as imm
from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath, corner_arrays, rectangle_corners
from intersect.kinematics import boxes_overlap
from intersect.measures import CLOSING_EPS
from intersect.planner import model as pm
from intersect.planner import traffic
from intersect.planner.rng import seeded
from intersect.planner.synthetic import car_track, ego_at, six_track_belief, turn_path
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


def test_compiled_overlap_agrees_with_the_corner_test(one_car_model: pm.Model) -> None:
    """The whole ego_collides (bounding-circle shortcut included) against the separating-axis test
    on the rectangles' corners (quads_overlap_many, numpy)."""
    rng = np.random.default_rng(0)
    outcomes = []
    for _ in range(3000):
        x, y, h1, l1, w1 = random_box(rng, 0.0)  # the ego at the origin
        cx, cy, h2, l2, w2 = random_box(rng, 4.0)
        expected = bool(quads_overlap_many(rectangle_corners(x, y, h1, l1, w1)[None],
                                           rectangle_corners(cx, cy, h2, l2, w2)[None])[0])
        model = one_car_model._replace(ego_length=l1, ego_width=w1, ego_reach=0.5 * math.hypot(l1, w1),
                                       car_table=pm.car_table_of(np.array([[h2, l2, w2]])))
        ego = pm.EgoPose(0.0, 0.0, 0.0, 1.0, 0.0, x, y, math.cos(h1), math.sin(h1))
        cars = np.array([[cx, 0.0, 0.0, cy, 0.0, 0.0]])
        assert pm.ego_collides(model, ego, cars) == expected
        outcomes.append(expected)
    assert 0.2 < np.mean(outcomes) < 0.8  # both answers are exercised


def test_closed_form_box_overlap_agrees_with_the_corner_test() -> None:
    rng = np.random.default_rng(7)
    outcomes = []
    for _ in range(2000):
        a, b = random_box(rng, 3.0), random_box(rng, 3.0)
        expected = bool(quads_overlap_many(rectangle_corners(*a)[None], rectangle_corners(*b)[None])[0])
        got = boxes_overlap((a[0], a[1], math.cos(a[2]), math.sin(a[2]), a[3], a[4]),
                                    (b[0], b[1], math.cos(b[2]), math.sin(b[2]), b[3], b[4]))
        assert got == expected
        outcomes.append(expected)
    assert 0.2 < np.mean(outcomes) < 0.8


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
        model = one_car_model._replace(ego_width=0.0, car_table=np.zeros((n, 6)))
        expected = min(time_to_line(ego, m) for m in measured)
        got = pm.min_time_to_line(model, ego.x, ego.y, math.cos(ego.heading), math.sin(ego.heading), cars)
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


# ----------------------------------------------------------------------------------------------
# The imagined cars' step and the whole rollout against the model as first written: a full 6x6
# noise factor with six normals per car and step (numpy's generator), checked statistically.
# ----------------------------------------------------------------------------------------------


def dense_noise_factors(config: EpisodeConfig, headings: np.ndarray) -> np.ndarray:
    """(n, 2, 6, 6) per car and model: kron(T, I3) L, L L^T = the belief's Q, T = R diag(1, 0) R^T
    (how the model drew the noise before its low-rank draw)."""
    _, q_cv, _, q_ca = imm.transition_matrices(config.planner.period, config.belief)
    out = np.empty((headings.shape[0], 2, 6, 6))
    for i, h in enumerate(headings):
        rotation = np.array([[math.cos(h), -math.sin(h)], [math.sin(h), math.cos(h)]])
        t6 = np.kron(rotation @ np.diag([1.0, 0.0]) @ rotation.T, np.eye(3))
        for m, q in enumerate((q_cv, q_ca)):
            out[i, m] = t6 @ pm.psd_factor(q)
    return out


@njit
def one_step_samples(model: pm.Model, state: np.ndarray, car_model: int, count: int, seed: int) -> np.ndarray:
    rng = seeded(seed)
    out = np.empty((count, 6))
    cars, models = np.empty((1, 6)), np.empty(1, dtype=np.int64)
    for k in range(count):
        cars[0] = state
        models[0] = car_model
        rng = pm.step_cars(model, cars, models, rng)
        out[k] = cars[0]
    return out


def test_one_step_of_an_imagined_car_has_the_belief_models_mean_and_covariance() -> None:
    """step_cars (low-rank draws, per-axis kinematics) from a fixed state, no switching: mean F x
    and covariance T Q T^T, for a CV and a CA car on a diagonal heading."""
    config = EpisodeConfig(policy="pomcp")
    config = replace(config, belief=replace(config.belief, p_stay=1.0))
    heading = 0.7
    track = replace(car_track("c", -20.0, "east", 10.0), heading=heading)
    belief = Belief(0.0, ego_at(turn_path("right")), (track,))
    model = pm.model_of(belief, turn_path("right"), config)
    f_cv, _, f_ca, _ = imm.transition_matrices(config.planner.period, config.belief)
    factor = dense_noise_factors(config, np.array([heading]))[0]
    state = np.array([-20.0, 8.0, 1.5, 3.0, 6.0, -1.0])
    count = 200_000
    for m, f in ((pm.CV, f_cv), (pm.CA, f_ca)):
        samples = one_step_samples(model, state, m, count, 3 + m)
        covariance = factor[m] @ factor[m].T
        sd = np.sqrt(np.diag(covariance))
        live = sd > 0
        np.testing.assert_allclose(samples[:, ~live], np.broadcast_to((f @ state)[~live], (count, (~live).sum())),
                                   atol=1e-12)  # CV's acceleration: exactly zero
        z = (samples.mean(axis=0) - f @ state)[live] / (sd[live] / math.sqrt(count))
        assert np.abs(z).max() < 5.0, z
        observed = np.cov(samples[:, live].T)
        expected = covariance[np.ix_(live, live)]
        se = np.sqrt((np.outer(np.diag(expected), np.diag(expected)) + expected**2) / count)
        assert np.abs((observed - expected) / se).max() < 5.0


def path_points(path: EgoPath, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """model.path_point for many s: along the path, straight on beyond either end."""
    heading = np.unwrap(path.heading)
    x, y, h = np.interp(s, path.s, path.x), np.interp(s, path.s, path.y), np.interp(s, path.s, heading)
    for end, beyond in ((0, s < path.s[0]), (-1, s > path.s[-1])):
        d = s - path.s[end]
        x = np.where(beyond, path.x[end] + d * math.cos(heading[end]), x)
        y = np.where(beyond, path.y[end] + d * math.sin(heading[end]), y)
        h = np.where(beyond, heading[end], h)
    return x, y, h


def ego_steps(s: np.ndarray, v: np.ndarray, accel: np.ndarray, dt: float,
              v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """model.step_ego for many egos: Eq. (1), split where the speed reaches 0 or v_max."""
    v = np.clip(v, 0.0, v_max)
    v_next = v + accel * dt
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(v_next < 0.0, -v / accel, 0.0)
        t_cap = np.where((v_next > v_max) & (accel > 0.0), (v_max - v) / accel, 0.0)
    stopped = (s + v * t_stop + 0.5 * accel * t_stop**2, np.zeros_like(v))
    capped = (s + v * t_cap + 0.5 * accel * t_cap**2 + v_max * (dt - t_cap), np.full_like(v, v_max))
    free = (s + v * dt + 0.5 * accel * dt * dt, v_next)
    return tuple(np.where(v_next < 0.0, stop, np.where(v_next > v_max, cap, go))  # type: ignore[return-value]
                 for stop, cap, go in zip(stopped, capped, free, strict=True))


def test_ego_steps_agree_with_step_ego() -> None:
    rng = np.random.default_rng(2)
    s, v, a = rng.uniform(-5, 20, 2000), rng.uniform(-1, 15, 2000), rng.choice([-4.0, -2.0, 0.0, 2.0], 2000)
    got = ego_steps(s, v, a, 0.25, 13.88)
    expected = np.array([pm.step_ego(*args, 0.25, 13.88) for args in zip(s, v, a, strict=True)]).T
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-12)


def quads_overlap_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The separating-axis test on the corners of pairs of quadrilaterals (P, 4, 2): each edge's
    normal, both polygons projected on it."""
    separated = np.zeros(a.shape[0], dtype=bool)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=1) - poly
        normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
        pa, pb = np.einsum("pkd,pmd->pkm", a, normals), np.einsum("pkd,pmd->pkm", b, normals)
        separated |= np.any((pa.max(axis=1) < pb.min(axis=1)) | (pb.max(axis=1) < pa.min(axis=1)), axis=1)
    return ~separated


def twin_returns(belief: Belief, path: EgoPath, config: EpisodeConfig, count: int, seed: int) -> np.ndarray:
    """Returns of `count` TTC-rule rollouts of the planner's model (docs/planner.md) from fresh
    belief samples, in numpy and as the model was first drawn: six normals per car and step
    through the dense noise factor."""
    gen = np.random.default_rng(seed)
    p, reward, ego = config.planner, config.reward, belief.ego
    dt, v_max = p.period, config.world.speed_limit
    f_cv, _, f_ca, _ = imm.transition_matrices(dt, config.belief)
    transition = np.stack([f_cv, f_ca])
    stay = np.diag(imm.switching_matrix(dt, config.belief))
    tracks = belief.tracks
    n = len(tracks)
    headings = np.array([t.heading for t in tracks])
    lengths, widths = np.array([t.length for t in tracks]), np.array([t.width for t in tracks])
    noise = dense_noise_factors(config, headings)
    factors = np.stack([pm.psd_factor(t.cov) for t in tracks])
    cars = np.stack([t.mean for t in tracks]) + np.einsum("nrc,knc->knr", factors, gen.standard_normal((count, n, 6)))
    models = np.where(gen.random((count, n)) < np.array([t.mu[0] for t in tracks]), pm.CV, pm.CA)
    accel, cost = np.asarray(config.actions, float), pm.action_costs(config)
    accelerate, hold, brake, strong = pm.rollout_action_indices(config.actions)
    s_goal = path.s_exit
    s, v = np.full(count, ego.s), np.full(count, ego.speed)
    total, weight, alive = np.zeros(count), np.ones(count), np.ones(count, dtype=bool)
    for _ in range(p.depth):
        fx, fy, fh = path_points(path, s)
        ux, uy = np.cos(fh)[:, None], np.sin(fh)[:, None]
        d = ux * (cars[..., pm.Y] - fy[:, None]) - uy * (cars[..., pm.X] - fx[:, None])
        lateral_speed = ux * cars[..., pm.VY] - uy * cars[..., pm.VX]
        gap = np.abs(d) - 0.5 * lengths - 0.5 * ego.width
        closing = np.where(d > 0, -lateral_speed, lateral_speed)
        with np.errstate(divide="ignore", invalid="ignore"):
            ttc = np.where(gap <= 0, 0.0, np.where(closing > CLOSING_EPS, gap / closing, np.inf)).min(axis=1)
        needed = v * v / (2.0 * np.maximum(path.s_entry - s, 0.1))
        a = np.where((s > 0.5 * (path.s_entry + path.s_exit)) | (ttc > config.ttc.threshold), accelerate,
                     np.where(v <= 1e-9, hold, np.where(needed <= -accel[brake], brake, strong)))
        s, v = ego_steps(s, v, accel[a], dt, v_max)
        switch = gen.random((count, n)) >= stay[models]
        models = np.where(switch, 1 - models, models)
        cars = (np.einsum("knrc,knc->knr", transition[models], cars)
                + np.einsum("knrc,knc->knr", noise[np.arange(n), models], gen.standard_normal((count, n, 6))))
        bx, by, _ = path_points(path, s - ego.length)
        fx, fy, _ = path_points(path, s)
        chord = np.hypot(fx - bx, fy - by)
        ex, ey = fx - 0.5 * ego.length * (fx - bx) / chord, fy - 0.5 * ego.length * (fy - by) / chord
        ego_boxes = corner_arrays(ex, ey, np.arctan2(fy - by, fx - bx), ego.length, ego.width)
        hit = np.zeros(count, dtype=bool)
        for i in range(n):
            boxes = corner_arrays(cars[:, i, pm.X], cars[:, i, pm.Y], headings[i], lengths[i], widths[i])
            hit |= quads_overlap_many(ego_boxes, boxes)
        crossed = ~hit & (s >= s_goal)
        step_reward = cost[a] + np.where(hit, reward.collision, 0.0) + np.where(crossed, reward.crossing, 0.0)
        total += np.where(alive, weight * step_reward, 0.0)
        alive &= ~(hit | crossed)
        weight *= p.discount
    return total


def merge_belief(path: EgoPath, s: float, speed: float) -> Belief:
    """Traffic at the right turn's conflict zone: an eastbound car the ego merges in front of."""
    return Belief(0.0, ego_at(path, s, speed), (
        car_track("e1", -10.0, "east", 8.0, mu_cv=0.5), car_track("e2", -40.0, "east", 12.0, mu_cv=0.3, accel=1.0),
        car_track("e3", 25.0, "east", 10.0), car_track("w1", 35.0, "west", 11.0, mu_cv=0.6),
        car_track("w2", 12.0, "west", 9.0, mu_cv=0.4, accel=-1.0), car_track("w3", -10.0, "west", 12.0)))


def left_belief(path: EgoPath) -> Belief:
    """The left-turning ego inside the junction, a westbound car 12 m from the centre."""
    return Belief(0.0, ego_at(path, 8.0, 4.0), (
        car_track("w1", 12.0, "west", 10.0, mu_cv=0.5), car_track("w2", 42.0, "west", 12.0, mu_cv=0.3, accel=1.0),
        car_track("e1", 20.0, "east", 10.0), car_track("e2", -45.0, "east", 11.0, mu_cv=0.6)))


ROLLOUT_CASES = {  # name: (turn, belief maker, config changes, shares of rollouts that collide / cross at least)
    "bench": ("right", lambda path, config: six_track_belief(path, config), {}, (0.0, 0.0)),
    "merge": ("right", lambda path, config: merge_belief(path, 3.0, 4.0), {}, (0.3, 0.3)),
    "braking inside": ("right", lambda path, config: merge_belief(path, 2.0, 3.0), {}, (0.02, 0.0)),
    "left turn": ("left", lambda path, config: left_belief(path), {}, (0.1, 0.5)),
}


@pytest.mark.parametrize("case", list(ROLLOUT_CASES))
def test_rollout_mean_return_matches_the_dense_six_normal_model(case: str) -> None:
    """bare_rollouts (the compiled model: low-rank noise, the planner's own generator) has the mean
    return of twin_returns within statistical error, on fixed beliefs that collide, cross and brake."""
    turn, make_belief, changes, (collide, cross) = ROLLOUT_CASES[case]
    config = EpisodeConfig(policy="pomcp", scenario=turn)
    path = turn_path(turn)
    belief = make_belief(path, config)
    count = 20_000
    twin = twin_returns(belief, path, config, count, seed=5)
    model, root = pm.model_of(belief, path, config), pm.root_belief_of(belief)
    compiled = pm.bare_rollouts(model, root, count, config.planner.depth, 9)
    se = math.sqrt(2.0) * twin.std(ddof=1) / math.sqrt(count)
    assert abs(compiled - twin.mean()) <= 4.0 * se + 1e-9, (compiled, twin.mean(), se)
    assert np.mean(twin < -1000) >= collide and np.mean(twin > 0) >= cross  # the case exercises what it names
