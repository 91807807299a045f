"""numba's compile cache for the batch kernel, keyed by every source file it compiles.

numba re-validates a cached function against its *own* file only: the kernel, which
compiles in the formulas of ``formulas.py`` and scalar functions of ``_formation.py``,
``kinematics.py`` and ``tecs.py``, would keep running stale code after any of those
changed.  So the cache lives in a directory named by a hash of all of them
(:data:`SOURCES`; :mod:`uavform.numba_cache`, as C3's compiled step's).
"""

from __future__ import annotations

from pathlib import Path

import numba
from numba import njit

from uavform import numba_cache

_PKG = Path(__file__).resolve().parent.parent
#: the files (under uavform/) whose functions the kernel compiles
SOURCES = ("batch/_jit.py", "batch/kernel.py", "batch/formulas.py",
           "controllers/_formation.py", "kinematics.py", "tecs.py")  # fmt: skip


def sources_hash() -> str:
    return numba_cache.sources_hash(_PKG, SOURCES)


def _writable(d: Path) -> bool:
    return numba_cache.writable(d)


def cache_dir() -> str:
    """Where this version of the kernel is cached ("" if nowhere is writable)."""
    return numba_cache.cache_dir(_PKG, SOURCES, "numba", "batch", _writable)


CACHE_DIR = cache_dir()
numba.config.CACHE_DIR = CACHE_DIR
#: the decorator of every kernel function: compiled, cached in :data:`CACHE_DIR`
jit = njit(cache=bool(CACHE_DIR))
