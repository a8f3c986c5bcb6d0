"""The planner: a compiled generative model (model.py) and a compiled POMCP-DPW tree search (pomcp.py).

`intersect.policies.pomcp` wraps it as a policy; `bench_planner` measures it.

numba's on-disk cache (`cache=True`) is keyed on each function's OWN source file only: the
compiled `search` in pomcp.py inlines model.py's functions, and would silently keep an old copy of
them after model.py changes. So on import the package fingerprints both sources and drops the
cached machine code of both files when the fingerprint changed.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

__all__ = ["bench_planner"]

_COMPILED_SOURCES = ("model.py", "pomcp.py", "traffic.py", "pomcpow.py")


def _cache_dir(package: Path) -> Path:
    from numba.core.config import CACHE_DIR

    if CACHE_DIR:  # NUMBA_CACHE_DIR mirrors the source tree under it
        return Path(CACHE_DIR) / package.resolve().relative_to(package.resolve().anchor)
    return package / "__pycache__"


def _drop_stale_compiled_cache() -> None:
    package = Path(__file__).parent
    digest = hashlib.sha256()
    for name in _COMPILED_SOURCES:
        digest.update((package / name).read_bytes())
    fingerprint = digest.hexdigest()
    cache = _cache_dir(package)
    stamp = cache / "planner-sources.sha256"
    try:
        if stamp.read_text() == fingerprint:
            return
    except OSError:
        pass
    try:
        cache.mkdir(parents=True, exist_ok=True)
        for name in _COMPILED_SOURCES:
            for entry in cache.glob(f"{Path(name).stem}.*.nb[ic]"):
                entry.unlink(missing_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(fingerprint)
        tmp.replace(stamp)
    except OSError:
        pass  # a read-only tree: numba then compiles in memory or uses what it finds


_drop_stale_compiled_cache()


def bench_planner(queries: int = 2000, repeats: int = 30, **kwargs: Any) -> dict[str, Any]:
    """Median/p95 planning latency against bare compiled rollouts; see intersect.planner.bench."""
    from intersect.planner.bench import bench_planner as run

    return run(queries=queries, repeats=repeats, **kwargs)
