"""A run directory: manifest.json (config, seeds, versions, one entry per episode) + episodes/."""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from intersect.config import EpisodeConfig, to_dict
from intersect.seeds import episode_seed

MANIFEST = "manifest.json"
RUN_FORMAT = "intersect-run/1"


class RunError(Exception):
    """A run directory is unusable; the message says why and what to do."""


def atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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


def plan_episodes(run_seed: int, episodes: int) -> list[PlannedEpisode]:
    return [PlannedEpisode(i, f"ep-{i:05d}", episode_seed(run_seed, i), f"episodes/ep-{i:05d}.mcap")
            for i in range(episodes)]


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
        manifest = {"format": RUN_FORMAT, "run_seed": run_seed, "config": to_dict(config),
                    "versions": software_versions(), "created_at": time.time(),
                    "rrd": rrd, "episodes": [p.to_dict() for p in planned]}
        atomic_write_text(self.manifest_path, json.dumps(manifest, indent=1))
        return planned

    def manifest(self) -> dict[str, Any]:
        try:
            data = json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            raise RunError(f"{self.root} holds no run (no {MANIFEST}): give a directory written by "
                           "`intersect run`") from None
        except json.JSONDecodeError as err:
            raise RunError(f"{self.manifest_path} is not valid JSON ({err})") from None
        if data.get("format") != RUN_FORMAT:
            raise RunError(f"{self.manifest_path} is not an intersect run manifest")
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

    def remove_partials(self) -> list[Path]:
        """Delete the `.part` files a killed run left behind; returns what it deleted."""
        stale = sorted((self.root / "episodes").glob("*.part"))
        for path in stale:
            path.unlink(missing_ok=True)
        return stale
