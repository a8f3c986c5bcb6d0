"""The golden test: the fixed episodes of tests/golden.py, recorded by this checkout, give
byte-identical analysis outputs and the same recording content as the committed tests/golden/.
A behaviour-preserving change keeps this green; a behaviour change regenerates the set
(`python -m tests.golden --write`) in a commit of its own that says why."""

from __future__ import annotations

import difflib
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.golden import GOLDEN, WALL_CLOCK, mcap_content, produce
from tests.mcap_edit import rewrite_mcap

GOLDEN_FILES = sorted(p.name for p in GOLDEN.iterdir())


@pytest.fixture(scope="module")
def produced_at(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("golden")


@pytest.fixture(scope="module")
def produced(produced_at: Path) -> dict[str, str]:
    return produce(produced_at)


def test_the_golden_set_covers_every_policy_and_turn() -> None:
    content = json.loads((GOLDEN / "content.json").read_text())
    runs = {key.split("/")[0] for key in content}
    assert runs == {f"{p}-{s}" for p in ("pomcp", "pomcpow", "ttc", "random") for s in ("left", "right")}
    assert {"metrics.json", "failures.json", "prediction.json", "compare.json", "content.json"} <= set(GOLDEN_FILES)


@pytest.mark.parametrize("name", GOLDEN_FILES)
def test_outputs_are_byte_identical_to_the_golden_set(produced: dict[str, str], name: str) -> None:
    expected = (GOLDEN / name).read_text()
    got = produced[name]
    if got != expected:
        diff = "".join(difflib.unified_diff(expected.splitlines(True), got.splitlines(True), "golden", "now", n=1))
        pytest.fail(f"{name} differs from tests/golden/{name}:\n{diff[:4000]}")


def move_first_truth(topic: str, data: bytes) -> bytes:
    """The episode's first /truth message with the ego 0.1 mm further along its path."""
    if topic != "/truth":
        return data
    body = json.loads(data)
    if body["step"] == 0:
        body["ego"]["s"] += 1e-4
    return json.dumps(body).encode()


def test_the_content_digest_sees_content_and_ignores_the_clock(produced: dict[str, str], produced_at: Path,
                                                               tmp_path: Path) -> None:
    episode = produced_at / "ttc-left" / "episodes" / "ep-00000.mcap"
    original = mcap_content(episode)
    rewrite_mcap(episode, tmp_path / "same.mcap")
    rewrite_mcap(episode, tmp_path / "clock.mcap", header={"started_at": "1.0", "git_commit": "0" * 40})
    rewrite_mcap(episode, tmp_path / "moved.mcap", edit=move_first_truth)
    assert mcap_content(tmp_path / "same.mcap") == original
    assert mcap_content(tmp_path / "clock.mcap") == original
    assert mcap_content(tmp_path / "moved.mcap") != original


def test_a_key_left_out_of_the_content_is_one_added_to_the_config(produced: dict[str, str], produced_at: Path,
                                                                  tmp_path: Path) -> None:
    """`--check KEY`: a recording whose config gained a field reads as the same content once that
    key is left out, and as different content otherwise. (`produced` records the episodes: under
    xdist this test may be the first of its module on a worker.)"""
    episode = produced_at / "ttc-left" / "episodes" / "ep-00000.mcap"
    with open(episode, "rb") as f:
        config = json.loads(next(dict(m.metadata) for m in make_reader(f).iter_metadata()
                                 if "config" in m.metadata)["config"])
    config["pomcpow"]["drivers"]["a_new_field"] = 1.0
    rewrite_mcap(episode, tmp_path / "grown.mcap", header={"config": json.dumps(config)})
    assert mcap_content(tmp_path / "grown.mcap") != mcap_content(episode)
    assert mcap_content(tmp_path / "grown.mcap", WALL_CLOCK | {"a_new_field"}) == mcap_content(episode)
