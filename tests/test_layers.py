"""The direction of imports between the packages and the harness's subpackages.

Reads every module's imports with ``ast`` (top-level and function-local, ``TYPE_CHECKING``
blocks included) and fails naming the module, line and offending import. The rules are the
table in docs/architecture.md ("Layers").
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# what each room may import of the project (the room itself always); None = anything
# leaves every room (and reports) may use: the error type, the input checks, safe output writing
LEAVES = {"harness.errors", "harness.inputs", "harness.outputs"}
HARNESS_ROOMS: dict[str, set[str]] = {
    "harness.errors": set(),
    "harness.inputs": {"harness.errors"},
    "harness.outputs": {"harness.errors"},
    "harness.cosim": LEAVES | {"fmus"},  # fmus: the compiler of the fast-path kernel
    "harness.fmi": LEAVES | {"harness.cosim"},
    "harness.world": LEAVES | {"harness.cosim"},
    "harness.can": LEAVES | {"harness.cosim"},
    "harness.scenario": LEAVES | {"harness.cosim", "harness.fmi", "harness.world",
                                  "harness.can", "reports", "fmus"},
    "harness.validation": LEAVES | {"harness.cosim", "harness.fmi", "harness.world",
                                    "harness.scenario", "reports", "fmus", "controller"},
    # HiL over CAN: wheel node, paced loop, replay (runs the scenario's units on a bus)
    "harness.hil": LEAVES | {"harness.cosim", "harness.fmi", "harness.world", "harness.can",
                             "harness.scenario", "reports", "fmus"},
    "harness.sweep": LEAVES | {"harness.cosim", "harness.fmi", "harness.world",
                               "harness.scenario", "reports", "fmus"},
    "harness.commands": None,
    "harness.cli": {"harness.commands"},
}
PACKAGES: dict[str, set[str]] = {
    # reports reads result folders and never runs a simulation: of harness only the leaves
    "reports": LEAVES,
    "controller": {"fmus"},  # the FMU spec type its code generation hands to the build
    "fmus": {"harness.errors", "controller"},  # controller: codegen at build time
}
PROJECT = ("harness", "reports", "controller", "fmus")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = _module_name(path)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # "from harness import x" imports harness.x
            if mod in PROJECT:
                out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, mod))
    return [(ln, m) for ln, m in out if m.split(".")[0] in PROJECT]


def _room(module: str, rooms: dict[str, set[str] | None]) -> str | None:
    best = None
    for r in rooms:
        if (module == r or module.startswith(r + ".")) and (best is None or len(r) > len(best)):
            best = r
    return best


def _allowed(target: str, own: str, allowed: set[str] | None) -> bool:
    if allowed is None or target == own or target.startswith(own + "."):
        return True
    return any(target == a or target.startswith(a + ".") for a in allowed)


def _violations() -> list[str]:
    bad = []
    for top in PROJECT:
        for path in sorted((REPO / top).rglob("*.py")):
            if "build" in path.relative_to(REPO).parts or "generated" in path.parts:
                continue
            me = _module_name(path)
            if top == "harness":
                room = _room(me, HARNESS_ROOMS)
                if room is None:
                    if me != "harness":
                        bad.append(f"{me}: module outside every room of harness")
                    continue
                allowed = HARNESS_ROOMS[room]
            else:
                room, allowed = top, PACKAGES[top]
            for line, target in _imports(path):
                if target == "harness":
                    target = "harness.__init__"
                if not _allowed(target, room, allowed):
                    bad.append(f"{path.relative_to(REPO)}:{line}: {room} imports {target}")
    return bad


def test_imports_point_one_way() -> None:
    bad = _violations()
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_the_checker_catches_a_wrong_import(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """The checker itself: an engine module importing the car world, found with its line."""
    fake = tmp_path / "harness" / "cosim"
    fake.mkdir(parents=True)
    (tmp_path / "harness" / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "bad.py").write_text("import math\n\n\ndef f():\n"
                                 "    from harness.world.road import Road\n")
    (fake / "ok.py").write_text("from harness.cosim.unit import Unit\n")
    for top in PROJECT[1:]:
        (tmp_path / top).mkdir()
        (tmp_path / top / "__init__.py").write_text("")
    (tmp_path / "reports" / "bad.py").write_text("from harness.scenario import runner\n")
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    bad = _violations()
    assert bad == ["harness/cosim/bad.py:5: harness.cosim imports harness.world.road",
                   "reports/bad.py:1: reports imports harness.scenario"], bad
