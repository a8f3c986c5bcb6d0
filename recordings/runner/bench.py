"""What recording costs: wall-time overhead against the same episodes unrecorded, file sizes, and
resident memory over many episodes in one process (the rerun per-recording leak, cleaned up)."""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from intersect.config import EpisodeConfig
from intersect.episode import Recorder, run_episode
from intersect.seeds import episode_seed
from recordings.format.mcap_writer import McapRecorder
from recordings.format.memory import MemoryRecorder
from recordings.rerun.recorder import RerunRecorder

RecorderFactory = Callable[[Path, str], list[Recorder]]
TARGET = 0.10  # the budget: recording costs under 10% of a POMCP episode's wall time


def no_recorders(root: Path, name: str) -> list[Recorder]:
    return []


def mcap_only(root: Path, name: str) -> list[Recorder]:
    return [McapRecorder(root / f"{name}.mcap")]


def mcap_and_rrd(root: Path, name: str) -> list[Recorder]:
    return [RerunRecorder(root / f"{name}.rrd"), McapRecorder(root / f"{name}.mcap")]


VARIANTS: dict[str, RecorderFactory] = {"bare": no_recorders, "mcap": mcap_only, "mcap+rrd": mcap_and_rrd}


@dataclass
class OverheadReport:
    """Two measures of one cost. In the loop: the same episodes run with and without recorders,
    (recorded - bare) / bare; it sees every indirect cost, but on a shared machine the same
    episode's own time moves by 10-50% from one run to the next (the planner's deterministic work
    took 1.07-1.59 s in five runs), so its interval is wide. Replayed: the writers' own work
    (begin, every on_step, end with its fsync and rename) on each episode's captured StepRecords,
    right after that episode's bare run, median of `repeats`, over the bare episode's time:
    deterministic work measured beside its denominator, so precise, but blind to what the writers
    cost the loop indirectly (caches, garbage collection). Intervals: 95% bootstrap over episodes."""

    policy: str
    scenario: str
    episodes: int
    steps: int
    bare_episode_s: float  # mean wall time of an unrecorded episode
    wall_s: dict[str, float]  # variant -> total wall time over the episodes, recorders' end() included
    overhead: dict[str, float]  # variant -> (wall - bare) / bare
    overhead_ci: dict[str, list[float]]
    cpu_s: dict[str, float]  # variant -> this process's CPU time over the episodes (all its threads)
    cpu_overhead: dict[str, float]  # variant -> (cpu - bare) / bare
    cpu_overhead_ci: dict[str, list[float]]
    writer_ms: dict[str, float]  # variant -> replayed writer wall time per episode, ms
    writer_fraction: dict[str, float]  # variant -> replayed writer time / bare episode wall time
    writer_fraction_ci: dict[str, list[float]]
    mcap_bytes_per_episode: float
    rrd_bytes_per_episode: float
    mcap_bytes_per_step: float
    rrd_bytes_per_step: float
    target: float = TARGET

    def meets_target(self, variant: str = "mcap+rrd") -> bool:
        """The writers' own work under the target (its whole interval), and the loop's measure not
        significantly above it (its interval reaches below the target)."""
        return self.writer_fraction_ci[variant][1] < self.target and self.overhead_ci[variant][0] < self.target

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "meets_target": self.meets_target()}


def _timed(config: EpisodeConfig, seed: int, recorders: list[Recorder]) -> tuple[float, float, int]:
    start, cpu = time.perf_counter(), time.process_time()
    result = run_episode(config, seed, recorders, episode_id="bench")
    return time.perf_counter() - start, time.process_time() - cpu, result.steps


def replay(recorders: list[Recorder], capture: MemoryRecorder) -> float:
    """Wall seconds the recorders take over a captured episode, as the loop would call them."""
    assert capture.header is not None and capture.result is not None
    start = time.perf_counter()
    for r in recorders:
        r.begin(capture.header)
    for record in capture.records:
        for r in recorders:
            r.on_step(record)
    for r in recorders:
        r.end(capture.result)
    return time.perf_counter() - start


def bootstrap_ratio(recorded: np.ndarray, bare: np.ndarray, seed: int, resamples: int = 2000,
                    offset: float = 1.0) -> list[float]:
    """95% percentile interval of sum(recorded) / sum(bare) - offset over episodes resampled in pairs."""
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(bare), size=(resamples, len(bare)))
    ratios = recorded[picks].sum(axis=1) / bare[picks].sum(axis=1) - offset
    return [float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))]


def measure_overhead(config: EpisodeConfig, episodes: int, run_seed: int = 0, repeats: int = 3) -> OverheadReport:
    """Each episode run once per variant, variants interleaved so that drift in the machine's speed
    falls on all of them alike, in alternating order (forwards, then backwards) so that no variant
    always runs first or last; then, at once, the writers replayed `repeats` times over that
    episode's StepRecords. The first, warm-up episode (imports, JIT) is not counted."""
    wall = {v: np.zeros(episodes) for v in VARIANTS}
    cpu = {v: np.zeros(episodes) for v in VARIANTS}
    recorded = [v for v in VARIANTS if v != "bare"]
    writer = {v: np.zeros(episodes) for v in recorded}
    sizes = {"mcap": 0, "rrd": 0}
    steps = 0
    with tempfile.TemporaryDirectory(prefix="intersect-bench-") as tmp:
        root = Path(tmp)
        warmup = episode_seed(run_seed, 10_000)
        run_episode(config, warmup, mcap_and_rrd(root, "warmup"))
        replay(mcap_and_rrd(root, "warmup-replay"), _capture(config, warmup))
        for index in range(episodes):
            seed = episode_seed(run_seed, index)
            order = list(VARIANTS) if index % 2 == 0 else list(VARIANTS)[::-1]
            capture = MemoryRecorder()
            for variant in order:
                recorders = VARIANTS[variant](root, f"{variant}-{index}")
                if variant == "mcap+rrd":  # the .rrd writer keeps every record anyway: nothing added
                    recorders.append(capture)
                wall[variant][index], cpu[variant][index], steps_here = _timed(config, seed, recorders)
            steps += steps_here
            sizes["mcap"] += (root / f"mcap+rrd-{index}.mcap").stat().st_size
            sizes["rrd"] += (root / f"mcap+rrd-{index}.rrd").stat().st_size
            for variant in (recorded if index % 2 == 0 else recorded[::-1]):
                writer[variant][index] = float(np.median([
                    replay(VARIANTS[variant](root, f"replay-{variant}-{index}-{k}"), capture) for k in range(repeats)]))
            for path in root.glob(f"*-{index}*"):  # the disk holds one episode's files at a time
                path.unlink()
    bare_wall, bare_cpu = wall["bare"].sum(), cpu["bare"].sum()
    return OverheadReport(
        config.policy, config.scenario, episodes, steps, bare_wall / episodes,
        {v: float(wall[v].sum()) for v in VARIANTS},
        {v: float(wall[v].sum() / bare_wall - 1) for v in recorded},
        {v: bootstrap_ratio(wall[v], wall["bare"], run_seed) for v in recorded},
        {v: float(cpu[v].sum()) for v in VARIANTS},
        {v: float(cpu[v].sum() / bare_cpu - 1) for v in recorded},
        {v: bootstrap_ratio(cpu[v], cpu["bare"], run_seed) for v in recorded},
        {v: 1e3 * float(writer[v].mean()) for v in recorded},
        {v: float(writer[v].sum() / bare_wall) for v in recorded},
        {v: bootstrap_ratio(writer[v], wall["bare"], run_seed, offset=0.0) for v in recorded},
        sizes["mcap"] / episodes, sizes["rrd"] / episodes, sizes["mcap"] / steps, sizes["rrd"] / steps)


def _capture(config: EpisodeConfig, seed: int) -> MemoryRecorder:
    capture = MemoryRecorder()
    run_episode(config, seed, [capture], episode_id="bench")
    return capture


def rss_mib() -> float:
    """This process's resident set size, MiB (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def measure_rss(config: EpisodeConfig, episodes: int, every: int = 50,
                progress: Callable[[dict[str, float]], None] | None = None) -> list[dict[str, float]]:
    """RSS and thread count every `every` episodes, all recorded (.mcap + .rrd) in this process;
    each episode's files are deleted once written so the disk stays empty."""
    samples = []
    with tempfile.TemporaryDirectory(prefix="intersect-rss-") as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        for index in range(episodes + 1):
            if index % every == 0:
                sample = {"episodes": index, "rss_mib": rss_mib(), "threads": threading.active_count(),
                          "os_threads": _os_threads(), "elapsed_s": time.perf_counter() - start}
                samples.append(sample)
                if progress is not None:
                    progress(sample)
            if index == episodes:
                break
            run_episode(config, episode_seed(1, index), mcap_and_rrd(root, "ep"))
            for path in root.iterdir():
                path.unlink()
    return samples


def _os_threads() -> int:
    return len(list(Path("/proc/self/task").iterdir()))
