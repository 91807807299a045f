"""Every module of the packages imports (a moved function must not leave an importer
behind: the fleet and identify commands import from several app modules)."""

from __future__ import annotations

import importlib
import pkgutil

import pytest

import bridges
import sim
import uavform

MODULES = [
    m.name
    for pkg in (uavform, sim, bridges)
    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
    if not m.name.endswith("__main__")
]


@pytest.mark.parametrize("name", MODULES)
def test_module_imports(name):
    assert importlib.import_module(name).__name__ == name
