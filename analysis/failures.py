"""Failure forensics: every failed episode with its time, the car involved, the ego's state and a
failure class (docs/metrics.md, "Failure classes"), and the decision-by-decision account of the last
seconds before one failure.

Collision classes, checked in this order:
- hit_while_stopped: the ego was stopped (speed < STOPPED_SPEED) when it was hit.
- belief_wrong: at some decision of the last WINDOW seconds the belief about the car involved was
  wrong: no track of it, its true position outside the track's 2-sigma ellipse (squared Mahalanobis
  distance above CHI2_2D_95), or the wrong motion model (the car accelerating or braking harder than
  BRAKING_THRESHOLD while mu_CA < 0.5).
- planner_chose_go: the belief was right at every decision of the window and the ego still went.
Timeout classes:
- timeout_waiting: at the timeout the ego's front is at or behind the stop line (+ STOP_LINE_TOL).
- timeout_crossing: the ego left the stop line only in the last LATE_START seconds and was still
  crossing at the timeout (a late start, not a deadlock).
- timeout_blocked: the ego had entered the junction earlier but was stuck short of its goal.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from analysis.metrics import collision_type, commit_index, sight_at
from intersect.geometry import EgoPath
from intersect.measures import BRAKING_THRESHOLD
from intersect.state import CarState, EgoState, Track, WorldState
from recordings.format.codec import Prediction
from recordings.format.history import EpisodeHistory, read_history

WINDOW = 2.0  # s before a collision in which the belief is checked
CHI2_2D_95 = 5.991  # 95% quantile of chi-squared with 2 degrees of freedom: the 2-sigma-like ellipse
STOP_LINE_TOL = 0.5  # m past the stop line that still counts as waiting at it
LATE_START = 5.0  # s before the timeout: an ego that first left the stop line since then is still crossing
CLASSIFY_TOPICS = ("/truth", "/belief", "/event", "/episode", "/visibility")
EXPLAIN_TOPICS = ("/truth", "/belief", "/prediction", "/decision", "/event", "/episode")
KINDS = ("collision", "timeout")


@dataclass(frozen=True)
class Failure:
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

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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
    mahalanobis: float | None = None  # in sigmas
    mu_ca: float | None = None

    @property
    def position_wrong(self) -> bool:
        return not self.tracked or (self.mahalanobis is not None and self.mahalanobis**2 > CHI2_2D_95)

    @property
    def model_wrong(self) -> bool:
        return (self.tracked and self.true_accel is not None and self.mu_ca is not None
                and abs(self.true_accel) > BRAKING_THRESHOLD and self.mu_ca < 0.5)


def track_check(t: float, track: Track | None, car: CarState | None) -> TrackCheck:
    """Compare a belief's track with the car's true box at the same step."""
    if track is None or car is None:
        return TrackCheck(t, tracked=track is not None)
    mean = track.mean
    cov = track.cov[np.ix_([0, 3], [0, 3])]
    delta = np.array([car.x - mean[0], car.y - mean[3]])
    m2 = float(delta @ np.linalg.solve(cov, delta)) if np.linalg.det(cov) > 0 else math.inf
    return TrackCheck(t, True, float(mean[0]), float(mean[3]), 2 * math.sqrt(cov[0, 0]), 2 * math.sqrt(cov[1, 1]),
                      car.x, car.y, car.accel, math.sqrt(m2), float(track.mu[1]))


T = TypeVar("T", CarState, Track)


def find(items: Iterable[T], car_id: str | None) -> T | None:
    return next((c for c in items if c.id == car_id), None)


def belief_checks(history: EpisodeHistory, car_id: str, t_from: float, t_to: float) -> list[TrackCheck]:
    """The belief about `car_id` at every decision in [t_from, t_to], against the truth."""
    truth = history.truth_by_step
    checks = []
    for step, belief in history.beliefs.items():
        if t_from - 1e-9 <= belief.t <= t_to + 1e-9:
            checks.append(track_check(belief.t, find(belief.tracks, car_id), find(truth[step].cars, car_id)))
    return checks


def collision_class(ego: EgoState, car: CarState | None, checks: list[TrackCheck]) -> tuple[str, str]:
    if car is not None and collision_type(ego, car) == "ego_stopped":
        return "hit_while_stopped", f"ego speed {ego.speed:.2f} m/s when {car.id} hit it"
    wrong = [c for c in checks if c.position_wrong or c.model_wrong]
    if wrong:
        c = wrong[0]
        if not c.tracked:
            why = "no track of the car"
        elif c.position_wrong:
            why = f"true position {c.mahalanobis:.1f} sigma from the estimate"
        else:
            why = f"car accelerating {c.true_accel:+.1f} m/s^2 while mu_CA={c.mu_ca:.2f}"
        return "belief_wrong", f"at t={c.t:.2f} s: {why}"
    return "planner_chose_go", f"belief within 2 sigma at all {len(checks)} decisions of the last {WINDOW:g} s"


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


def timeout_class(ego: EgoState, path: EgoPath, left_stop_line: float | None, t_end: float) -> tuple[str, str]:
    """`left_stop_line`: when the ego's front first passed the stop line (+ STOP_LINE_TOL), if it did."""
    if ego.s <= path.s_entry + STOP_LINE_TOL:
        return "timeout_waiting", f"ego front {ego.s:.1f} m past the stop line at the timeout"
    where = (f"ego inside at s={ego.s:.1f} m (junction exit {path.s_exit:.1f} m, goal {path.s_goal:.1f} m), "
             f"speed {ego.speed:.2f} m/s")
    if left_stop_line is not None and left_stop_line >= t_end - LATE_START:
        return "timeout_crossing", f"{where}: it left the stop line at t={left_stop_line:.2f} s"
    return "timeout_blocked", where


def left_stop_line(history: EpisodeHistory) -> float | None:
    """When the ego's front first passed the stop line (+ STOP_LINE_TOL), or None."""
    line = history.ego_path.s_entry + STOP_LINE_TOL
    return next((world.t for world in history.truth if world.ego.s > line), None)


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
        checks = belief_checks(history, car_id, event.t - WINDOW, event.t)  # type: ignore[arg-type]
        cls, detail = collision_class(ego, find(final.cars, car_id), checks)
        if cls != "hit_while_stopped":
            cls, detail = out_of_sight(history, car_id) or (cls, detail)
    else:
        car_id = nearest_car(final)
        cls, detail = timeout_class(ego, history.ego_path, left_stop_line(history), event.t)
    return Failure(history.episode_id, str(history.path), outcome, event.t, car_id, ego.s, ego.speed, ego.accel,
                   cls, detail)


def failures(paths: list[Path], kind: str | None = None) -> list[Failure]:
    """Every failed episode among `paths` (optionally only collisions or only timeouts)."""
    out = []
    for path in paths:
        failure = classify(read_history(path, topics=CLASSIFY_TOPICS))
        if failure is not None and (kind is None or failure.kind == kind):
            out.append(failure)
    return out


# ---------------------------------------------------------------------------------------------------
# --explain: the last seconds, decision by decision
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DecisionStep:
    t: float
    ego_s: float
    ego_speed: float
    accel: float  # commanded
    check: TrackCheck
    predicted: tuple[float, float] | None  # the car's predicted (x, y) at the failure time
    q: list[float] | None
    n: list[int] | None
    info: dict[str, Any]


def predicted_at(prediction: Prediction | None, car_id: str | None, t_made: float,
                 t_at: float) -> tuple[float, float] | None:
    """The car's position predicted at `t_made` for time `t_at` (nearest horizon, within the 15)."""
    if prediction is None:
        return None
    track = prediction.tracks.get(car_id) if car_id is not None else None
    k = round((t_at - t_made) / prediction.dt)
    if track is None or not 1 <= k <= len(track):
        return None
    return float(track[k - 1, 0]), float(track[k - 1, 1])


def explain_steps(history: EpisodeHistory, seconds: float) -> tuple[Failure, list[DecisionStep]]:
    failure = classify(history)
    if failure is None:
        raise ValueError(f"{history.path} did not fail: it succeeded")
    truth, beliefs, predictions = history.truth_by_step, history.beliefs, history.predictions
    steps = []
    for d in history.decisions:
        if not failure.t - seconds - 1e-9 <= d.t <= failure.t + 1e-9:
            continue
        world, belief = truth[d.step], beliefs.get(d.step)
        check = track_check(d.t, find(belief.tracks, failure.car) if belief else None, find(world.cars, failure.car))
        prediction = next((predictions[s] for s in range(d.step, d.step - 10, -1) if s in predictions), None)
        made = prediction.t if prediction else d.t
        steps.append(DecisionStep(d.t, world.ego.s, world.ego.speed, d.accel, check,
                                  predicted_at(prediction, failure.car, made, failure.t),
                                  d.info.get("q"), d.info.get("n"), d.info))
    return failure, steps


def true_position(history: EpisodeHistory, car_id: str | None, t: float) -> tuple[float, float] | None:
    for world in history.truth:
        if abs(world.t - t) < 1e-6:
            car = find(world.cars, car_id)
            return (car.x, car.y) if car else None
    return None


def viewer_command(recording_path: Path, t: float) -> str:
    """The command that shows the episode half a second before `t`: its .rrd when it has one, else
    its .mcap (`intersect view` rebuilds the .rrd from it)."""
    rrd = Path(recording_path).with_suffix(".rrd")
    episode = rrd if rrd.is_file() else Path(recording_path)
    return f"intersect view {episode} --at {max(0.0, t - 0.5):.2f}"


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def explain_text(history: EpisodeHistory, seconds: float = 3.0) -> str:
    """The decision-by-decision account of the last `seconds` before the failure, as text."""
    failure, steps = explain_steps(history, seconds)
    at = true_position(history, failure.car, failure.t)
    lines = [f"{failure.episode_id} ({failure.file}): {failure.kind} at t={failure.t:.2f} s with {failure.car}",
             f"class: {failure.failure_class} ({failure.detail})",
             f"ego at the failure: s={failure.ego_s:.2f} m, v={failure.ego_speed:.2f} m/s, "
             f"a={failure.ego_accel:+.2f} m/s^2; {failure.car} truly at {_xy(at)}",
             "",
             f"{'t':>6} {'ego s':>6} {'ego v':>6} {'action':>6} | {'belief x,y (±2σ)':>28} {'truth x,y':>15} "
             f"{'σ':>5} {'mu_CA':>5} | {'pred@fail':>15} {'err':>5} | root Q / N"]
    for s in steps:
        c = s.check
        belief = (f"{c.est_x:7.2f},{c.est_y:6.2f} (±{c.sigma2_x:.2f},{c.sigma2_y:.2f})" if c.est_x is not None
                  else "not tracked")
        truth = f"{c.true_x:7.2f},{c.true_y:6.2f}" if c.true_x is not None else "-"
        err = math.dist(s.predicted, at) if s.predicted and at else None
        q = (" ".join(f"{v:8.1f}" for v in s.q) + " / " + " ".join(str(n) for n in s.n or [])) if s.q else (
            ", ".join(f"{k}={_short(v)}" for k, v in s.info.items()) or "-")
        lines.append(f"{s.t:6.2f} {s.ego_s:6.2f} {s.ego_speed:6.2f} {s.accel:+6.1f} | {belief:>28} {truth:>15} "
                     f"{_fmt(c.mahalanobis, '5.1f'):>5} {_fmt(c.mu_ca):>5} | {_xy(s.predicted):>15} "
                     f"{_fmt(err, '5.2f'):>5} | {q}")
    lines += ["", f"open the viewer at that moment: {viewer_command(history.path, failure.t)}"]
    return "\n".join(lines)


def _xy(p: tuple[float, float] | None) -> str:
    return "-" if p is None else f"{p[0]:7.2f},{p[1]:6.2f}"


def _short(v: Any) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def explain(path: Path, seconds: float = 3.0) -> str:
    return explain_text(read_history(path, topics=EXPLAIN_TOPICS), seconds)
