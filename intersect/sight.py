"""Line of sight on an occluded junction: what the ego's sensor, at its front bumper, can see.

A point is in sight when the segment from the sensor to it crosses no obstacle edge (a proper
crossing: a line grazing a corner still sees past it). The test is vectorised numpy over every
(point, edge) pair by the signs of four cross products; the visibility polygon is the sensor's rays
cut at their nearest edge, cast on a uniform fan and on both sides of every obstacle corner, so
the polygon's corners are where the obstacles' are. A car is seen when any of its centre and four
corners is in sight (AutomotivePOMDPs.jl's `is_observable_fixed` casts to the centre only).

The belief's complement: along each main-road lane the stretch in range but out of sight may
hold cars nobody has seen, at the traffic's density (the birth model): per lane, a Poisson number
of hidden cars, uniform over the stretch, at drawn desired speeds (docs/occlusion.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import rectangle_corners
from intersect.occlusion import Obstacle, edges, occlusion_model
from intersect.state import Belief, CarState, EgoState, Phantom, Track, Visibility, WorldState

LANE_STEP = 1.0  # m between the sample points of a lane's sight line
RAYS = 180  # of the recorded visibility polygon's uniform fan (beside the rays past each obstacle corner)
ANGLE_EPS = 1e-4  # rad either side of an obstacle corner


def cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    return ax * by - ay * bx


def blocked_pairs(origin: np.ndarray, targets: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(N, M): whether the sight line origin -> targets[n] properly crosses segments[m]."""
    if len(segments) == 0 or len(targets) == 0:
        return np.zeros((len(targets), len(segments)), bool)
    px, py = origin
    tx, ty = targets[:, 0, None], targets[:, 1, None]
    ax, ay = segments[None, :, 0, 0], segments[None, :, 0, 1]
    bx, by = segments[None, :, 1, 0], segments[None, :, 1, 1]
    d1 = cross(bx - ax, by - ay, px - ax, py - ay)
    d2 = cross(bx - ax, by - ay, tx - ax, ty - ay)
    d3 = cross(tx - px, ty - py, ax - px, ay - py)
    d4 = cross(tx - px, ty - py, bx - px, by - py)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def blocked(origin: np.ndarray, targets: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(N,): whether any segment hides targets[n] from origin."""
    return blocked_pairs(origin, targets, segments).any(axis=1)


def ray_reach(origin: np.ndarray, angles: np.ndarray, segments: np.ndarray, reach: float) -> np.ndarray:
    """(K,): how far each ray from origin goes before an edge stops it, at most `reach`."""
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    if len(segments) == 0:
        return np.full(len(angles), reach)
    ax, ay = segments[None, :, 0, 0] - origin[0], segments[None, :, 0, 1] - origin[1]
    ex, ey = segments[None, :, 1, 0] - segments[None, :, 0, 0], segments[None, :, 1, 1] - segments[None, :, 0, 1]
    denom = cross(dx, dy, ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(ax, ay, ex, ey) / denom
        u = cross(ax, ay, dx, dy) / denom
    hit = (np.abs(denom) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
    return np.minimum(np.where(hit, t, np.inf).min(axis=1), reach)


def visibility_polygon(origin: np.ndarray, segments: np.ndarray, reach: float, rays: int) -> np.ndarray:
    """(K, 2): the region in sight, as the end points of rays in angle order."""
    fan = np.linspace(-math.pi, math.pi, rays, endpoint=False)
    if len(segments):
        corners = segments[:, 0, :] - origin
        at = np.arctan2(corners[:, 1], corners[:, 0])
        fan = np.concatenate([fan, at - ANGLE_EPS, at + ANGLE_EPS])
    fan = np.sort(np.mod(fan + math.pi, 2 * math.pi) - math.pi)
    r = ray_reach(origin, fan, segments, reach)
    return np.stack([origin[0] + r * np.cos(fan), origin[1] + r * np.sin(fan)], axis=1)


def sensor_point(ego: EgoState) -> np.ndarray:
    """The sensor sits at the middle of the ego's front bumper."""
    return np.array([ego.x + 0.5 * ego.length * math.cos(ego.heading),
                     ego.y + 0.5 * ego.length * math.sin(ego.heading)])


def car_points(car: CarState) -> np.ndarray:
    """(5, 2): a car's centre and its four corners, the points a sight line may reach."""
    corners = np.asarray(rectangle_corners(car.x, car.y, car.heading, car.length, car.width), float)
    return np.vstack([[car.x, car.y], corners])


def car_edges(car: CarState) -> np.ndarray:
    """(4, 2, 2): a car body's edges, as `edges` gives an obstacle's."""
    c = np.asarray(rectangle_corners(car.x, car.y, car.heading, car.length, car.width), float)
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


def body_edges(cars: tuple[CarState, ...]) -> np.ndarray:
    """Every car body's edges as (4N, 2, 2)."""
    return np.concatenate([car_edges(c) for c in cars]) if cars else np.empty((0, 2, 2))


def seen_mask(origin: np.ndarray, cars: tuple[CarState, ...], segments: np.ndarray,
              occluding: tuple[CarState, ...] = ()) -> np.ndarray:
    """(N,): whether a sight line reaches any of each car's five points past every obstacle and past
    the body of every `occluding` car other than itself."""
    if not cars:
        return np.zeros(0, bool)
    points = np.concatenate([car_points(c) for c in cars])  # (5N, 2)
    hidden = blocked(origin, points, segments)
    if occluding:
        pairs = blocked_pairs(origin, points, body_edges(occluding))  # (5N, 4M)
        target = np.repeat([c.id for c in cars], 5)[:, None]
        body = np.repeat([c.id for c in occluding], 4)[None, :]
        hidden |= (pairs & (target != body)).any(axis=1)
    return (~hidden).reshape(len(cars), 5).any(axis=1)


@dataclass(frozen=True)
class Lane:
    """A main-road lane's sight line: sample points from the junction centre out towards where its
    traffic comes from, and the direction that traffic drives."""

    name: str
    distances: np.ndarray  # (S,) m from the junction centre
    points: np.ndarray  # (S, 2)
    heading: float


def main_lanes(lane_width: float, reach: float) -> tuple[Lane, ...]:
    """Eastbound traffic comes from the west on y = -w/2, westbound from the east on y = +w/2."""
    d = np.arange(0.5 * LANE_STEP, reach, LANE_STEP)
    west = np.stack([-d, np.full_like(d, -0.5 * lane_width)], axis=1)
    east = np.stack([d, np.full_like(d, 0.5 * lane_width)], axis=1)
    return (Lane("eastbound", d, west, 0.0), Lane("westbound", d, east, math.pi))


def occluded_stretches(distances: np.ndarray, out: np.ndarray) -> tuple[tuple[float, float], ...]:
    """The runs of out-of-sight sample points as (from, to) m from the junction centre, each
    sample standing for the metre around it."""
    if not out.any():
        return ()
    flags = np.concatenate([[False], out, [False]]).astype(np.int8)
    starts = np.flatnonzero(np.diff(flags) == 1)
    ends = np.flatnonzero(np.diff(flags) == -1) - 1
    half = 0.5 * LANE_STEP
    return tuple((float(distances[a] - half), float(distances[b] + half)) for a, b in zip(starts, ends, strict=True))


PHANTOM_COV = np.diag([1.0, 1.0, 0.25, 1.0, 1.0, 0.25])  # a hypothesis's spread, as a fresh track's


def edge_phantoms(visibility: Visibility, lane_width: float, speed: float) -> tuple[Phantom, ...]:
    """A car at each lane's occlusion edge, driving towards the junction at `speed`."""
    out = []
    for lane, edge in sorted(visibility.occlusion_edge.items()):
        if edge is None:
            continue
        if lane == "eastbound":
            out.append(Phantom(lane, -edge, -0.5 * lane_width, 0.0, speed))
        else:
            out.append(Phantom(lane, edge, 0.5 * lane_width, math.pi, speed))
    return tuple(out)


def with_phantoms(belief: Belief, phantoms: tuple[Phantom, ...], length: float, width: float) -> Belief:
    """The belief with each hidden-car hypothesis as one more (constant-velocity) track."""
    tracks = tuple(Track(f"phantom:{p.lane}:{k}", np.array([p.x, p.speed * math.cos(p.heading), 0.0, p.y,
                                                            p.speed * math.sin(p.heading), 0.0]),
                         PHANTOM_COV.copy(), np.array([1.0, 0.0]), p.heading, length, width)
                   for k, p in enumerate(phantoms))
    return Belief(belief.t, belief.ego, belief.tracks + tracks)


def imagined_belief(belief: Belief, visibility: Visibility | None, config: EpisodeConfig) -> Belief:
    """What a planner plans over on an occluded junction: the belief and the configured phantoms
    ("births", and "particles" for a planner whose particles cannot hold their own: this
    decision's draw)."""
    mode = config.occlusion.planner_phantoms
    if visibility is None or mode == "none":
        return belief
    world = config.world
    phantoms = (edge_phantoms(visibility, world.lane_width, world.speed_limit) if mode == "edge"
                else visibility.phantoms)
    return with_phantoms(belief, phantoms, world.idm.length, world.idm.width)


def birth_rate(config: EpisodeConfig) -> float:
    """Hidden cars per metre of lane: the flow per lane (density / 2 per second) over its speed."""
    world = config.world
    return 0.5 * world.density / (world.speed_limit * world.idm.speed_factor)


class LineOfSight:
    """One episode's sight: its obstacles (and, where the preset says so, the other cars' bodies),
    what they hide at each measurement, and the hidden-car hypotheses over what they hide (drawn
    from the episode's phantom stream)."""

    def __init__(self, config: EpisodeConfig, obstacles: tuple[Obstacle, ...], rng: np.random.Generator) -> None:
        self.phantoms = config.occlusion.phantoms
        model = occlusion_model(config)
        self.vehicles_occlude = model is not None and model.vehicles_occlude
        self.obstacles = obstacles
        self.segments = edges(obstacles)
        self.reach = config.sensor.range
        self.lanes = main_lanes(config.world.lane_width, config.sensor.range)
        self.rate = birth_rate(config)
        self.speed = config.world.speed_limit * config.world.idm.speed_factor
        self.speed_dev = config.world.idm.speed_dev * self.speed
        self.rng = rng

    def blocking(self, state: WorldState) -> np.ndarray:
        """The edges that block sight now: the obstacles', and the cars' bodies where they occlude."""
        if not (self.vehicles_occlude and state.cars):
            return self.segments
        return np.concatenate([self.segments, body_edges(state.cars)])

    def look(self, state: WorldState, in_range: tuple[CarState, ...]) -> Visibility:
        origin = sensor_point(state.ego)
        occluding = state.cars if self.vehicles_occlude else ()
        seen = seen_mask(origin, in_range, self.segments, occluding)
        blocking = self.blocking(state)
        visible, occluded, edge, stretches, phantoms = {}, {}, {}, {}, []
        for lane in self.lanes:
            out = blocked(origin, lane.points, blocking)
            first = int(np.argmax(out)) if out.any() else None
            visible[lane.name] = float(lane.distances[first] - 0.5 * LANE_STEP) if first is not None else self.reach
            occluded[lane.name] = float(out.sum() * LANE_STEP)
            edge[lane.name] = visible[lane.name] if first is not None else None
            stretches[lane.name] = occluded_stretches(lane.distances, out)
            phantoms.extend(self._births(lane, out))
        return Visibility(
            sensor=(float(origin[0]), float(origin[1])),
            polygon=visibility_polygon(origin, blocking, self.reach, RAYS),
            seen=tuple(c.id for c, s in zip(in_range, seen, strict=True) if s),
            hidden=tuple(c.id for c, s in zip(in_range, seen, strict=True) if not s),
            visible_distance=visible, occluded_length=occluded, occlusion_edge=edge, phantoms=tuple(phantoms),
            stretches=stretches, occluders=self.segments)  # the static ones: the planner's sight test

    def _births(self, lane: Lane, out: np.ndarray) -> list[Phantom]:
        """Hidden cars on the lane's out-of-sight samples: Poisson(rate x length) of them (at most
        `phantoms`), each uniform within a sample's metre, at a desired speed drawn as SUMO's are."""
        count = min(int(self.rng.poisson(self.rate * out.sum() * LANE_STEP)), self.phantoms)
        if count == 0:
            return []
        where = self.rng.choice(np.flatnonzero(out), size=count)
        offset = self.rng.uniform(-0.5, 0.5, count) * LANE_STEP
        speeds = np.maximum(self.rng.normal(self.speed, self.speed_dev, count), 0.0)
        direction = np.array([math.cos(lane.heading), math.sin(lane.heading)])
        out_phantoms = []
        for i, off, v in zip(where, offset, speeds, strict=True):
            x, y = lane.points[i] - off * direction
            out_phantoms.append(Phantom(lane.name, float(x), float(y), lane.heading, float(v)))
        return out_phantoms
