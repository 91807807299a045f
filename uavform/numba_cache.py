"""Where numba caches a compiled kernel of this package (the batch kernel, C3's step).

numba re-validates a cached function against its *own* file only, and a kernel that
compiles in functions of several files would keep running stale code after any of them
changed.  So each kernel's cache lives in a directory named by a hash of all its source
files: a change anywhere is a new directory, compiled afresh.  The directory is the first
writable of ``$NUMBA_CACHE_DIR``, the package's ``__pycache__`` next to the kernel,
``~/.cache/uavform`` and the system temporary directory; with none writable, nothing is
cached (every process compiles).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path


def sources_hash(root: Path, sources: Sequence[str]) -> str:
    """A short hash of the files ``sources`` (paths relative to ``root``)."""
    h = hashlib.sha256()
    for rel in sources:
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:16]


def writable(d: Path) -> bool:
    """Whether ``d`` exists (made if need be) and may be written."""
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(d, os.W_OK)


def cache_dir(
    root: Path,
    sources: Sequence[str],
    prefix: str,
    package_dir: str,
    is_writable: Callable[[Path], bool] = writable,
) -> str:
    """The cache directory ``PREFIX-HASH`` of the kernel compiled from ``sources`` under
    the first writable base (module docstring; ``package_dir``: the kernel's directory under
    ``root``); "" if nowhere is writable."""
    tag = f"{prefix}-{sources_hash(root, sources)}"
    user = str(os.getuid()) if hasattr(os, "getuid") else "user"
    bases = (
        lambda: os.environ.get("NUMBA_CACHE_DIR"),
        lambda: root / package_dir / "__pycache__",
        lambda: Path.home() / ".cache" / "uavform",
        lambda: Path(tempfile.gettempdir()) / f"uavform-{user}",
    )
    for base in bases:
        try:
            d = base()
        except (OSError, RuntimeError):  # no home directory, no usable temporary directory
            continue
        if d and is_writable(Path(d) / tag):
            return str(Path(d) / tag)
    return ""
