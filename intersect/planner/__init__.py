"""The planners, compiled by numba: POMCP-DPW (pomcp_search.py) over the paper's CV/CA model
(model/), and POMCPOW (pomcpow_search.py) over reactive IDM drivers (traffic/), both on one search
core (tree.py); budget.py holds the settings both searches take.

`intersect.policies.pomcp` and `intersect.policies.pomcpow` wrap them as policies;
`intersect.policies.bench` measures them.

numba's on-disk cache (`cache=True`) is keyed on each function's OWN source file only: the
compiled `search` in pomcp_search.py inlines model/'s functions, and would silently keep an old
copy of them after model/ changes. So on import the package fingerprints the compiled sources
and drops the cached machine code of all of them when the fingerprint changed, in the directory
numba itself would use for them (asked of numba's own cache locators, so NUMBA_CACHE_DIR, a
read-only tree and the user-wide fallback are all covered). budget.py compiles nothing but defines
a struct the searches take: numba keys its cache on a struct's field types, not their names, so
reordering two of its fields would load code reading the old order.
"""

from __future__ import annotations

import hashlib
import os
import types
from pathlib import Path

_COMPILED_SOURCES = ("rng.py", "tree.py", "model/state.py", "model/dynamics.py", "model/setup.py", "model/step.py",
                     "pomcp_search.py", "traffic/scene.py", "traffic/drivers.py", "traffic/sampling.py",
                     "traffic/rollout.py", "pomcpow_search.py", "budget.py")


def _probe() -> None:
    """A body for a stand-in function "defined" in a compiled source file (see `numba_cache_dir`)."""


def numba_cache_dir(source: Path) -> Path | None:
    """Where numba keeps the compiled code of `source`'s functions, as numba itself decides it (its
    cache locators, in its order: NUMBA_CACHE_DIR/<folder>_<hash of the folder>, else __pycache__
    beside the file when writable, else the user-wide cache); None when numba cannot cache there."""
    from numba.core.caching import FunctionCache

    stand_in = types.FunctionType(_probe.__code__.replace(co_filename=str(source)), {}, _probe.__name__)
    try:
        return Path(FunctionCache._impl_class(stand_in).locator.get_cache_path())
    except RuntimeError:  # no locator can cache this file: nothing stale can be loaded from disk
        return None


def _drop_stale_compiled_cache() -> None:
    package = Path(__file__).parent
    digest = hashlib.sha256()
    for name in _COMPILED_SOURCES:
        digest.update((package / name).read_bytes())
    digest.update((package.parent / "measures.py").read_bytes())  # its thresholds compile in as constants
    fingerprint = digest.hexdigest()
    caches = {numba_cache_dir(package / name) for name in _COMPILED_SOURCES} - {None}
    for cache in caches:
        assert cache is not None
        _drop_if_changed(cache, fingerprint)


def _drop_if_changed(cache: Path, fingerprint: str) -> None:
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
        pass  # numba cannot write there either: it compiles in memory


_drop_stale_compiled_cache()

