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

from intersect.config import EpisodeConfig
from intersect.episode import Recorder, run_episode
from intersect.seeds import episode_seed
from recordings.mcap_writer import McapRecorder
from recordings.rerun_writer import RerunRecorder

RecorderFactory = Callable[[Path, str], list[Recorder]]


def no_recorders(root: Path, name: str) -> list[Recorder]:
    return []


def mcap_only(root: Path, name: str) -> list[Recorder]:
    return [McapRecorder(root / f"{name}.mcap")]


def mcap_and_rrd(root: Path, name: str) -> list[Recorder]:
    return [RerunRecorder(root / f"{name}.rrd"), McapRecorder(root / f"{name}.mcap")]


VARIANTS: dict[str, RecorderFactory] = {"bare": no_recorders, "mcap": mcap_only, "mcap+rrd": mcap_and_rrd}


@dataclass
class OverheadReport:
    policy: str
    scenario: str
    episodes: int
    steps: int
    wall_s: dict[str, float]  # variant -> total wall time over the episodes, recorders' end() included
    overhead: dict[str, float]  # variant -> (wall - bare) / bare
    cpu_s: dict[str, float]  # variant -> this process's CPU time over the episodes (all its threads)
    cpu_overhead: dict[str, float]  # variant -> (cpu - bare) / bare: less moved by a shared machine
    mcap_bytes_per_episode: float
    rrd_bytes_per_episode: float
    mcap_bytes_per_step: float
    rrd_bytes_per_step: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _timed(config: EpisodeConfig, seed: int, recorders: list[Recorder]) -> tuple[float, float, int]:
    start, cpu = time.perf_counter(), time.process_time()
    result = run_episode(config, seed, recorders, episode_id="bench")
    return time.perf_counter() - start, time.process_time() - cpu, result.steps


def measure_overhead(config: EpisodeConfig, episodes: int, run_seed: int = 0) -> OverheadReport:
    """Each episode run once per variant, variants interleaved so that drift in the machine's speed
    falls on all of them alike, in alternating order (forwards, then backwards) so that no variant
    always runs first or last; the first, warm-up episode (imports, JIT) is not counted."""
    wall = dict.fromkeys(VARIANTS, 0.0)
    cpu = dict.fromkeys(VARIANTS, 0.0)
    sizes = {"mcap": 0, "rrd": 0}
    steps = 0
    with tempfile.TemporaryDirectory(prefix="intersect-bench-") as tmp:
        root = Path(tmp)
        run_episode(config, episode_seed(run_seed, 10_000), mcap_and_rrd(root, "warmup"))
        for index in range(episodes):
            seed = episode_seed(run_seed, index)
            order = list(VARIANTS) if index % 2 == 0 else list(VARIANTS)[::-1]
            for variant in order:
                seconds, cpu_seconds, steps_here = _timed(config, seed, VARIANTS[variant](root, f"{variant}-{index}"))
                wall[variant] += seconds
                cpu[variant] += cpu_seconds
            steps += steps_here
            sizes["mcap"] += (root / f"mcap+rrd-{index}.mcap").stat().st_size
            sizes["rrd"] += (root / f"mcap+rrd-{index}.rrd").stat().st_size
    overhead = {v: (wall[v] - wall["bare"]) / wall["bare"] for v in VARIANTS if v != "bare"}
    cpu_overhead = {v: (cpu[v] - cpu["bare"]) / cpu["bare"] for v in VARIANTS if v != "bare"}
    return OverheadReport(config.policy, config.scenario, episodes, steps, wall, overhead, cpu, cpu_overhead,
                          sizes["mcap"] / episodes, sizes["rrd"] / episodes, sizes["mcap"] / steps,
                          sizes["rrd"] / steps)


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
