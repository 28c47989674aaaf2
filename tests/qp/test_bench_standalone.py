"""``solvers`` stands alone: every module imports, and the quick benchmark runs, with ``dmpc`` unimportable."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import importlib, pkgutil, sys
    sys.modules["dmpc"] = None  # any `import dmpc...` now raises ImportError
    import solvers
    names = [m.name for m in pkgutil.walk_packages(solvers.__path__, "solvers.")]
    for name in names:
        importlib.import_module(name)
    assert "solvers.bench.__main__" in names and "solvers.bench.sets" in names, names
    from solvers.bench.__main__ import run
    path = run(quick=True, out=__import__("pathlib").Path(sys.argv[1]),
               solver_list="daqp,osqp,osqp-sparse,batched,qpsolvers:quadprog")
    assert "Team benchmark" in path.read_text()
    loaded = sorted(m for m in sys.modules if m == "dmpc" or m.startswith("dmpc."))
    assert loaded == ["dmpc"] and sys.modules["dmpc"] is None, loaded
    print("standalone ok", len(names))
    """
)


@pytest.mark.slow
def test_solvers_imports_and_runs_the_quick_bench_without_dmpc(tmp_path):
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "report")], capture_output=True, text=True,
                          cwd=tmp_path, env=env, timeout=900)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "standalone ok" in proc.stdout
    assert (tmp_path / "report" / "README.md").exists()


def test_no_module_under_solvers_mentions_dmpc_in_an_import():
    for path in sorted((ROOT / "solvers").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else []
            else:
                continue
            assert not any(n == "dmpc" or n.startswith("dmpc.") for n in names), (path, names)
