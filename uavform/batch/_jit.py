"""numba's compile cache for the batch kernel, keyed by every source file it compiles.

numba re-validates a cached function against its *own* file only: the kernel, which
compiles in the formulas of ``formulas.py`` and scalar functions of ``_formation.py``,
``kinematics.py`` and ``tecs.py``, would keep running stale code after any of those
changed.  So the cache lives in a directory named by a hash of all of them
(:data:`SOURCES`): a change anywhere is a new directory, compiled afresh.  The directory is
the first writable of ``$NUMBA_CACHE_DIR``, the package's ``__pycache__``,
``~/.cache/uavform`` and the system temporary directory; with none writable, nothing is
cached (every process compiles).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numba
from numba import njit

_PKG = Path(__file__).resolve().parent.parent
#: the files (under uavform/) whose functions the kernel compiles
SOURCES = ("batch/_jit.py", "batch/kernel.py", "batch/formulas.py",
           "controllers/_formation.py", "kinematics.py", "tecs.py")  # fmt: skip


def sources_hash() -> str:
    h = hashlib.sha256()
    for rel in SOURCES:
        h.update((_PKG / rel).read_bytes())
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(d, os.W_OK)


def cache_dir() -> str:
    """Where this version of the kernel is cached ("" if nowhere is writable)."""
    tag = f"numba-{sources_hash()}"
    user = str(os.getuid()) if hasattr(os, "getuid") else "user"
    bases = (
        os.environ.get("NUMBA_CACHE_DIR"),
        _PKG / "batch" / "__pycache__",
        Path.home() / ".cache" / "uavform",
        Path(tempfile.gettempdir()) / f"uavform-{user}",
    )
    for base in bases:
        if base and _writable(Path(base) / tag):
            return str(Path(base) / tag)
    return ""


CACHE_DIR = cache_dir()
numba.config.CACHE_DIR = CACHE_DIR
#: the decorator of every kernel function: compiled, cached in :data:`CACHE_DIR`
jit = njit(cache=bool(CACHE_DIR))
