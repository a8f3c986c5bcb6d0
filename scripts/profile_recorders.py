"""Where a recorder's time goes, and whether a change made it cheaper: replay captured episodes.

Runs `--episodes` episodes once keeping every StepRecord (the world, sensor, belief and planner are
then out of the picture), and replays them `--repeats` times through the writers:

- by phase (default): the .mcap and .rrd writers' begin / on_step / end, and the .rrd's end()
  phase by phase, medians per episode beside the bare episode's own time;
- `--against REV`: the .rrd and .mcap writers of git revision REV against the working tree's,
  alternating which runs first, so that the machine's drift falls on both alike.

Timings of one run on one machine: compare the rows with each other, not with another run's (this
machine's speed moves by 10-30% between runs).

    .venv/bin/python scripts/profile_recorders.py --policy pomcp --episodes 8 --repeats 5
    .venv/bin/python scripts/profile_recorders.py --against HEAD~1
"""

from __future__ import annotations

import argparse
import importlib
import io
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

warnings.filterwarnings("ignore", message=".*pyarrow.*")

from intersect.config import EpisodeConfig, with_overrides  # noqa: E402
from intersect.episode import Recorder, run_episode  # noqa: E402
from intersect.seeds import episode_seed  # noqa: E402
from recordings.format import mcap_writer  # noqa: E402
from recordings.format.memory import MemoryRecorder  # noqa: E402
from recordings.rerun import buffer, private_api, recorder  # noqa: E402
from recordings.runner.bench import replay  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PHASES: dict[str, list[float]] = defaultdict(list)
RRD_PHASES = {recorder: ("build_buffer", "save_with_blueprint", "log_static_map", "send_buffer", "send_metadata",
                         "_fsync"),
              buffer: ("send_shapes", "send_scalars"), private_api: ("cleanup_recordings",)}  # where each is called


@contextmanager
def phase(name: str) -> Iterator[None]:
    start = time.perf_counter()
    yield
    PHASES[name].append(time.perf_counter() - start)


def instrument() -> None:
    """Wrap the .rrd writer's end() phases so that each one's time is kept."""
    for module, names in RRD_PHASES.items():
        for name in names:
            original = getattr(module, name)

            def timed(*args: Any, _original: Any = original, _name: str = name, **kwargs: Any) -> Any:
                with phase(f"rrd.{_name}"):
                    return _original(*args, **kwargs)

            setattr(module, name, timed)


def replay_phases(writer: Any, capture: MemoryRecorder, label: str) -> None:
    assert capture.header is not None and capture.result is not None
    with phase(f"{label}.begin"):
        writer.begin(capture.header)
    with phase(f"{label}.on_step"):
        for record in capture.records:
            writer.on_step(record)
    with phase(f"{label}.end"):
        writer.end(capture.result)


def by_phase(captures: list[MemoryRecorder], repeats: int, root: Path) -> None:
    instrument()
    replay_phases(recorder.RerunRecorder(root / "warm.rrd"), captures[0], "warm")
    PHASES.clear()
    for repeat in range(repeats):
        for index, capture in enumerate(captures):
            replay_phases(mcap_writer.McapRecorder(root / f"{repeat}-{index}.mcap"), capture, "mcap")
            replay_phases(recorder.RerunRecorder(root / f"{repeat}-{index}.rrd"), capture, "rrd")


def writers_at(revision: str) -> tuple[ModuleType, ModuleType]:
    """The .rrd and .mcap writer modules of `revision`: its `recordings` package, extracted and
    imported beside the worktree's (whose modules are put back in sys.modules afterwards)."""
    folder = Path(tempfile.mkdtemp(prefix="intersect-ab-"))
    archive = subprocess.run(["git", "archive", revision, "recordings"], cwd=ROOT, check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    rrd_module = "recordings.rerun.recorder" if (folder / "recordings/rerun/recorder.py").is_file() \
        else "recordings.rerun_writer"  # the single-module writer before the split
    mcap_module = "recordings.format.mcap_writer" if (folder / "recordings/format/mcap_writer.py").is_file() \
        else "recordings.mcap_writer"  # the format before it was a sub-package
    saved = _pop_recordings()
    sys.path.insert(0, str(folder))
    try:
        return importlib.import_module(rrd_module), importlib.import_module(mcap_module)
    finally:
        sys.path.remove(str(folder))
        _pop_recordings()
        sys.modules.update(saved)


def _pop_recordings() -> dict[str, ModuleType]:
    names = [name for name in sys.modules if name == "recordings" or name.startswith("recordings.")]
    return {name: sys.modules.pop(name) for name in names}


def against(captures: list[MemoryRecorder], repeats: int, root: Path, revision: str) -> None:
    old_rrd, old_mcap = writers_at(revision)
    writers: dict[str, Callable[[Path], Recorder]] = {
        f"rrd@{revision}": lambda p: old_rrd.RerunRecorder(p.with_suffix(".rrd")),
        "rrd@worktree": lambda p: recorder.RerunRecorder(p.with_suffix(".rrd")),
        f"mcap@{revision}": lambda p: old_mcap.McapRecorder(p.with_suffix(".mcap")),
        "mcap@worktree": lambda p: mcap_writer.McapRecorder(p.with_suffix(".mcap")),
    }
    for name, make in writers.items():  # warm-up: caches built once per process
        replay([make(root / f"warm-{name}")], captures[0])
    for repeat in range(repeats):
        for index, capture in enumerate(captures):
            names = list(writers) if (repeat + index) % 2 == 0 else list(writers)[::-1]
            for name in names:
                PHASES[name].append(replay([writers[name](root / f"{name}-{repeat}-{index}")], capture))
    sizes = {name: statistics.mean(p.stat().st_size for p in root.glob(f"{name}-0-*.*")) for name in writers}
    for name in writers:
        print(f"{name:24s} size {sizes[name] / 1024:7.1f} KiB/episode")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="pomcp")
    parser.add_argument("--scenario", default="right")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--against", metavar="REV", help="A/B the writers of git revision REV against the worktree")
    args = parser.parse_args()
    config = with_overrides(EpisodeConfig(), {"policy": args.policy, "scenario": args.scenario})
    run_episode(config, episode_seed(0, 10_000))  # warm-up: imports, JIT
    captures, bare = [], []
    for index in range(args.episodes):
        capture = MemoryRecorder()
        start = time.perf_counter()
        run_episode(config, episode_seed(0, index), [capture], episode_id=f"ep-{index:05d}")
        bare.append(time.perf_counter() - start)
        captures.append(capture)
    with tempfile.TemporaryDirectory(prefix="intersect-profile-") as tmp:
        if args.against:
            against(captures, args.repeats, Path(tmp), args.against)
        else:
            by_phase(captures, args.repeats, Path(tmp))
    per_episode = statistics.mean(bare)
    steps = statistics.mean(len(c.records) for c in captures)
    print(f"bare episode: {per_episode * 1e3:.1f} ms mean over {args.episodes}, {steps:.0f} steps")
    print(f"{'phase':32s} {'median ms':>10s} {'% of bare':>10s}")
    for name, values in PHASES.items():
        med = statistics.median(values)
        print(f"{name:32s} {med * 1e3:10.2f} {100 * med / per_episode:9.1f}%")


if __name__ == "__main__":
    main()
