"""An occluded junction in the viewer: the obstacles (static, filled), and at every measurement the
region the sensor could see (outline and a light fan from the sensor), the cars it could not see
(dark outlines), and the hidden-car hypotheses (phantoms, violet, apart from the tracked cars)."""

from __future__ import annotations

import numpy as np
import rerun as rr

from intersect.episode import StepRecord
from intersect.occlusion import Obstacle
from recordings.rerun.blueprint import WORLD
from recordings.rerun.buffer import Batches, send_shapes
from recordings.rerun.shapes import box_strips

OBSTACLE_COLOUR = {"building": (110, 110, 125, 255), "parked": (80, 100, 150, 255)}
HATCH = 0.5  # m: half the spacing of the segments that fill an obstacle
REGION_COLOUR = (255, 230, 90, 255)
FAN_COLOUR = (255, 230, 90, 22)
FAN_EVERY = 6  # one fan line per this many polygon corners
HIDDEN_COLOUR = (70, 70, 70, 255)
PHANTOM_COLOUR = (170, 90, 255, 255)


def obstacle_fill(ob: Obstacle) -> np.ndarray:
    """(n, 2, 2) segments across an axis-aligned obstacle, 2 HATCH apart: drawn with radius HATCH
    they fill it (Rerun's 2D primitives do not fill polygons)."""
    xs, ys = [c[0] for c in ob.corners], [c[1] for c in ob.corners]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    at = np.arange(x0 + HATCH, x1 - HATCH + 1e-9, 2 * HATCH) if x1 - x0 > 2 * HATCH else np.array([(x0 + x1) / 2])
    low, high = min(y0 + HATCH, (y0 + y1) / 2), max(y1 - HATCH, (y0 + y1) / 2)
    return np.stack([np.stack([at, np.full_like(at, low)], -1), np.stack([at, np.full_like(at, high)], -1)], axis=1)


def log_obstacles(rec: rr.RecordingStream, obstacles: tuple[Obstacle, ...]) -> None:
    if not obstacles:
        return
    outlines = [np.vstack([ob.corners, ob.corners[:1]]) for ob in obstacles]
    rec.log(f"{WORLD}/obstacles/outline", rr.LineStrips2D(
        outlines, colors=[OBSTACLE_COLOUR[ob.kind] for ob in obstacles], radii=[0.15],
        labels=[ob.id for ob in obstacles], draw_order=3.0), static=True)
    fills = [obstacle_fill(ob) for ob in obstacles]
    colours = np.concatenate([np.tile(np.array(OBSTACLE_COLOUR[ob.kind], np.uint8), (len(f), 1))
                              for ob, f in zip(obstacles, fills, strict=True)])
    colours[:, 3] = 170
    rec.log(f"{WORLD}/obstacles/fill", rr.LineStrips2D(np.concatenate(fills), colors=colours, radii=[HATCH],
                                                       draw_order=2.5), static=True)


def send_visibility(rec: rr.RecordingStream, records: list[StepRecord]) -> None:
    """Per measurement: the region in sight, the hidden cars, the phantoms."""
    region, hidden, phantoms = Batches(), Batches(), Batches()
    for r in records:
        v = r.observation.visibility if r.observation is not None else None
        if v is None:
            continue
        step, t = r.truth.step, r.truth.t
        outline = np.vstack([v.polygon, v.polygon[:1]])[None]
        sensor = np.asarray(v.sensor, float)
        fan = np.stack([np.broadcast_to(sensor, v.polygon[::FAN_EVERY].shape), v.polygon[::FAN_EVERY]], axis=1)
        strips = [outline[0], *fan]
        region.add(step, t, strips=strips, colors=[REGION_COLOUR] + [FAN_COLOUR] * len(fan))
        out_of_sight = set(v.hidden)
        cars = [c for c in r.truth.cars if c.id in out_of_sight]
        boxes = np.array([(c.x, c.y, c.heading, c.length, c.width) for c in cars], float).reshape(-1, 5)
        hidden.add(step, t, strips=list(box_strips(boxes)), labels=[f"{c.id} (hidden)" for c in cars])
        phantoms.add(step, t, positions=np.array([(p.x, p.y) for p in v.phantoms], float).reshape(-1, 2),
                     labels=["phantom"] * len(v.phantoms))
    if not region.steps:
        return
    send_shapes(rec, f"{WORLD}/visibility/region", rr.LineStrips2D, region, 0.06, 0.8)
    hidden.values["colors"] = [[HIDDEN_COLOUR] * n for n in hidden.lengths]
    send_shapes(rec, f"{WORLD}/visibility/hidden", rr.LineStrips2D, hidden, 0.2, 9.2)
    phantoms.values["colors"] = [[PHANTOM_COLOUR] * n for n in phantoms.lengths]
    send_shapes(rec, f"{WORLD}/visibility/phantoms", rr.Points2D, phantoms, 0.8, 8.8)
