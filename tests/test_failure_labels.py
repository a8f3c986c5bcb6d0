"""The failure classes against causes known by construction (scripts/failure_labels.py): a few
episodes of each construction whose seeds the script found failing, recorded again here (real SUMO),
and the classifier's accuracy on them per class; and the belief check on tracks whose error is set
by hand."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from analysis.failures import CHI2_4D_3SIGMA, CLASSES, classify, track_check
from intersect.seeds import episode_seed
from intersect.state import CarState, Track
from recordings.format.history import read_history
from scripts.failure_labels import CONSTRUCTIONS, accuracy, record_episode

# label -> episode seeds of its construction that fail (scripts/failure_labels.py --cases, seed 2026)
CASES = {
    "short_gap_accepted": (5492695125929133942, 5959592022951105135),
    "driver_did_not_yield": (8577556932213666844, 4358408267261260074),
    "stopped_in_lane": (5140608127797926299, 4707258319915498251),
    "belief_wrong": (5492695125929133942, 4739820308868465158),
    "stopped_in_lane_timeout": (5972952440663913667, 5079162714327252394),
    "never_found_gap": (5079162714327252394, 5413933645563854592),
    "deadlock": (episode_seed(2026, 0),),
}


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, str]]:
    root = tmp_path_factory.mktemp("labels")
    rows = []
    for label, seeds in CASES.items():
        for i, seed in enumerate(seeds):
            failure = classify(read_history(record_episode(label, seed, root / label / f"ep-{i:05d}.mcap")))
            assert failure is not None and failure.kind == CONSTRUCTIONS[label].kind, label
            rows.append({"label": label, "class": failure.failure_class, "detail": failure.detail})
    return rows


def test_every_class_is_named_right_at_least_nine_times_in_ten(labelled: list[dict[str, str]]) -> None:
    scores = accuracy(labelled)
    assert set(scores) == set(CONSTRUCTIONS)
    for label, score in scores.items():
        assert score["failures"] >= 1 and score["accuracy"] >= 0.9, (label, score, labelled)


def test_a_policy_blind_to_the_belief_is_never_belief_wrong(labelled: list[dict[str, str]]) -> None:
    go_and_ttc = [r for r in labelled if r["label"] in ("short_gap_accepted", "driver_did_not_yield")]
    assert go_and_ttc and all(r["class"] != "belief_wrong" for r in go_and_ttc)


def test_the_wrong_belief_is_the_cause_the_same_episode_with_the_noise_assumed_right_does_not_collide(
        tmp_path: Path) -> None:
    seed = CASES["belief_wrong"][0]
    path = record_episode("belief_wrong", seed, tmp_path / "ep-00000.mcap", {"belief.noise_scale": 1.0})
    assert read_history(path, topics=("/episode",)).outcome != "collision"


def test_a_driver_who_came_after_the_ego_stopped_and_stands_for_it_makes_a_deadlock(tmp_path: Path) -> None:
    """The ego stands in the junction from t = 3 s; westbound.4 arrives, stops short of the ego's path
    at t = 10 s and stands there to the timeout at 20 s: each waits for the other."""
    path = record_episode("deadlock", episode_seed(2026, 0), tmp_path / "ep-00000.mcap")
    failure = classify(read_history(path))
    assert failure is not None and failure.kind == "timeout"
    assert (failure.failure_class, failure.car) == ("deadlock", "westbound.4"), failure.detail


def test_every_class_given_is_one_docs_metrics_defines(labelled: list[dict[str, str]]) -> None:
    docs = (Path(__file__).resolve().parent.parent / "docs" / "metrics.md").read_text()
    section = docs[docs.index("## Failure classes"):docs.index("### The labelled set")]
    assert all(f"`{name}`:" in section for name in CLASSES), [n for n in CLASSES if f"`{n}`:" not in section]
    assert {r["class"] for r in labelled} <= set(CLASSES)


def _track(error_sigmas: float) -> tuple[Track, CarState]:
    """A track 0.5 m sd on x and y, 0.5 m/s on vx and vy, its mean `error_sigmas` sd off on x only."""
    cov = np.diag([0.25, 0.25, 1.0, 0.25, 0.25, 1.0])
    car = CarState("eastbound.0", -30.0, -1.6, 0.0, 12.0, 0.0, 5.0, 1.8)
    mean = np.array([car.x - error_sigmas * 0.5, 12.0, 0.0, car.y, 0.0, 0.0])
    return Track(car.id, mean, cov, np.array([0.9, 0.1]), 0.0, 5.0, 1.8), car


def test_the_belief_is_wrong_only_beyond_its_own_three_sigma() -> None:
    threshold = math.sqrt(CHI2_4D_3SIGMA)  # 4.03 sd along one axis
    for sigmas, wrong in ((1.0, False), (3.0, False), (threshold - 0.1, False), (threshold + 0.1, True), (6.0, True)):
        track, car = _track(sigmas)
        check = track_check(0.0, track, car)
        assert check.nees == pytest.approx(sigmas**2) and check.wrong is wrong, sigmas


def test_no_track_of_a_car_in_sensor_range_is_wrong_and_out_of_range_is_not() -> None:
    _, car = _track(0.0)
    assert track_check(0.0, None, car, sensor_range=100.0).wrong
    assert not track_check(0.0, None, car, sensor_range=20.0).wrong
