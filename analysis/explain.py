"""The decision-by-decision account of the last seconds before one failure (`intersect failures
--explain`): the ego's state, the belief about the car involved against its truth, where the belief
predicted it, and what the policy weighed, at each decision."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.failures import CLASSIFY_TOPICS, Failure, TrackCheck, classify, find, run_of, track_check
from recordings.format.codec import Prediction
from recordings.format.history import EpisodeHistory, read_history

EXPLAIN_TOPICS = (*CLASSIFY_TOPICS, "/prediction")  # explain classifies first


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


WIDTH = 100  # characters: every line of --explain fits


def explain_text(history: EpisodeHistory, seconds: float = 3.0) -> str:
    """The decision-by-decision account of the last `seconds` before the failure, as text: the state
    and the belief about the car involved, then what the policy weighed, each line within WIDTH."""
    failure, steps = explain_steps(history, seconds)
    at = true_position(history, failure.car, failure.t)
    lines = [f"{failure.key}: {failure.kind} at t={failure.t:.2f} s with {failure.car}",
             *_wrapped(f"class {failure.failure_class}: {failure.detail}"),
             f"ego at the failure: s={failure.ego_s:.2f} m, v={failure.ego_speed:.2f} m/s, "
             f"a={failure.ego_accel:+.2f} m/s^2; {failure.car} truly at {_xy(at).strip()}",
             "",
             f"the belief about {failure.car} at each decision (x, y in m; 2sd: the belief's 2-sigma half-width;",
             "err sd: the true position's distance from the belief in sigmas; pred: where the belief put",
             "the car for the failure time, pred err: its distance from where the car truly was)",
             f"{'t s':>6} {'ego s':>5} {'ego v':>5} {'accel':>5} {'bel x':>7} {'bel y':>6} {'2sd x':>5} "
             f"{'2sd y':>5} {'true x':>7} {'true y':>6} {'err sd':>6} {'mu_CA':>5} {'pred x':>7} {'pred y':>6} "
             f"{'err m':>5}"]
    for s in steps:
        c = s.check
        err = math.dist(s.predicted, at) if s.predicted and at else None
        px, py = s.predicted if s.predicted else (None, None)
        lines.append(f"{s.t:6.2f} {s.ego_s:5.1f} {s.ego_speed:5.2f} {s.accel:+5.1f} {_fmt(c.est_x, '7.2f'):>7} "
                     f"{_fmt(c.est_y, '6.2f'):>6} {_fmt(c.sigma2_x, '5.2f'):>5} {_fmt(c.sigma2_y, '5.2f'):>5} "
                     f"{_fmt(c.true_x, '7.2f'):>7} {_fmt(c.true_y, '6.2f'):>6} {_fmt(c.mahalanobis, '6.1f'):>6} "
                     f"{_fmt(c.mu_ca, '5.2f'):>5} {_fmt(px, '7.2f'):>7} {_fmt(py, '6.2f'):>6} "
                     f"{_fmt(err, '5.2f'):>5}")
    lines += ["", *policy_lines(steps, tuple(history.config.actions))]
    lines += ["", "open the viewer at that moment:", viewer_command(history.path, failure.t)]
    return "\n".join(lines)


def policy_lines(steps: list[DecisionStep], actions: tuple[float, ...]) -> list[str]:
    """What the policy weighed at each decision: a planner's root Q and visits N per action, or the
    other policies' recorded info, cut to WIDTH."""
    if steps and all(s.q is not None for s in steps) and len(actions) <= 5:
        header = " ".join(f"{'Q ' + format(a, '+.0f'):>8}" for a in actions)
        header += " " + " ".join(f"{'N ' + format(a, '+.0f'):>6}" for a in actions)
        lines = ["the planner's root value Q and visits N of each action (m/s^2) at each decision",
                 f"{'t s':>6} {header}"]
        for s in steps:
            q = " ".join(f"{v:8.1f}" for v in s.q or [])
            n = " ".join(f"{v:6d}" for v in s.n or [])
            lines.append(f"{s.t:6.2f} {q} {n}")
        return lines
    lines = ["the policy's recorded info at each decision"]
    for s in steps:
        info = ", ".join(f"{k}={_short(v)}" for k, v in s.info.items()) or "-"
        lines.append(_cut(f"{s.t:6.2f} {info}"))
    return lines


def _cut(text: str) -> str:
    return text if len(text) <= WIDTH else text[:WIDTH - 3] + "..."


def _wrapped(text: str) -> list[str]:
    import textwrap

    return textwrap.wrap(text, WIDTH, subsequent_indent="  ")


def _xy(p: tuple[float, float] | None) -> str:
    return "-" if p is None else f"{p[0]:7.2f},{p[1]:6.2f}"


def _short(v: Any) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def find_episode(paths: list[Path], name: str) -> Path:
    """The episode file `name` names: RUN/ep-N (RUN as given on the command line), an episode file, or a
    bare ep-N that only one run holds. ValueError saying what matched otherwise."""
    exact = [p for p in paths if str(p) == name or f"{run_of(p)}/{p.stem}" == name.rstrip("/")]
    if exact:
        return exact[0]
    named = [p for p in paths if p.stem == name or p.name == name]
    if len(named) == 1:
        return named[0]
    if named:
        runs = ", ".join(f"{run_of(p)}/{p.stem}" for p in named)
        raise ValueError(f"--explain {name}: {len(named)} runs hold that episode: give one of {runs}")
    raise ValueError(f"--explain {name}: no such episode: give RUN/ep-N as `failures` lists it")


def explain(path: Path, seconds: float = 3.0) -> str:
    return explain_text(read_history(path, topics=EXPLAIN_TOPICS), seconds)
