"""C3's step compiled: :func:`uavform.controllers.robust.robust_step` and every function it
composes, compiled by numba into one (issue 11: C3's ``step()`` at ≤ 3 µs, which CPython
cannot reach even with the step written out in one function — 3.1 µs; compiled 2.2-2.3 µs
against 4.0-4.4 µs, bench/bench_scalar.py, docs/campaign.md).

The functions are the package's own, as written — the same source C1, C2, the batch
kernel's tests and everything else run in CPython — registered with numba here
(``register_jitable``); the one thing numba lacks, ``math.fmod``, is given as numba's
``np.fmod`` (C's fmod: exact, no rounding).  numba calls the C library's sin, cos, atan,
atan2 and sqrt as CPython does, so the compiled step returns the same bits
(tests/core/test_controller_step.py).

numba re-validates a cached function against its *own* file only, and this one compiles in
functions of several: the cache lives in a directory named by a hash of all of them
(:data:`SOURCES`), a change anywhere a new directory compiled afresh — the first writable
of ``$NUMBA_CACHE_DIR``, the package's ``__pycache__``, ``~/.cache/uavform`` and the
system temporary directory; with none writable, nothing is cached (every process
compiles, ≈ 2 s).  Imported with :mod:`uavform.controllers.robust` (what reading a
configuration that names C3 imports, before any run starts): a process without C3 never
loads numba; one with C3 pays ≈ 0.5 s for numba and the cached kernel, ≈ 2 s when it
compiles.
"""

from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np
from numba import types as nt
from numba.core.registry import CPUDispatcher
from numba.extending import overload, register_jitable

from uavform import kinematics, numba_cache
from uavform import types as ut
from uavform.controllers import _formation, robust

_PKG = Path(__file__).resolve().parent.parent
#: the files (under uavform/) whose functions the kernel compiles
SOURCES = ("controllers/_robust_jit.py", "controllers/robust.py",
           "controllers/_formation.py", "kinematics.py", "types.py")  # fmt: skip

#: what :func:`~uavform.controllers.robust.robust_step` composes, compiled into it as written
COMPOSED = (
    robust.alpha_beta, robust.leader_speed, ut.wrap_pi,
    _formation.error_state, kinematics.relative_polar, kinematics.formation_rates_sc,
    _formation.s_terms_sc, _formation.vk_squared_term_sc, _formation.g_solve_sc,
    _formation.switching, _formation._s_sign, _formation._s_arctan, _formation._s_saturation,
)  # fmt: skip


@overload(math.fmod)
def _fmod(x, y):  # type: ignore[no-untyped-def]
    return lambda x, y: np.fmod(x, y)


for _fn in COMPOSED:
    register_jitable(_fn)

_F = nt.float64
#: robust_step's arguments: 16 floats, the track's samples, 6 + 10 floats, the switching
#: code, its width, ``estimated``
SIGNATURE = (*[_F] * 16, nt.int64, *[_F] * 16, nt.int64, _F, nt.boolean)


def sources_hash() -> str:
    return numba_cache.sources_hash(_PKG, SOURCES)


def _writable(d: Path) -> bool:
    return numba_cache.writable(d)


def cache_dir() -> str:
    """Where this version of the kernel is cached ("" if nowhere is writable)."""
    return numba_cache.cache_dir(_PKG, SOURCES, "c3", "controllers", _writable)


CACHE_DIR = cache_dir()


def _compile() -> CPUDispatcher:
    """robust_step compiled for :data:`SIGNATURE`, from (or into) :data:`CACHE_DIR`: numba
    fixes a function's cache directory when it wraps it, from its global setting, which is
    set for this one only."""
    saved = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = CACHE_DIR
    try:
        return numba.njit(SIGNATURE, cache=bool(CACHE_DIR))(robust.robust_step)
    finally:
        numba.config.CACHE_DIR = saved


#: robust_step compiled (numba's dispatcher; robust_step itself with NUMBA_DISABLE_JIT=1)
robust_dispatcher = _compile()


def _overload(dispatcher):  # type: ignore[no-untyped-def]
    """The compiled function for SIGNATURE; the dispatcher itself (≈ 0.8 µs slower per step,
    the same results) when this numba has no ``get_overload`` for it (not a documented API)."""
    if not isinstance(dispatcher, CPUDispatcher):
        return dispatcher
    try:
        return dispatcher.get_overload(SIGNATURE)
    except (AttributeError, KeyError, TypeError):
        return dispatcher


#: the compiled function itself, for :data:`SIGNATURE`: what the dispatcher calls once it
#: has matched the arguments' types to it (≈ 0.5 µs less for robust_step's 36 arguments;
#: step() passes exactly these types, converted by the function as the dispatcher would)
robust_kernel = _overload(robust_dispatcher)
