"""numba's on-disk cache never runs an old model: after an edit to model/step.py, the planner's compiled
search (pomcp_search.py, which inlines the model) is recompiled, wherever numba keeps its cache."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import intersect

ROOT_Q = """
import json
import intersect
from intersect.config import EpisodeConfig
from intersect.planner.synthetic import six_track_belief, turn_path
from intersect.policies.pomcp import plan
config = EpisodeConfig(policy="pomcp")
path = turn_path("right")
decision = plan(six_track_belief(path, config), path, config, seed=1)
print(json.dumps({"package": intersect.__file__, "q": decision.info["q"]}))
"""
STEP_REWARD = "        reward = actions[a, COST]\n"


def root_q(src: Path, cache: Path) -> tuple[str, list[float]]:
    env = {**os.environ, "PYTHONPATH": str(src), "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", ROOT_Q], env=env, cwd=src, capture_output=True, text=True,
                         check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return result["package"], result["q"]


def test_an_edit_to_the_model_takes_effect_with_numba_cache_dir_set(tmp_path: Path) -> None:
    src, cache = tmp_path / "src", tmp_path / "numba-cache"
    shutil.copytree(Path(intersect.__file__).parent, src / "intersect", ignore=shutil.ignore_patterns("__pycache__"))
    package, before = root_q(src, cache)
    assert Path(package).is_relative_to(src)  # the copy ran, not the installed package
    compiled = list(cache.glob("planner_*/pomcp_search.*.nbi"))
    assert compiled, "numba cached the search under NUMBA_CACHE_DIR"
    model = src / "intersect" / "planner" / "model" / "step.py"
    text = model.read_text()
    assert text.count(STEP_REWARD) == 1  # the model's reward of every simulated step
    model.write_text(text.replace(STEP_REWARD, "        reward = actions[a, COST] + 10000.0\n"))
    _, after = root_q(src, cache)
    assert max(after) > max(before) + 1000.0, (before, after)  # the old compiled model would give `before`
