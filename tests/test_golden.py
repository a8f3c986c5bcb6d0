"""The golden test: the fixed episodes of tests/golden.py, recorded by this checkout, give
byte-identical analysis outputs and the same recording content as the committed tests/golden/,
under each OpenBLAS kernel of tests.golden.KERNELS (in child processes). The recordings' floats
that come out of the IMM belief are compared to a relative tolerance (a BLAS kernel moves their
last bits); everything else, decisions and outcomes included, exactly.
A behaviour-preserving change keeps this green; a behaviour change regenerates the set
(`python -m tests.golden --write`) in a commit of its own that says why."""

from __future__ import annotations

import difflib
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.golden import (
    FLOAT_TOLERANCE,
    GOLDEN,
    KERNELS,
    WALL_CLOCK,
    blas_kernel,
    compare,
    differences,
    fingerprint,
    mcap_content,
    produce,
    same_floats,
)
from tests.mcap_edit import rewrite_mcap

GOLDEN_FILES = sorted(p.name for p in GOLDEN.iterdir())


def has_avx2() -> bool:
    cpuinfo = Path("/proc/cpuinfo")
    return cpuinfo.exists() and any(line.startswith("flags") and " avx2" in line
                                    for line in cpuinfo.read_text().splitlines())


def test_the_golden_set_covers_every_policy_and_turn() -> None:
    content = json.loads((GOLDEN / "content.json").read_text())
    runs = {key.split("/")[0] for key in content}
    assert runs == {f"{p}-{s}" for p in ("pomcp", "pomcpow", "ttc", "random") for s in ("left", "right")}
    assert {"metrics.json", "failures.json", "prediction.json", "compare.json", "content.json"} <= set(GOLDEN_FILES)


@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_the_golden_set_is_reproduced_under_each_blas_kernel(kernel: str, tmp_path: Path) -> None:
    """Analysis outputs byte for byte, recordings by their content records, under this kernel."""
    if kernel == "Haswell" and not has_avx2():
        pytest.skip("this CPU has no avx2, so OpenBLAS cannot run its Haswell kernel here")
    env = KERNELS[kernel]
    files, records = produce(tmp_path, env)
    verdicts = compare(files, records)
    wrong = {name: verdict for name, verdict in verdicts.items() if verdict}
    if wrong:
        report = [f"under {blas_kernel(env)}:"] + [f"{name}: {verdict}" for name, verdict in sorted(wrong.items())]
        for name in sorted(set(wrong) & set(files)):
            expected = (GOLDEN / name).read_text()
            diff = difflib.unified_diff(expected.splitlines(True), files[name].splitlines(True), "golden", "now", n=1)
            report.append("".join(diff)[:2000])
        pytest.fail("\n".join(report)[:8000])


def test_the_kernel_of_each_leg_is_the_one_asked_for() -> None:
    """The Haswell leg really runs OpenBLAS's Haswell kernel (else it would test nothing new)."""
    if not has_avx2():
        pytest.skip("this CPU has no avx2, so OpenBLAS cannot run its Haswell kernel here")
    assert "Haswell" in blas_kernel(KERNELS["Haswell"])
    assert blas_kernel(KERNELS["default"]).startswith("openblas")


def move_first_truth(topic: str, data: bytes) -> bytes:
    """The episode's first /truth message with the ego 0.1 mm further along its path."""
    if topic != "/truth":
        return data
    body = json.loads(data)
    if body["step"] == 0:
        body["ego"]["s"] += 1e-4
    return json.dumps(body).encode()


def move_first_track(metres: float) -> Callable[[str, bytes], bytes]:
    """The first track's estimated x in the episode's first /belief message with a track, moved."""
    done = []

    def edit(topic: str, data: bytes) -> bytes:
        if topic != "/belief" or done:
            return data
        body = json.loads(data)
        if not body["tracks"]:
            return data
        body["tracks"][0]["mean"][0] += metres
        done.append(body["step"])
        return json.dumps(body).encode()
    return edit


def ttc_episode(ttc_run: Path) -> Path:
    return ttc_run / "episodes" / "ep-00000.mcap"


def test_the_content_digest_sees_content_and_ignores_the_clock(ttc_run: Path, tmp_path: Path) -> None:
    episode = ttc_episode(ttc_run)
    original = mcap_content(episode)
    rewrite_mcap(episode, tmp_path / "same.mcap")
    rewrite_mcap(episode, tmp_path / "clock.mcap", header={"started_at": "1.0", "git_commit": "0" * 40})
    rewrite_mcap(episode, tmp_path / "moved.mcap", edit=move_first_truth)
    assert mcap_content(tmp_path / "same.mcap") == original
    assert mcap_content(tmp_path / "clock.mcap") == original
    assert differences(original, mcap_content(tmp_path / "moved.mcap")) == ["exact"]


def test_belief_floats_pass_last_bit_noise_and_fail_a_real_change(ttc_run: Path, tmp_path: Path) -> None:
    """A track's estimate moved by a nanometre (some 10^4 times what another BLAS kernel does to it)
    reads as the same content; moved by a millimetre, as different, in that field only."""
    episode = ttc_episode(ttc_run)
    original = mcap_content(episode)
    rewrite_mcap(episode, tmp_path / "noise.mcap", edit=move_first_track(1e-9))
    rewrite_mcap(episode, tmp_path / "moved.mcap", edit=move_first_track(1e-3))
    noisy, moved = mcap_content(tmp_path / "noise.mcap"), mcap_content(tmp_path / "moved.mcap")
    assert noisy["floats"] != original["floats"]  # the noise is there, and seen
    assert differences(original, noisy) == []
    assert differences(original, moved) == ["/belief.tracks[].mean[]"]


@pytest.mark.parametrize(("a", "b", "same"), [
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], True),
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0 * (1 + 1e-15)], True),
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0 * (1 + 1e-6)], False),
    ([1.0, 2.0, 3.0], [1.0, 3.0, 2.0], False),  # the same values in another order
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0, 0.0], False),  # one float more
    ([1.0, -1.0], [-1.0, 1.0], False),  # sums to zero either way
    ([0.0, 0.0], [0.0, 0.0], True),
])
def test_float_fingerprints(a: list[float], b: list[float], same: bool) -> None:
    assert same_floats(fingerprint(a), fingerprint(b), FLOAT_TOLERANCE) is same


def test_a_key_left_out_of_the_content_is_one_added_to_the_config(ttc_run: Path, tmp_path: Path) -> None:
    """`--check KEY`: a recording whose config gained a field reads as the same content once that
    key is left out, and as different content otherwise."""
    episode = ttc_episode(ttc_run)
    with open(episode, "rb") as f:
        config = json.loads(next(dict(m.metadata) for m in make_reader(f).iter_metadata()
                                 if "config" in m.metadata)["config"])
    config["pomcpow"]["drivers"]["a_new_field"] = 1.0
    rewrite_mcap(episode, tmp_path / "grown.mcap", header={"config": json.dumps(config)})
    assert mcap_content(tmp_path / "grown.mcap") != mcap_content(episode)
    assert mcap_content(tmp_path / "grown.mcap", WALL_CLOCK | {"a_new_field"}) == mcap_content(episode)
