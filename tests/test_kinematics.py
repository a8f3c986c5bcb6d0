"""Kinematics written once: each concept that crosses the numba boundary (box corners, the
separating-axis test, the pose on the path, time to a line, IDM) is defined in intersect/kinematics.py
and only called elsewhere, and the paper's constants are defined in intersect/paper.py only. Then the
shared functions themselves: clearance, the pose convention, IDM's limits."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from intersect import kinematics, paper
from intersect.config import EpisodeConfig
from intersect.planner.synthetic import turn_path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("intersect", "recordings", "analysis", "cli", "scripts")
SHARED = ("box_corners", "boxes_overlap", "path_pose", "path_poses", "centre_behind", "closing_speed", "time_to_line",
          "idm_accel")
# the names the concepts had where they were written a second or third time
RETIRED = ("quads_overlap", "rectangles_overlap", "rectangle_overlap", "_separated_along_edges", "chord_pose")
PAPER_NAMES = ("PAPER_ERROR_M", "PAPER_HORIZON", "PAPER_HORIZON_S", "PAPER_DENSITY", "PAPER_THRESHOLD", "HORIZON",
               "PREDICTION_ERROR_M", "PREDICTION_HORIZON", "DENSITY", "TTC_THRESHOLD")


def sources() -> dict[Path, ast.Module]:
    return {path: ast.parse(path.read_text(), str(path)) for package in PACKAGES
            for path in sorted((ROOT / package).rglob("*.py"))}


def calls_shared(function: ast.FunctionDef, name: str) -> bool:
    """Does the function's body call kinematics' function of this name (`kinematics.name(...)`)?"""
    return any(isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == name
               and isinstance(node.func.value, ast.Name) and node.func.value.id == "kinematics"
               for node in ast.walk(function))


def test_each_kinematic_concept_is_defined_once_and_elsewhere_only_called() -> None:
    own = ROOT / "intersect" / "kinematics.py"
    defined: dict[str, list[Path]] = {}
    for path, tree in sources().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and node.name in SHARED + RETIRED:
                assert node.name not in RETIRED, f"{path}: {node.name} is kinematics.boxes_overlap written again"
                if path != own:  # an adapter of the same name (the TTC rule's) must delegate
                    assert calls_shared(node, node.name), f"{path}: {node.name} written again, not called"
                else:
                    defined.setdefault(node.name, []).append(path)
    assert {name: len(paths) for name, paths in defined.items()} == dict.fromkeys(SHARED, 1)


def test_the_papers_constants_are_defined_in_one_module() -> None:
    own = ROOT / "intersect" / "paper.py"
    for path, tree in sources().items():
        for node in ast.walk(tree):
            if path != own and isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
                names = {t.id for t in node.targets if isinstance(t, ast.Name)}
                assert not names & set(PAPER_NAMES), f"{path}:{node.lineno}: {names} is a paper constant"
            if path != own and isinstance(node, ast.Constant) and node.value == paper.PREDICTION_ERROR_M:
                raise AssertionError(f"{path}:{node.lineno}: 2.15 m is paper.PREDICTION_ERROR_M")
    defaults = EpisodeConfig()
    assert (defaults.world.density, defaults.ttc.threshold) == (paper.DENSITY, paper.TTC_THRESHOLD)
    assert paper.PREDICTION_HORIZON * paper.PREDICTION_STEP == 2.5


def test_time_to_line_counts_the_clearance() -> None:
    # 40 m left of the line, closing at 10 m/s: 4 s to the line, 3.5 s to within 5 m of it
    assert kinematics.time_to_line(40.0, -10.0, 0.0) == pytest.approx(4.0)
    assert kinematics.time_to_line(40.0, -10.0, 5.0) == pytest.approx(3.5)
    assert kinematics.time_to_line(-40.0, 10.0, 5.0) == pytest.approx(3.5)  # from the right
    assert kinematics.time_to_line(40.0, 10.0, 0.0) == math.inf  # moving away
    assert kinematics.time_to_line(40.0, -0.5 * 0.1, 0.0) == math.inf  # slower than CLOSING_EPS
    assert kinematics.time_to_line(3.0, 10.0, 5.0) == 0.0  # within the clearance, even moving away


def test_the_pose_is_half_a_length_behind_the_front_along_the_chord() -> None:
    path = turn_path("left")
    length = 4.5
    for s in np.linspace(5.0, path.s_exit, 7):
        fx, fy, _ = path.pose(s)
        bx, by, _ = path.pose(s - length)
        x, y, c, sn = kinematics.path_pose(fx, fy, bx, by, length)
        assert math.hypot(c, sn) == pytest.approx(1.0)
        assert (fx - x, fy - y) == pytest.approx((0.5 * length * c, 0.5 * length * sn))
        assert math.atan2(sn, c) == pytest.approx(math.atan2(fy - by, fx - bx))
        bodies = path.body(np.array([s]), length)
        assert (float(bodies[0][0]), float(bodies[1][0])) == pytest.approx((x, y), abs=1e-12)
    # on the turn the chord is shorter than the car: the midpoint convention would sit elsewhere
    s = 0.5 * (path.s_entry + path.s_exit)
    (fx, fy, _), (bx, by, _) = path.pose(s), path.pose(s - length)
    x, y, _, _ = kinematics.path_pose(fx, fy, bx, by, length)
    assert math.hypot(x - 0.5 * (fx + bx), y - 0.5 * (fy + by)) > 0.005


def test_a_front_at_the_paths_first_point_has_no_pose_and_divides_by_nothing() -> None:
    import warnings

    path = turn_path("right")
    length = 4.5
    fx, fy = path.x, path.y  # every front on the path; the first one's back is clamped onto it
    bx, by = np.interp(path.s - length, path.s, path.x), np.interp(path.s - length, path.s, path.y)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "invalid value encountered in divide" would raise here
        poses = kinematics.path_poses(fx, fy, bx, by, length)
        bodies = path.body(path.s, length)
    assert all(math.isnan(v[0]) for v in poses) and math.isnan(bodies[2][0])  # no chord: no heading
    with np.errstate(invalid="ignore"):
        divided = kinematics.path_pose.py_func(fx, fy, bx, by, length)  # the division, as it was
    for new, old in zip(poses, divided, strict=True):
        assert np.array_equal(new[1:], old[1:])  # elsewhere bit for bit the pose it was


def test_idm_free_road_and_a_standing_leader() -> None:
    free = kinematics.idm_accel(0.0, 13.88, math.inf, 0.0, 2.0, 4.0, 1.0, 2.0, 4.0)
    assert free == pytest.approx(2.0)  # from rest on a free road: the maximum acceleration
    assert kinematics.idm_accel(13.88, 13.88, math.inf, 0.0, 2.0, 4.0, 1.0, 2.0, 4.0) == pytest.approx(0.0)
    assert kinematics.idm_accel(10.0, 13.88, 8.0, 0.0, 2.0, 4.0, 1.0, 2.0, 4.0) < -2.0  # brake for it
    # a faster leader: the desired gap never falls below the standstill gap s0
    assert kinematics.idm_accel(5.0, 13.88, 2.0, 20.0, 2.0, 4.0, 1.0, 2.0, 4.0) == pytest.approx(
        2.0 * (1.0 - (5.0 / 13.88) ** 4 - 1.0))
