"""The core install named in the quick start (``pip install -e .``, no extras) runs the thesis figures.

A child interpreter refuses every module of the optional extras (as if they were not installed) and runs
``dmpc run thesis-ch3-compare``: the quick start's demo on the core alone.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

#: Top-level modules of the extras (pyproject.toml): none is installed by ``pip install -e .``.
EXTRAS = ("casadi", "mujoco", "zenoh", "dask", "distributed", "pandas", "pyarrow", "cryptography", "mcap",
          "cyclonedds", "rosbags", "do_mpc", "quadprog", "clarabel", "highspy", "proxsuite", "piqp", "mkdocs",
          "nbclient", "nbformat", "hypothesis", "pytest", "psutil")  # fmt: skip

CHILD = textwrap.dedent(
    """
    import importlib.abc, sys
    BLOCKED = set(sys.argv[1].split(","))
    class NotInstalled(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r} (an extra, not installed)", name=name)
    sys.meta_path.insert(0, NotInstalled())
    from dmpc import cli
    sys.exit(cli.main(sys.argv[2:]))
    """
)


def test_the_core_install_runs_the_quick_start(tmp_path):
    out = tmp_path / "ch3"
    proc = subprocess.run([sys.executable, "-c", CHILD, ",".join(EXTRAS), "run", "thesis-ch3-compare", "--out",
                           str(out)], capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert {"fig3_3.png", "fig3_4.png", "summary.csv"} <= {p.name for p in out.iterdir()}
    assert "delta-u" in proc.stdout and "positional" in proc.stdout


def test_the_child_really_refuses_the_extras(tmp_path):
    probe = CHILD.replace("from dmpc import cli\nsys.exit(cli.main(sys.argv[2:]))", "import casadi")
    proc = subprocess.run([sys.executable, "-c", probe, ",".join(EXTRAS)], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 1 and "an extra, not installed" in proc.stderr
