"""A run directory: manifest.json (config, seeds, versions, one entry per episode) + episodes/."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, overload

from intersect.config import EpisodeConfig, to_dict
from intersect.seeds import MAX_SEED, episode_seed  # noqa: F401 - MAX_SEED: the runner's bound too

MANIFEST = "manifest.json"
RUN_FORMAT = "intersect-run/1"
MANIFEST_KEYS = ("run_seed", "config", "episodes")
EPISODE_KEYS = {"index", "episode_id", "seed", "file"}
MAX_EPISODES = 1_000_000  # per run directory: its manifest then holds ~110 MB


class RunError(Exception):
    """A run directory is unusable; the message says why and what to do."""


def current_umask() -> int:
    """The process's file-mode mask (read from /proc where it can be, without changing it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: Path, write: Callable[[BinaryIO], object], suffix: str = "") -> None:
    """Write through `write(file)` into a temporary file beside `path`, then rename it: the file is
    whole or absent (on a full disk or a signal the temporary file is removed, and the error raised).
    The file gets the mode any other file would (the umask's), not mkstemp's private 0600."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str | Iterable[str]) -> None:
    """`atomic_write` of text (UTF-8), given whole or in pieces."""
    def write(f: BinaryIO) -> None:
        for piece in [text] if isinstance(text, str) else text:
            f.write(piece.encode())

    atomic_write(path, write)


@dataclass(frozen=True)
class PlannedEpisode:
    index: int
    episode_id: str
    seed: int
    file: str  # relative to the run directory

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "episode_id": self.episode_id, "seed": self.seed, "file": self.file}


def rrd_file(mcap_file: str) -> str:
    """The .rrd beside an episode's .mcap (same name, other suffix)."""
    return mcap_file.removesuffix(".mcap") + ".rrd"


def planned_episode(run_seed: int, index: int) -> PlannedEpisode:
    return PlannedEpisode(index, f"ep-{index:05d}", episode_seed(run_seed, index), f"episodes/ep-{index:05d}.mcap")


class EpisodePlan(Sequence[PlannedEpisode]):
    """A run's episodes, each made when asked for: memory does not grow with their number."""

    def __init__(self, run_seed: int, episodes: int) -> None:
        self.run_seed, self.episodes = run_seed, episodes

    def __len__(self) -> int:
        return self.episodes

    @overload
    def __getitem__(self, index: int) -> PlannedEpisode: ...

    @overload
    def __getitem__(self, index: slice) -> list[PlannedEpisode]: ...

    def __getitem__(self, index: int | slice) -> PlannedEpisode | list[PlannedEpisode]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(self.episodes))]
        if not -self.episodes <= index < self.episodes:
            raise IndexError(index)
        return planned_episode(self.run_seed, index % self.episodes)


def plan_episodes(run_seed: int, episodes: int) -> EpisodePlan:
    return EpisodePlan(run_seed, episodes)


def manifest_text(manifest: dict[str, Any], episodes: Iterable[PlannedEpisode]) -> Iterator[str]:
    """`json.dumps({**manifest, "episodes": [...]}, indent=1)`, piece by piece (one per episode)."""
    head = json.dumps(manifest, indent=1)
    yield (head[:-2] + ",\n" if manifest else "{\n") + ' "episodes": ['
    empty = True
    for n, episode in enumerate(episodes):
        empty = False
        entry = json.dumps(episode.to_dict(), indent=1).replace("\n", "\n  ")
        yield f"{',' if n else ''}\n  {entry}"
    yield "]\n}" if empty else "\n ]\n}"


class RunDirectory:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST

    def exists(self) -> bool:
        return self.manifest_path.exists()

    def create(self, config: EpisodeConfig, run_seed: int, episodes: int,
               rrd: bool = True) -> list[PlannedEpisode]:
        if self.root.exists() and not self.root.is_dir():
            raise RunError(f"output path {self.root} is a file: give a directory")
        from intersect.episode import software_versions  # SUMO, filterpy, scipy: only when running

        planned = plan_episodes(run_seed, episodes)
        (self.root / "episodes").mkdir(parents=True, exist_ok=True)
        self.write_manifest(config, run_seed, planned, rrd, software_versions(), time.time())
        return planned

    def write_manifest(self, config: EpisodeConfig, run_seed: int, planned: Iterable[PlannedEpisode], rrd: bool,
                       versions: dict[str, str], created_at: float) -> None:
        """The manifest, whole or not at all (a run whose episodes arrive one by one rewrites it)."""
        from recordings.format.provenance import source_checkout

        manifest = {"format": RUN_FORMAT, "run_seed": run_seed, "config": to_dict(config),
                    "versions": versions, "source": source_checkout(), "created_at": created_at, "rrd": rrd}
        atomic_write_text(self.manifest_path, manifest_text(manifest, planned))

    def check_no_orphans(self) -> None:
        """RunError when the directory holds recordings but no manifest (it was deleted, or the files
        were copied in): a new run there would take them for its own episodes, by their names."""
        if self.exists():
            return
        try:
            orphans = sorted(e.name for e in os.scandir(self.root / "episodes")
                             if e.name.endswith((".mcap", ".rrd", ".part")))
        except (FileNotFoundError, NotADirectoryError):
            return
        if orphans:
            raise RunError(f"{self.root} has no {MANIFEST} but {self.root / 'episodes'} holds {len(orphans)} "
                           f"recordings ({orphans[0]}, ...) of another run: move them away or choose another --out")

    def manifest(self) -> dict[str, Any]:
        try:
            data = json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            raise RunError(f"{self.root} holds no run (no {MANIFEST}): give a directory written by "
                           "`intersect run`") from None
        except json.JSONDecodeError as err:
            raise RunError(f"{self.manifest_path} is not valid JSON ({err})") from None
        except UnicodeDecodeError:
            raise RunError(f"{self.manifest_path} is not UTF-8 text: not an intersect run manifest") from None
        except IsADirectoryError:
            raise RunError(f"{self.manifest_path} is a directory, not an intersect run manifest") from None
        if not isinstance(data, dict) or data.get("format") != RUN_FORMAT:
            raise RunError(f"{self.manifest_path} is not an intersect run manifest")
        missing = [key for key in MANIFEST_KEYS if key not in data]
        if missing:
            raise RunError(f"{self.manifest_path} is incomplete: it has no {missing[0]!r}; it was not written by "
                           "`intersect run` or was edited")
        if not isinstance(data["episodes"], list) or not all(
                isinstance(e, dict) and set(e) == EPISODE_KEYS for e in data["episodes"]):
            raise RunError(f"{self.manifest_path} is damaged: its episodes are not a list of "
                           f"{{{', '.join(sorted(EPISODE_KEYS))}}}")
        return data

    def planned(self) -> list[PlannedEpisode]:
        return [PlannedEpisode(**e) for e in self.manifest()["episodes"]]

    @property
    def rrd(self) -> bool:
        """Whether this run records a Rerun .rrd beside each .mcap (runs made before: no)."""
        return bool(self.manifest().get("rrd", False))

    def episode_files(self, planned: PlannedEpisode, rrd: bool) -> list[Path]:
        return [self.root / planned.file, *([self.root / rrd_file(planned.file)] if rrd else [])]

    def _listing(self, planned: list[PlannedEpisode]) -> set[str]:
        """Every file name beside the planned episodes, relative to the run directory, from one
        os.scandir per folder (not one stat per file: 10,000 episodes list in tens of ms)."""
        names: set[str] = set()
        for folder in {Path(p.file).parent.as_posix() for p in planned}:
            try:
                with os.scandir(self.root / folder) as entries:
                    prefix = "" if folder == "." else f"{folder}/"
                    names.update(prefix + e.name for e in entries)
            except (FileNotFoundError, NotADirectoryError):
                continue
        return names

    def _status(self) -> list[tuple[PlannedEpisode, bool]]:
        """Each planned episode and whether all its files exist under their final names."""
        manifest = self.manifest()
        rrd = bool(manifest.get("rrd", False))
        planned = [PlannedEpisode(**e) for e in manifest["episodes"]]
        names = self._listing(planned)
        return [(p, p.file in names and (not rrd or rrd_file(p.file) in names)) for p in planned]

    def completed(self) -> list[Path]:
        """The .mcap of every episode whose files all exist under their final names."""
        return [self.root / p.file for p, done in self._status() if done]

    def missing(self) -> list[PlannedEpisode]:
        """Planned episodes with some file missing: `--resume` runs exactly these, same seeds."""
        return [p for p, done in self._status() if not done]

    def discard_if_unstarted(self) -> None:
        """Remove a new run that failed before any episode finished (its manifest, its partial files
        and its empty episodes/), so that nothing of it blocks the corrected command."""
        if not self.exists() or self.completed():
            return
        self.remove_partials()
        self.manifest_path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            (self.root / "episodes").rmdir()  # only when empty

    def remove_partials(self) -> list[Path]:
        """Delete the `.part` files a killed run left behind; returns what it deleted."""
        stale = sorted((self.root / "episodes").glob("*.part"))
        for path in stale:
            path.unlink(missing_ok=True)
        return stale
