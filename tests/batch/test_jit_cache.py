"""The kernel's compile cache is keyed by every source it compiles: a function compiled
from a file outside :data:`uavform.batch._jit.SOURCES` would be served stale from the cache
after that file changed (numba checks a function's own file only)."""

from __future__ import annotations

import shutil
from pathlib import Path

from numba.core.registry import CPUDispatcher

from uavform.batch import _jit, formulas, kernel

PKG = Path(_jit.__file__).resolve().parent.parent


def test_every_compiled_function_comes_from_a_hashed_source():
    hashed = {(PKG / rel).resolve() for rel in _jit.SOURCES}
    compiled = [
        obj for mod in (formulas, kernel) for obj in vars(mod).values()
        if isinstance(obj, CPUDispatcher)
    ]  # fmt: skip
    assert len(compiled) > 20
    for d in compiled:
        assert Path(d.py_func.__code__.co_filename).resolve() in hashed, d.py_func.__qualname__


def test_a_change_to_any_source_moves_the_cache(tmp_path, monkeypatch):
    copy = tmp_path / "uavform"
    for rel in _jit.SOURCES:
        (copy / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(PKG / rel, copy / rel)
    monkeypatch.setattr(_jit, "_PKG", copy)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert _jit.sources_hash() == Path(_jit.CACHE_DIR).name.removeprefix("numba-")
    before = _jit.cache_dir()
    for rel in _jit.SOURCES:
        f = copy / rel
        text = f.read_text()
        f.write_text(text + "\n# edited\n")
        assert _jit.cache_dir() != before, rel
        f.write_text(text)
    assert _jit.cache_dir() == before
