"""The TTC threshold rule of Section IV-C."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intersect.config import EpisodeConfig
from intersect.geometry import EgoPath, resample_polyline
from intersect.policies.ttc import TTCPolicy, idm_accel, time_to_line
from intersect.state import Belief, EgoState, Measurement, Observation

EGO = EgoState(0.0, 1.6, -9.45, math.pi / 2, 0.0, 0.0, 4.5, 1.8)  # at the stop line, heading north


def car(x: float, speed: float, heading: float = 0.0, y: float = -1.6, cid: str = "c") -> Measurement:
    return Measurement(cid, x, y, heading, speed, 5.0, 1.8)


def test_time_to_line_is_distance_over_closing_speed() -> None:
    assert time_to_line(EGO, car(-38.4, 10.0)) == pytest.approx(4.0)  # 40 m left, eastbound
    assert time_to_line(EGO, car(41.6, 10.0, heading=math.pi, y=1.6)) == pytest.approx(4.0)  # from the right
    assert time_to_line(EGO, car(20.0, 10.0)) == math.inf  # eastbound, already past: moving away
    assert time_to_line(EGO, car(-30.0, 0.0)) == math.inf  # stopped


def _path() -> EgoPath:
    s, x, y, h = resample_polyline(np.array([[1.6, -30.0], [1.6, -1.6], [60.0, -1.6]]))
    s = s - 20.55
    return EgoPath(s, x, y, h, 0.0, 12.0, 21.5)


def _decide(policy: TTCPolicy, cars: tuple[Measurement, ...], ego: EgoState = EGO) -> tuple[float, dict]:
    obs = Observation(0.0, 0, ego, cars)
    d = policy.decide(Belief(0.0, ego), obs)
    return d.accel, d.info


def test_waits_while_a_car_is_closer_than_the_threshold_then_crosses_after_two_clear_steps() -> None:
    policy = TTCPolicy(EpisodeConfig())
    policy.reset(_path(), np.random.default_rng(0))
    near = (car(-30.0, 13.0),)  # TTC ~2.4 s < 4.5 s
    accel, info = _decide(policy, near)
    assert accel == 0.0 and info["phase"] == "waiting" and info["min_ttc"] == pytest.approx(31.6 / 13.0)
    far = (car(-90.0, 13.0),)  # TTC ~7 s
    accel, info = _decide(policy, far)
    assert accel == 0.0 and info["phase"] == "waiting"  # one clear step is not enough
    accel, info = _decide(policy, far)
    assert info["phase"] == "crossing" and accel == pytest.approx(2.0)  # IDM from rest, free road
    accel, info = _decide(policy, near)
    assert info["phase"] == "crossing"  # committed: the paper's rule never aborts


def test_a_near_car_resets_the_consecutive_count() -> None:
    policy = TTCPolicy(EpisodeConfig())
    policy.reset(_path(), np.random.default_rng(0))
    far, near = (car(-90.0, 13.0),), (car(-30.0, 13.0),)
    for cars in (far, near, far):
        _, info = _decide(policy, cars)
        assert info["phase"] == "waiting"


def test_idm_brakes_behind_a_slow_leader() -> None:
    assert idm_accel(10.0, math.inf, 0.0, 13.88) > 0
    assert idm_accel(10.0, 8.0, 0.0, 13.88) < -2.0
