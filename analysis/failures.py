"""Failure forensics: every failed episode with its time, the car involved, the ego's state and the
mechanism that made it fail (docs/metrics.md, "Failure classes"); analysis.explain gives the
decision-by-decision account of the last seconds before one failure.

Collision classes, for the car the ego collided with, checked in this order:
- came_out_of_occlusion (occluded junctions only): the car was out of the ego's sight when it
  committed (analysis.metrics.commit_index).
- belief_wrong: at the deciding decision (the last one before the ego's front passed the stop line,
  else the last before the collision) the belief about the car erred beyond its own stated
  uncertainty: its true (x, vx, y, vy) outside the track's K_SIGMA ellipsoid, or no track of a car
  within the sensor's range. Only for a policy that reads the belief (not go, random, ttc).
- short_gap_accepted: when the ego's front passed the stop line the car was nearer to where its lane
  meets the ego's path than the world's drivers need to stop (reaction time at its speed, then the
  drivers' comfortable deceleration): even a yielding driver could not have stopped.
- stopped_in_lane: the car could have stopped, and the ego stood, or braked harder than LANE_BRAKE,
  inside the junction in the last LANE_WINDOW seconds before it was hit.
- driver_did_not_yield: the car could have stopped, the ego kept going, and from the entry to
  LAST_MOMENT s before the collision it never braked harder than YIELD_BRAKE (it kept its speed or
  accelerated; an emergency stop in the last second is no yielding).
- unknown: none of these.
Timeout classes:
- never_found_gap: at the timeout the ego's front is at or behind the stop line (+ STOP_LINE_TOL).
- late_start: the ego left the stop line only in the last LATE_START seconds and was still crossing.
- deadlock: the ego stood (less than STUCK m of progress) inside the junction for the last STAND
  seconds while a car stood at most STANDOFF m short of where its lane meets the ego's path all
  those last STAND seconds (it may have come after the ego stopped): each waits for the other.
- stopped_in_lane: the ego stood inside the junction with no car standing for it.
- unknown: none of these.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from analysis.conflict import car_conflict, distance_to_conflict
from analysis.metrics import commit_index, sight_at
from intersect.geometry import EgoPath
from intersect.measures import BRAKING_THRESHOLD, STOPPED_SPEED
from intersect.state import CarState, EgoState, Track, WorldState
from recordings.format.history import EpisodeHistory, read_history

K_SIGMA = 3.0  # the belief errs when the truth lies outside its 3-sigma ellipsoid ...
CHI2_4D_3SIGMA = 16.25  # ... the chi-squared(4) quantile of a one-dimensional 3-sigma miss (p = 0.9973)
LANE_WINDOW = 1.0  # s before a collision in which the ego standing or braking inside the junction counts
LANE_BRAKE = 2.0  # m/s^2: braking harder than this inside the junction is stopping in the lane
YIELD_BRAKE = BRAKING_THRESHOLD  # m/s^2: a driver that never braked harder than this did not yield ...
LAST_MOMENT = 1.0  # s: ... before the last second (an emergency stop then is no yielding)
STOP_LINE_TOL = 0.5  # m past the stop line that still counts as waiting at it
LATE_START = 5.0  # s before the timeout: an ego that first left the stop line since then is still crossing
STAND = 5.0  # s the ego stood inside the junction before a timeout counts as stuck ...
STUCK = 1.0  # m: ... standing: less progress than this along its path
STANDOFF = 10.0  # m short of its conflict area within which a standing car waits for the ego
CLASSIFY_TOPICS = ("/truth", "/belief", "/decision", "/event", "/episode", "/visibility")
KINDS = ("collision", "timeout")
COLLISION_CLASSES = ("belief_wrong", "short_gap_accepted", "stopped_in_lane", "driver_did_not_yield", "unknown")
TIMEOUT_CLASSES = ("never_found_gap", "late_start", "deadlock", "stopped_in_lane", "unknown")
CLASSES = tuple(dict.fromkeys(COLLISION_CLASSES + TIMEOUT_CLASSES))
BELIEF_BLIND = ("go", "random", "ttc")  # built-in policies that never read the belief


@dataclass(frozen=True)
class Failure:
    run: str  # the run directory (the episode file's grandparent)
    episode_id: str
    file: str
    kind: str  # collision | timeout
    t: float  # s
    car: str | None
    ego_s: float
    ego_speed: float
    ego_accel: float
    failure_class: str
    detail: str
    driver_kind: str | None = None  # the collided car's true driver kind, in a world with a mix of kinds

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        if self.driver_kind is None:
            del out["driver_kind"]  # one-kind worlds: the rows of before
        return out

    @property
    def key(self) -> str:
        """RUN/EPISODE, as `failures --explain` takes it."""
        return f"{self.run}/{self.episode_id}"


@dataclass(frozen=True)
class TrackCheck:
    """The belief about one car at one decision, against the truth."""

    t: float
    tracked: bool
    est_x: float | None = None
    est_y: float | None = None
    sigma2_x: float | None = None  # 2-sigma half-widths (m)
    sigma2_y: float | None = None
    true_x: float | None = None
    true_y: float | None = None
    true_accel: float | None = None
    mahalanobis: float | None = None  # of the (x, y) error, in sigmas
    mu_ca: float | None = None
    nees: float | None = None  # squared Mahalanobis distance of the (x, vx, y, vy) error
    in_range: bool = True  # the car was within the sensor's range

    @property
    def wrong(self) -> bool:
        """Erred beyond the belief's own K_SIGMA uncertainty (or missed a car it could see)."""
        if not self.tracked:
            return self.in_range and self.true_x is not None
        return self.nees is not None and self.nees > CHI2_4D_3SIGMA


STATE = [0, 1, 3, 4]  # x, vx, y, vy in the track's [x, vx, ax, y, vy, ay]


def track_check(t: float, track: Track | None, car: CarState | None, sensor_range: float = math.inf) -> TrackCheck:
    """Compare a belief's track with the car's true box at the same step."""
    if car is None:
        return TrackCheck(t, tracked=track is not None)
    in_range = math.hypot(car.x, car.y) <= sensor_range
    if track is None:
        return TrackCheck(t, False, true_x=car.x, true_y=car.y, true_accel=car.accel, in_range=in_range)
    mean = track.mean
    cov = track.cov[np.ix_([0, 3], [0, 3])]
    delta = np.array([car.x - mean[0], car.y - mean[3]])
    m2 = float(delta @ np.linalg.solve(cov, delta)) if np.linalg.det(cov) > 0 else math.inf
    full = track.cov[np.ix_(STATE, STATE)]
    error = np.array([car.x, car.speed * math.cos(car.heading), car.y, car.speed * math.sin(car.heading)])
    error -= mean[STATE]
    nees = float(error @ np.linalg.solve(full, error)) if np.linalg.det(full) > 0 else math.inf
    return TrackCheck(t, True, float(mean[0]), float(mean[3]), 2 * math.sqrt(cov[0, 0]), 2 * math.sqrt(cov[1, 1]),
                      car.x, car.y, car.accel, math.sqrt(m2), float(track.mu[1]), nees, in_range)


T = TypeVar("T", CarState, Track)


def find(items: Iterable[T], car_id: str | None) -> T | None:
    return next((c for c in items if c.id == car_id), None)


@dataclass(frozen=True)
class Gap:
    """The car's gap when the ego's front passed the stop line."""

    t: float  # s, when the ego passed the stop line
    distance: float  # m from the car's front to where its lane meets the ego's path
    speed: float  # m/s, the car's
    needed: float  # m the world's drivers need to stop from that speed

    @property
    def seconds(self) -> float:
        return self.distance / self.speed if self.speed > STOPPED_SPEED else math.inf

    @property
    def short(self) -> bool:
        return self.distance < self.needed

    def text(self) -> str:
        return (f"at t={self.t:.2f} s the car was {self.distance:.1f} m ({self.seconds:.2f} s) from the ego's "
                f"path at {self.speed:.1f} m/s; stopping needs {self.needed:.1f} m")


def stopping_distance(speed: float, reaction: float, decel: float) -> float:
    """Metres a driver covers from seeing a foe to standing: its reaction time, then braking at `decel`."""
    return speed * reaction + speed**2 / (2 * decel)


def entry_index(history: EpisodeHistory) -> int | None:
    """The index in /truth of the first step the ego's front is past the stop line (+ STOP_LINE_TOL)."""
    line = history.ego_path.s_entry + STOP_LINE_TOL
    return next((i for i, world in enumerate(history.truth) if world.ego.s > line), None)


def gap_at_entry(history: EpisodeHistory, car_id: str, entered: int) -> Gap | None:
    """The car's gap when the ego entered (None: the car was not on the road then, or its lane does not
    meet the ego's path)."""
    world = history.truth[entered]
    car = find(world.cars, car_id)
    if car is None:
        return None
    config = history.config.world
    area = car_conflict(history.ego_path, config.ego_length, config.ego_width, car)
    if area is None:
        return None
    needed = stopping_distance(car.speed, config.idm.reaction_time, config.idm.decel)
    return Gap(world.t, distance_to_conflict(area, car), car.speed, needed)


def deciding_step(history: EpisodeHistory, t: float) -> int | None:
    """The step of the last decision at or before `t` with a recorded belief."""
    steps = [d.step for d in history.decisions if d.t <= t + 1e-9 and d.step in history.beliefs]
    return steps[-1] if steps else None


def belief_verdict(history: EpisodeHistory, car_id: str, t: float) -> tuple[bool, str]:
    """Whether the belief about `car_id` at the deciding decision (the last at or before `t`) erred."""
    if history.config.policy in BELIEF_BLIND:
        return False, f"policy {history.config.policy} never reads the belief"
    step = deciding_step(history, t)
    if step is None:
        return False, "no belief recorded"
    belief = history.beliefs[step]
    check = track_check(belief.t, find(belief.tracks, car_id), find(history.truth_by_step[step].cars, car_id),
                        history.config.sensor.range)
    if not check.wrong:
        return False, f"belief within {K_SIGMA:g} sigma"
    if not check.tracked:
        return True, f"at the deciding decision (t={check.t:.2f} s) no track of the car, within sensor range"
    return True, (f"at the deciding decision (t={check.t:.2f} s) the truth lay {math.sqrt(check.nees or 0):.1f} "
                  f"sigma from the belief (position {check.mahalanobis:.1f} sigma)")


def stood_in_lane(history: EpisodeHistory, t: float) -> str | None:
    """How the ego stood or braked hard inside the junction in the LANE_WINDOW s before `t`, or None."""
    path = history.ego_path
    for world in history.truth:
        if t - LANE_WINDOW - 1e-9 <= world.t <= t + 1e-9 and world.ego.s > path.s_entry + STOP_LINE_TOL:
            ego = world.ego
            if ego.speed < STOPPED_SPEED:
                return f"the ego stood inside the junction at t={world.t:.2f} s (s={ego.s:.1f} m)"
            if ego.accel < -LANE_BRAKE:
                return f"the ego braked at {ego.accel:+.1f} m/s^2 inside the junction at t={world.t:.2f} s"
    return None


def hardest_braking(history: EpisodeHistory, car_id: str, t_from: float, t_to: float) -> float:
    """The car's hardest deceleration (m/s^2, positive; 0 if none) between `t_from` and `t_to`."""
    accels = [c.accel for w in history.truth if t_from - 1e-9 <= w.t <= t_to + 1e-9
              for c in w.cars if c.id == car_id]
    return max(0.0, -min(accels, default=0.0))


def collision_class(history: EpisodeHistory, car_id: str | None, t: float) -> tuple[str, str]:
    """The mechanism of a collision with `car_id` at `t` (module docstring)."""
    if car_id is None:
        return "unknown", "no car recorded for the collision"
    entered = entry_index(history)
    t_decide = history.truth[entered].t if entered is not None else t
    wrong, why = belief_verdict(history, car_id, t_decide)
    if wrong:
        return "belief_wrong", why
    if entered is None:
        return "unknown", "the car hit the ego before it passed the stop line"
    gap = gap_at_entry(history, car_id, entered)
    if gap is not None and gap.short:
        return "short_gap_accepted", gap.text()
    stood = stood_in_lane(history, t)
    if stood is not None:
        return "stopped_in_lane", stood
    braking = hardest_braking(history, car_id, history.truth[entered].t, t - LAST_MOMENT)
    could = gap.text() if gap is not None else "the car was not yet on the road when the ego entered"
    until = f"until {LAST_MOMENT:g} s before the collision"
    if braking < YIELD_BRAKE:
        return "driver_did_not_yield", f"{could}; it braked at most {braking:.1f} m/s^2 {until}"
    return "unknown", f"{could}; it braked up to {braking:.1f} m/s^2 {until}; {why}"


def stood_since(history: EpisodeHistory) -> float | None:
    """Since when the ego has made less than STUCK m of progress up to the end (None: it made that
    much in the last step's time)."""
    truth = history.truth
    if not truth:
        return None
    end = truth[-1].ego.s
    since = None
    for world in reversed(truth):
        if end - world.ego.s >= STUCK:
            break
        since = world.t
    return since if since is not None and since < truth[-1].t else None


def waiting_car(history: EpisodeHistory, t_from: float) -> str | None:
    """A car that stood at most STANDOFF m short of its conflict area with the ego's path from `t_from`
    to the end (it waits for the ego), or None."""
    config = history.config.world
    standing: set[str] | None = None
    for world in history.truth:
        if world.t < t_from - 1e-9:
            continue
        now = set()
        for car in world.cars:
            area = car_conflict(history.ego_path, config.ego_length, config.ego_width, car)
            if (car.speed < STOPPED_SPEED and area is not None
                    and -car.length <= distance_to_conflict(area, car) <= STANDOFF):
                now.add(car.id)
        standing = now if standing is None else standing & now
    return min(standing) if standing else None


def timeout_class(ego: EgoState, path: EgoPath, left_stop_line: float | None, t_end: float,
                  stood: float | None = None, waiting: str | None = None) -> tuple[str, str]:
    """`left_stop_line`: when the ego's front first passed the stop line (+ STOP_LINE_TOL), if it did;
    `stood`: since when the ego has stood; `waiting`: a car standing for it since then."""
    if ego.s <= path.s_entry + STOP_LINE_TOL:
        return "never_found_gap", f"ego front {ego.s:.1f} m past the stop line at the timeout"
    where = (f"ego inside at s={ego.s:.1f} m (junction exit {path.s_exit:.1f} m, goal {path.s_goal:.1f} m), "
             f"speed {ego.speed:.2f} m/s")
    if left_stop_line is not None and left_stop_line >= t_end - LATE_START:
        return "late_start", f"{where}: it left the stop line at t={left_stop_line:.2f} s"
    if stood is not None and stood <= t_end - STAND and ego.s <= path.s_exit:
        if waiting is not None:
            return "deadlock", f"{where}, standing since t={stood:.2f} s; {waiting} stands for it"
        return "stopped_in_lane", f"{where}, standing since t={stood:.2f} s; no car waits for it"
    return "unknown", where


def left_stop_line(history: EpisodeHistory) -> float | None:
    """When the ego's front first passed the stop line (+ STOP_LINE_TOL), or None."""
    entered = entry_index(history)
    return history.truth[entered].t if entered is not None else None


def out_of_sight(history: EpisodeHistory, car_id: str | None) -> tuple[str, str] | None:
    """On an occluded junction, ("came_out_of_occlusion", detail) when the car the ego collided with
    was out of its sight when it committed (analysis.metrics.commit_index); None otherwise."""
    if not history.visibility or car_id is None:
        return None
    ego, _ = history.tracks
    commit = commit_index(ego.s, ego.speed, ego.accel, history.ego_path.s_exit)
    sight = sight_at(history, int(ego.step[commit]))
    if sight is None or car_id in sight.seen:
        return None
    later = [step for step, v in sorted(history.visibility.items()) if step > ego.step[commit] and car_id in v.seen]
    seen = f"first seen at t={history.truth_by_step[later[0]].t:.2f} s" if later else "never seen before the collision"
    lanes = ", ".join(f"{lane} {d:.0f} m" for lane, d in sorted(sight.visible_distance.items()))
    return ("came_out_of_occlusion",
            f"{car_id} out of sight when the ego committed at t={ego.t[commit]:.2f} s (in sight: {lanes}); {seen}")


def nearest_car(world: WorldState) -> str | None:
    ego = world.ego
    if not world.cars:
        return None
    return min(world.cars, key=lambda c: math.hypot(c.x - ego.x, c.y - ego.y)).id


def run_of(path: Path) -> str:
    """The run directory of an episode file (RUN/episodes/ep-N.mcap), as given."""
    path = Path(path)
    return str(path.parent.parent) if path.parent.name == "episodes" else str(path.parent)


def classify(history: EpisodeHistory) -> Failure | None:
    """The failure of one recorded episode, or None if it succeeded."""
    outcome = history.outcome
    if outcome not in KINDS:
        return None
    event = next(e for e in history.events if e.kind == outcome)
    final = history.truth_by_step[event.step]
    ego = final.ego
    if outcome == "collision":
        car_id = event.other_id
        cls, detail = out_of_sight(history, car_id) or collision_class(history, car_id, event.t)
        car = find(final.cars, car_id)
        kind = car.kind if car is not None else None
    else:
        stood = stood_since(history)
        # a car that stood for the ego over the last STAND s waits for it, however late it came
        waiting = waiting_car(history, max(stood, event.t - STAND)) if stood is not None else None
        car_id = waiting or nearest_car(final)
        cls, detail = timeout_class(ego, history.ego_path, left_stop_line(history), event.t, stood, waiting)
        kind = None
    return Failure(run_of(history.path), history.episode_id, str(history.path), outcome, event.t, car_id, ego.s,
                   ego.speed, ego.accel, cls, detail, kind)


def failures(paths: list[Path], kind: str | None = None) -> list[Failure]:
    """Every failed episode among `paths` (optionally only collisions or only timeouts)."""
    out = []
    for path in paths:
        failure = classify(read_history(path, topics=CLASSIFY_TOPICS))
        if failure is not None and (kind is None or failure.kind == kind):
            out.append(failure)
    return out
