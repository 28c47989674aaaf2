"""No two modules of ``dmpc`` or ``solvers`` import each other in a loop at run time.

The finder reads the sources with :mod:`ast` (nothing is imported): every ``import`` and ``from ... import``
counts, at module level or inside a function (a deferred import is still a cycle), except those under
``if TYPE_CHECKING:`` and a module's imports of its own parent packages (always imported first anyway).
Groups of modules in a loop are the strongly connected components of that graph.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]


def modules(root: Path, packages: tuple[str, ...] = ("dmpc", "solvers")) -> dict[str, Path]:
    """Map the dotted name of every module of ``packages`` under ``root`` to its file."""
    out = {}
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            if "__pycache__" in f.parts:
                continue
            parts = list(f.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = getattr(test, "id", getattr(test, "attr", None))
            if name == "TYPE_CHECKING":
                skip |= {id(x) for b in node.body for x in ast.walk(b)}
    return skip


def import_graph(root: Path, packages: tuple[str, ...] = ("dmpc", "solvers")) -> nx.DiGraph:
    """The run-time import graph of the modules of ``packages`` (an edge ``a -> b``: ``a`` imports ``b``)."""
    mods = modules(root, packages)

    def owner(name: str) -> str | None:
        while name:
            if name in mods:
                return name
            if "." not in name:
                return None
            name = name.rsplit(".", 1)[0]
        return None

    graph = nx.DiGraph()
    graph.add_nodes_from(mods)
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        skip = _type_checking_nodes(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(package[: len(package) - node.level + 1])
                    base = f"{base}.{node.module}" if node.module else base
                else:
                    base = node.module or ""
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for name in names:
                target = owner(name)
                if target and target != mod and not mod.startswith(target + "."):
                    graph.add_edge(mod, target)
    return graph


def cycle_groups(root: Path, packages: tuple[str, ...] = ("dmpc", "solvers")) -> list[list[str]]:
    """Groups (sorted) of modules that import each other in a loop at run time."""
    comps = nx.strongly_connected_components(import_graph(root, packages))
    return sorted(sorted(c) for c in comps if len(c) > 1)


def test_finder_sees_deferred_imports_and_skips_type_checking(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from . import a\n")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n    return g\n")  # deferred: still an edge
    (pkg / "b.py").write_text("from .a import f\ng = 1\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .d import x\n")
    (pkg / "d.py").write_text("from pkg.c import TYPE_CHECKING as x\n")
    (pkg / "sub" / "__init__.py").write_text("from .e import h\n")
    (pkg / "sub" / "e.py").write_text("from ..sub import h\nh = 1\n")  # its own parent package: no edge
    (pkg / "sub" / "f.py").write_text("import pkg.sub.g\n")
    (pkg / "sub" / "g.py").write_text("from pkg.sub import f\n")  # absolute, a module by name
    groups = cycle_groups(tmp_path, ("pkg",))
    assert groups == [["pkg.a", "pkg.b"], ["pkg.sub.f", "pkg.sub.g"]]


def test_no_import_cycles_at_run_time():
    """The project's modules import each other without a loop (the fixed-time agents live in dmpc.fixedtime)."""
    groups = cycle_groups(ROOT)
    assert groups == [], "import cycles: " + "; ".join(" <-> ".join(g) for g in groups)


def test_the_old_path_of_the_fixed_time_agents_still_imports_with_a_warning():
    import importlib
    import sys

    import pytest

    sys.modules.pop("dmpc.controllers.fixedtime", None)
    with pytest.warns(DeprecationWarning, match="dmpc.fixedtime.agents"):
        old = importlib.import_module("dmpc.controllers.fixedtime")
    from dmpc.fixedtime import agents

    assert old.LinearFixedTimeAgent is agents.LinearFixedTimeAgent
    assert old.UnicycleTrackingAgent is agents.UnicycleTrackingAgent


def test_the_plants_stand_below_the_controllers():
    """No module of dmpc.plants imports dmpc.controllers (the unicycle kinematics live in dmpc.plants.kinematics)."""
    graph = import_graph(ROOT)
    plants = [m for m in graph if m == "dmpc.plants" or m.startswith("dmpc.plants.")]
    above = {(m, t) for m in plants for t in graph.successors(m) if t.startswith("dmpc.controllers")}
    assert above == set()


def test_the_old_path_of_the_kinematics_still_imports_with_a_warning():
    import importlib
    import sys

    import pytest

    sys.modules.pop("dmpc.controllers.nmpc.unicycle", None)
    with pytest.warns(DeprecationWarning, match="dmpc.plants.kinematics"):
        old = importlib.import_module("dmpc.controllers.nmpc.unicycle")
    from dmpc.plants import kinematics

    assert old.exact_step is kinematics.exact_step and old.rk4_pose is kinematics.rk4_pose
