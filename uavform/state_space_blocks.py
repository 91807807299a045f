"""Linear blocks in state space, connected by signal name: the loops ``uavform tune``
analyses (:mod:`uavform.tuning`) are built from them — lags, Padé dead times, the
controller's Jacobian — and assembled into one system from named inputs to named outputs
(python-control).  Pure."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

#: below this a dead time is none (profiles carry fits like 1e-21 s)
NO_DELAY_S = 1e-6
PADE_ORDER = 4


@dataclass(frozen=True, slots=True)
class Block:
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


def block(a: Any, b: Any, c: Any, d: Any, inputs: Sequence[str], outputs: Sequence[str]) -> Block:
    ni, no = len(inputs), len(outputs)
    a = np.atleast_2d(np.asarray(a, float))
    a = a.reshape(0, 0) if a.size == 0 else a
    n = a.shape[0]
    return Block(
        a,
        np.asarray(b, float).reshape(n, ni),
        np.asarray(c, float).reshape(no, n),
        np.asarray(d, float).reshape(no, ni),
        tuple(inputs),
        tuple(outputs),
    )


def lag(tau_s: float, gain: float, u: str, y: str) -> Block:
    """gain/(τ s + 1) (τ = 0: the gain)."""
    if tau_s <= 0.0:
        return block([], [], [], [gain], [u], [y])
    return block([-1 / tau_s], [gain / tau_s], [1.0], [0.0], [u], [y])


def transfer(num: Sequence[float], den: Sequence[float], u: str, y: str) -> Block:
    """num(s)/den(s) (descending powers, proper) as a block (controllable canonical form)."""
    from scipy import signal

    a, b, c, d = signal.tf2ss(num, den)
    return block(a, b, c, d, [u], [y])


def delay(delay_s: float, u: str, y: str) -> Block:
    """e^{-ds} as a Padé approximant (the identity below a microsecond)."""
    if delay_s < NO_DELAY_S:
        return block([], [], [], [1.0], [u], [y])
    return block(*pade(delay_s), [u], [y])


@functools.lru_cache(maxsize=64)
def pade(delay_s: float) -> tuple[np.ndarray, ...]:
    sys = control.ss(control.tf(*control.pade(delay_s, PADE_ORDER)))
    return sys.A, sys.B, sys.C, sys.D


def assemble(blocks: Sequence[Block], inputs: Sequence[str], outputs: Sequence[str]) -> Any:
    """The interconnection of ``blocks`` (each input a named output of another block or one
    of ``inputs``) as a state-space system from ``inputs`` to ``outputs``."""
    n = [b.a.shape[0] for b in blocks]
    nx = sum(n)
    a = np.zeros((nx, nx))
    ys = [y for b in blocks for y in b.outputs]
    us = [u for b in blocks for u in b.inputs]
    ny, nu = len(ys), len(us)
    bu, cy, dyu = np.zeros((nx, nu)), np.zeros((ny, nx)), np.zeros((ny, nu))
    i = j = k = 0
    for b, nb in zip(blocks, n, strict=True):
        a[i : i + nb, i : i + nb] = b.a
        bu[i : i + nb, k : k + len(b.inputs)] = b.b
        cy[j : j + len(b.outputs), i : i + nb] = b.c
        dyu[j : j + len(b.outputs), k : k + len(b.inputs)] = b.d
        i, j, k = i + nb, j + len(b.outputs), k + len(b.inputs)
    m, e = np.zeros((nu, ny)), np.zeros((nu, len(inputs)))  # u = M y + E w
    for q, name in enumerate(us):
        if name in inputs:
            e[q, list(inputs).index(name)] = 1.0
        else:
            m[q, ys.index(name)] = 1.0
    # y = Cy x + Dyu (M y + E w)  →  y = F (Cy x + Dyu E w)
    f = np.linalg.inv(np.eye(ny) - dyu @ m)
    y_x, y_w = f @ cy, f @ dyu @ e
    u_x, u_w = m @ y_x, m @ y_w + e
    sel = [ys.index(o) for o in outputs]
    return control.ss(a + bu @ u_x, bu @ u_w, y_x[sel], y_w[sel])
