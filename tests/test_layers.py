"""The import contract of docs/architecture.md, checked on the source (every import,
including those inside functions): the core (``uavform/`` outside ``app/``) is pure and
imports neither ``sim``, ``bridges`` nor the application layer; ``sim`` and ``bridges``
wrap the core and never import the application layer; ``sim`` and ``bridges`` do not import
each other — except the one MAVLink vocabulary both sides of the link speak."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> the top-level packages (or sub-packages) it must not import
FORBIDDEN = {
    "uavform-core": ("sim", "bridges", "uavform.app"),
    "sim": ("bridges", "uavform.app"),
    "bridges": ("sim", "uavform.app"),
}
#: the one exception: the SITL speaks the adapters' MAVLink vocabulary (a leaf module)
ALLOWED = {"sim": ("bridges.mavlink.vocabulary",)}
#: what the core may not do either: sockets, threads, subprocesses (pure computation)
CORE_IO = ("socket", "threading", "subprocess", "select", "selectors", "asyncio")


def modules(kind: str) -> list[Path]:
    if kind == "uavform-core":
        return [p for p in (ROOT / "uavform").rglob("*.py") if "app" not in p.parts]
    return sorted((ROOT / kind).rglob("*.py"))


def imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def hits(name: str, banned: tuple[str, ...]) -> bool:
    return any(name == b or name.startswith(b + ".") for b in banned)


@pytest.mark.parametrize("kind", sorted(FORBIDDEN))
def test_layers_import_only_downwards(kind):
    bad = [
        f"{p.relative_to(ROOT)}:{line}: imports {name}"
        for p in modules(kind)
        for line, name in imports(p)
        if hits(name, FORBIDDEN[kind]) and name not in ALLOWED.get(kind, ())
    ]
    assert not bad, "\n".join(bad)


def test_the_shared_vocabulary_is_a_leaf():
    """What sim may import of bridges depends on nothing but pymavlink."""
    path = ROOT / "bridges" / "mavlink" / "vocabulary.py"
    names = {n for _, n in imports(path)} - {"__future__", "enum"}
    assert names and all(n.startswith("pymavlink") for n in names), names


def test_core_does_no_io():
    bad = [
        f"{p.relative_to(ROOT)}:{line}: imports {name}"
        for p in modules("uavform-core")
        for line, name in imports(p)
        if hits(name, CORE_IO)
    ]
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_violation(tmp_path):
    """The checker itself: a module that imports ``bridges`` is caught."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from bridges.zenoh import FleetBus\n")
    assert [n for _, n in imports(p) if hits(n, FORBIDDEN["uavform-core"])] == ["bridges.zenoh"]
