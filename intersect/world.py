"""The world the ego acts in: SUMO through libsumo, with IDM drivers unlike the planner's model.

libsumo holds one simulation per process, so a `SumoWorld` owns the process's simulation from
`__init__` to `close()`. The ego is a SUMO vehicle with speed mode 0, so SUMO applies exactly the
speed we command and the other drivers react to it; collisions are checked here on oriented
rectangles, not by SUMO (which ignores unregulated junctions and teleports on collision).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath, resample_polyline
from intersect.kinematics import boxes_overlap, centre_behind
from intersect.network import build_network, routes_xml, sumo_home
from intersect.occlusion import Obstacle
from intersect.state import CarState, EgoState, WorldState

EGO_ID = "ego"
OBSTACLE_COLORS = {"building": (150, 150, 160, 255), "parked": (90, 110, 160, 255)}
PATH_BACK = 20.0  # m of the approach lane kept on the path behind the stop line


def sumo_heading(angle_deg: float) -> float:
    """SUMO's angle (degrees clockwise from north) as radians counter-clockwise from east."""
    return math.atan2(math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg)))


def import_libsumo():
    """libsumo, imported quietly: on import it prints (to stdout, so into `--format json` output) a
    warning that pyarrow's version differs from the arrow it was built with; that only matters
    for SUMO's own parquet output, which this project never asks for."""
    os.environ.setdefault("SUMO_HOME", str(sumo_home()))
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo

    return libsumo


class SumoWorld:
    """One episode's SUMO simulation. `step(accel)` advances one SUMO step with the ego's command."""

    def __init__(self, config: EpisodeConfig, sumo_seed: int, obstacles: tuple[Obstacle, ...] = ()) -> None:
        self.config = config
        self.dt = config.world.step_length
        self.sumo = import_libsumo()
        self._tmp = tempfile.TemporaryDirectory(prefix="intersect-")
        routes = Path(self._tmp.name, "t.rou.xml")
        routes.write_text(routes_xml(config.world))
        net = build_network(config.world)
        self.sumo.start(["sumo", "-n", str(net), "-r", str(routes), "--step-length", str(self.dt),
                         "--seed", str(sumo_seed), "--no-step-log", "true", "--no-warnings", "true",
                         "--collision.action", "none", "--collision.check-junctions", "false",
                         "--time-to-teleport", "-1",
                         "--duration-log.disable", "true"])
        self._draw(obstacles)
        self._warm_up()
        self.path = self._insert_ego()
        self.step_index = 0
        self.t0 = self.sumo.simulation.getTime()
        self.ego_accel = 0.0
        self._kinds: dict[str, str] | None = {} if config.world.kinds.mixed else None

    def _draw(self, obstacles: tuple[Obstacle, ...]) -> None:
        """The obstacles as SUMO polygons (filled, typed by kind), so SUMO's own tools show them;
        they hide nothing from SUMO's drivers, only from the ego's sensor."""
        for ob in obstacles:
            self.sumo.polygon.add(ob.id, list(ob.corners), OBSTACLE_COLORS[ob.kind], fill=True,
                                  polygonType=ob.kind, layer=1)

    def _warm_up(self) -> None:
        steps = int(round(self.config.world.warmup / self.dt))
        for _ in range(steps):
            self.sumo.simulationStep()

    def _insert_ego(self) -> EgoPath:
        v = self.sumo.vehicle
        route = f"ego_{self.config.scenario}"
        lane_length = self.sumo.lane.getLength("s_in_0")
        v.add(EGO_ID, route, typeID="ego", depart="now", departLane="0",
              departPos=str(lane_length), departSpeed="0")
        v.setSpeedMode(EGO_ID, 0)
        v.setLaneChangeMode(EGO_ID, 0)
        v.setSpeed(EGO_ID, 0.0)
        self.sumo.simulationStep()
        if EGO_ID not in self.sumo.vehicle.getIDList():
            raise RuntimeError("SUMO did not insert the ego at the stop line")
        return self._ego_path(route)

    def _ego_path(self, route: str) -> EgoPath:
        """The ego's path from SUMO's lane shapes: approach lane, junction-internal lanes, exit lane."""
        lane = self.sumo.lane
        out_edge = self.sumo.route.getEdges(route)[-1]
        approach = np.array(lane.getShape("s_in_0"))
        exit_lane_id = f"{out_edge}_0"
        internal: list[np.ndarray] = []
        link = next(lk for lk in lane.getLinks("s_in_0") if lk[0] == exit_lane_id)
        via = link[4]
        while via:  # internal lanes, possibly split at an internal junction
            internal.append(np.array(lane.getShape(via)))
            via = next(lk for lk in lane.getLinks(via) if lk[0] == exit_lane_id)[4]
        exit_lane = np.array(lane.getShape(exit_lane_id))
        inside = np.vstack(internal) if internal else np.empty((0, 2))
        points = np.vstack([approach, inside, exit_lane])
        s, x, y, heading = resample_polyline(points)
        stop = float(np.sum(np.hypot(*np.diff(approach, axis=0).T)))
        inside_length = sum(float(np.sum(np.hypot(*np.diff(p, axis=0).T))) for p in internal)
        keep = s >= stop - PATH_BACK
        s = s[keep] - stop
        s_exit = inside_length
        s_goal = s_exit + self.config.world.ego_length + self.config.world.goal_margin
        return EgoPath(s=s, x=x[keep], y=y[keep], heading=heading[keep], s_entry=0.0,
                       s_exit=s_exit, s_goal=s_goal)

    def step(self, accel: float) -> WorldState:
        """Apply `accel` to the ego for one SUMO step (speed kept in [0, max]) and advance SUMO."""
        v = self.sumo.vehicle.getSpeed(EGO_ID)
        target = float(np.clip(v + accel * self.dt, 0.0, self.config.world.speed_limit))
        self.ego_accel = (target - v) / self.dt
        self.sumo.vehicle.setSpeed(EGO_ID, target)
        self.sumo.simulationStep()
        self.step_index += 1
        return self.state()

    def state(self) -> WorldState:
        v = self.sumo.vehicle
        cars = []
        ego: EgoState | None = None
        for vid in v.getIDList():
            fx, fy = v.getPosition(vid)
            heading = sumo_heading(v.getAngle(vid))
            length, width = v.getLength(vid), v.getWidth(vid)
            cx, cy = centre_behind.py_func(fx, fy, math.cos(heading), math.sin(heading), length)
            if vid == EGO_ID:
                ego = EgoState(s=v.getDistance(vid), x=cx, y=cy, heading=heading,
                               speed=v.getSpeed(vid), accel=self.ego_accel, length=length, width=width)
            else:
                cars.append(CarState(vid, cx, cy, heading, v.getSpeed(vid), v.getAcceleration(vid),
                                     length, width, self._kind(vid)))
        if ego is None:
            raise RuntimeError("the ego left the SUMO simulation unexpectedly")
        t = round(self.sumo.simulation.getTime() - self.t0, 9)
        return WorldState(t=t, step=self.step_index, ego=ego, cars=tuple(cars))

    def _kind(self, vid: str) -> str | None:
        """The driver's true kind: its vType's id in a world with a mix of kinds (network.driver_types)."""
        if self._kinds is None:
            return None
        kind = self._kinds.get(vid)
        if kind is None:
            kind = self._kinds[vid] = self.sumo.vehicle.getTypeID(vid)
        return kind

    def close(self) -> None:
        try:
            self.sumo.close()
        finally:
            self._tmp.cleanup()


def collisions(state: WorldState) -> list[CarState]:
    """Other cars whose oriented rectangle overlaps the ego's."""
    ego = state.ego
    ego_box = (ego.x, ego.y, math.cos(ego.heading), math.sin(ego.heading), ego.length, ego.width)
    reach = 0.5 * math.hypot(ego.length, ego.width)
    hits = []
    for car in state.cars:
        if math.hypot(car.x - ego.x, car.y - ego.y) > reach + 0.5 * math.hypot(car.length, car.width):
            continue
        if boxes_overlap(ego_box, (car.x, car.y, math.cos(car.heading), math.sin(car.heading), car.length,
                                   car.width)):
            hits.append(car)
    return hits
