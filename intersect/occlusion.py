"""Static occluders at the junction, drawn per episode from a distribution (Bouton et al., ICRA 2018,
`ObstacleDistribution`): a building at each corner of the minor road, present with some
probability, its width, depth and set-back drawn; optionally parked cars in bays along the near
kerb of the main road. Each obstacle is a convex polygon in the junction's frame (x east, y north).

The main road's kerbs lie at y = +-lane_width, the minor road's at x = +-lane_width. The corners
that hide the main road from the ego are the two south ones; the far side's building (north of the
main road) hides nothing the ego needs and is there for the picture of a street (docs/occlusion.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from intersect.config import EpisodeConfig


@dataclass(frozen=True)
class ObstacleDistribution:
    """The distribution static occluders are drawn from, per episode (as ObstacleDistribution of
    Bouton et al., ICRA 2018): a preset's, not config keys (`world.occlusion` names the preset).
    Distances are from the kerb of the road they face; each (low, high) pair is the interval a
    quantity is drawn from uniformly, per building."""

    building_prob: float = 0.75  # probability a building stands at each corner
    # m: along the main road; along the minor road; set back from the main road's kerb, and the minor road's
    building_width: tuple[float, float] = (5.0, 20.0)
    building_depth: tuple[float, float] = (10.0, 20.0)
    setback_main: tuple[float, float] = (0.0, 0.0)
    setback_minor: tuple[float, float] = (0.0, 15.0)
    # ICRA 2018's widths: fractions of building_width's high end, drawn uniformly, each building centred
    # in its corner's space (set-back from the minor road = its share of the space left); empty: uniform
    width_fractions: tuple[float, ...] = ()
    far_side: bool = False  # a building across the main road too (it hides nothing the ego needs)
    parked_prob: float = 0.0  # probability each parking bay along the near kerb holds a car
    # m from the junction centre to the first bay's start and to the last bay's end
    parked_bays: tuple[float, float] = (8.0, 40.0)
    vehicles_occlude: bool = False  # the other cars' bodies hide what is behind them from the sensor


# A typical urban corner: buildings at both corners behind a 2-4 m pavement, the far side built up,
# and half the parking bays along the near kerb taken (from 8 m out: no parking at the corner).
URBAN = ObstacleDistribution(building_prob=1.0, building_width=(15.0, 40.0), building_depth=(15.0, 30.0),
                        setback_main=(2.5, 4.0), setback_minor=(2.0, 4.0), far_side=True,
                        parked_prob=0.5, parked_bays=(8.0, 50.0))
# ICRA 2018 (AutomotivePOMDPs.jl, src/envs/obstacles.jl): each corner's obstacle present with
# probability 0.75, reaching the main road's kerb, its width one of 1, 3/4, 1/2, 1/4 of the
# corner's space and centred in it (so a narrower one stands further from the minor road).
ICRA2018 = ObstacleDistribution(building_prob=0.75, building_width=(20.0, 20.0), building_depth=(15.0, 15.0),
                           setback_main=(0.0, 0.0), setback_minor=(0.0, 0.0), far_side=True,
                           width_fractions=(1.0, 0.75, 0.5, 0.25))
# The urban corner (the same draws, so the same obstacles for the same seed) with traffic on the
# road: every other car's body hides what stands behind it.
URBAN_TRAFFIC = dataclasses.replace(URBAN, vehicles_occlude=True)
PRESETS: dict[str, ObstacleDistribution] = {"icra2018": ICRA2018, "urban": URBAN, "urban_traffic": URBAN_TRAFFIC}
BAY_LENGTH = 6.0  # m per parking bay
PARKED_LENGTH, PARKED_WIDTH = 4.5, 1.8
KERB_GAP = 0.2  # m between the kerb and a parked car


@dataclass(frozen=True)
class Obstacle:
    """One static occluder: `kind` "building" or "parked", a convex polygon (counter-clockwise)."""

    id: str
    kind: str
    corners: tuple[tuple[float, float], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "corners": [list(c) for c in self.corners]}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Obstacle:
        return Obstacle(d["id"], d["kind"], tuple((float(x), float(y)) for x, y in d["corners"]))


def occlusion_model(config: EpisodeConfig) -> ObstacleDistribution | None:
    """The distribution this episode's obstacles come from; None on the open junction."""
    return PRESETS.get(config.world.occlusion)


def scene_of(preset: str) -> str:
    """The preset whose obstacles this one's are (the same distribution, so the same draws for the
    same seed): a variant that changes only what hides what from the sensor (`vehicles_occlude`)
    shares its scene; runs of the two are on the same junction and the same traffic."""
    model = PRESETS.get(preset)
    if model is None or not model.vehicles_occlude:
        return preset
    scene = dataclasses.replace(model, vehicles_occlude=False)
    return next((name for name, other in PRESETS.items() if other == scene), preset)


def box(x0: float, y0: float, x1: float, y1: float) -> tuple[tuple[float, float], ...]:
    """The axis-aligned rectangle between two corners, counter-clockwise."""
    lo_x, hi_x, lo_y, hi_y = float(min(x0, x1)), float(max(x0, x1)), float(min(y0, y1)), float(max(y0, y1))
    return ((lo_x, lo_y), (hi_x, lo_y), (hi_x, hi_y), (lo_x, hi_y))


def _width_and_setback(model: ObstacleDistribution, rng: np.random.Generator) -> tuple[float, float]:
    """A building's width along the main road and its set-back from the minor road's kerb."""
    if model.width_fractions:
        widest = model.building_width[1]
        width = widest * float(rng.choice(model.width_fractions))
        return width, model.setback_minor[0] + 0.5 * (widest - width)
    return float(rng.uniform(*model.building_width)), float(rng.uniform(*model.setback_minor))


def _building(side: float, kerb: float, model: ObstacleDistribution, rng: np.random.Generator) -> tuple:
    """A corner building's polygon: `side` -1 west, +1 east of the minor road."""
    width, setback_minor = _width_and_setback(model, rng)
    depth = float(rng.uniform(*model.building_depth))
    setback_main = float(rng.uniform(*model.setback_main))
    inner = side * (kerb + setback_minor)
    top = -(kerb + setback_main)
    return box(inner, top, inner + side * width, top - depth)


def _far_side(kerb: float, model: ObstacleDistribution, rng: np.random.Generator) -> tuple:
    width = float(rng.uniform(*model.building_width))
    depth = float(rng.uniform(*model.building_depth))
    near = kerb + float(rng.uniform(*model.setback_main))
    return box(-width, near, width, near + depth)


def _parked(kerb: float, model: ObstacleDistribution, rng: np.random.Generator) -> list[Obstacle]:
    """Cars in the bays along the south kerb, west and east of the minor road."""
    out = []
    start, end = model.parked_bays
    bays = int((end - start) // BAY_LENGTH)
    y_in, y_out = -(kerb + KERB_GAP), -(kerb + KERB_GAP + PARKED_WIDTH)
    for side, name in ((-1.0, "w"), (1.0, "e")):
        taken = rng.random(bays) < model.parked_prob
        for bay in np.flatnonzero(taken):
            near = start + bay * BAY_LENGTH + 0.5 * (BAY_LENGTH - PARKED_LENGTH)
            out.append(Obstacle(f"parked_{name}{bay}", "parked",
                                box(side * near, y_in, side * (near + PARKED_LENGTH), y_out)))
    return out


def draw_obstacles(model: ObstacleDistribution, lane_width: float, rng: np.random.Generator) -> tuple[Obstacle, ...]:
    """This episode's obstacles: the same draws in the same order for the same stream."""
    present = rng.random(3) < model.building_prob  # south-west, south-east, far side
    out = []
    for side, name, here in ((-1.0, "building_sw", present[0]), (1.0, "building_se", present[1])):
        corners = _building(side, lane_width, model, rng)  # drawn whether or not present: streams stay aligned
        if here:
            out.append(Obstacle(name, "building", corners))
    far = _far_side(lane_width, model, rng)
    if model.far_side and present[2]:
        out.append(Obstacle("building_n", "building", far))
    if model.parked_prob > 0:
        out.extend(_parked(lane_width, model, rng))
    return tuple(out)


def episode_obstacles(config: EpisodeConfig, obstacle_seed: int) -> tuple[Obstacle, ...]:
    model = occlusion_model(config)
    if model is None:
        return ()
    return draw_obstacles(model, config.world.lane_width, np.random.default_rng(obstacle_seed))


def edges(obstacles: tuple[Obstacle, ...]) -> np.ndarray:
    """Every obstacle's edges as (M, 2, 2): [edge, end, xy]."""
    if not obstacles:
        return np.empty((0, 2, 2))
    out = []
    for ob in obstacles:
        c = np.asarray(ob.corners, float)
        out.append(np.stack([c, np.roll(c, -1, axis=0)], axis=1))
    return np.concatenate(out)
