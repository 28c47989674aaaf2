"""Test-suite configuration: markers for slow loops and optional extras.

- ``slow``: long closed loops and Monte Carlo checks (part of the default run);
- ``nmpc``: needs CasADi (``pip install 'dmpc[nmpc]'``), skipped without it;
- ``runtime``: needs Eclipse Zenoh (``pip install 'dmpc[runtime]'``), skipped without it;
- ``valgrind``: counts instructions under Valgrind (minutes each); skipped unless ``pytest --valgrind``.

``pytest -m "not slow"`` runs the fast part only.

The suite runs on every core (pytest-xdist, ``-n auto --dist loadgroup`` in ``pyproject.toml``).  The tests that
run processes against the wall clock (fleets, ROS 2 robots, the runtime's documentation page) share one group,
``wall-clock``: one worker runs them one after another, so two real-time fleets never compete for the cores,
while the other workers take the rest.  ``pytest -n 0`` runs everything in one process.
"""

from __future__ import annotations

import importlib.util

import matplotlib
import pytest

matplotlib.use("Agg")

_EXTRAS = {"nmpc": ("casadi", "nmpc"), "runtime": ("zenoh", "runtime")}


#: Test files whose tests run processes against the wall clock (paths relative to ``tests/``).
WALL_CLOCK_FILES = (
    "adversarial/test_runtime_credentials.py",
    "adversarial/test_runtime_faults.py",
    "adversarial/test_runtime_messages.py",
    "test_cli_runtime.py",
    "test_fleet.py",
    "test_ros2_zenoh.py",
    "test_runtime_zenoh.py",
    "ros2/",
)
#: Test ids (beyond those files) that do the same: the code blocks of the runtime's page start a fleet.
WALL_CLOCK_IDS = ("test_docs.py::test_python_blocks_run_as_written[docs/runtime.md]",)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--valgrind", action="store_true", help="also run the tests that count instructions under Valgrind"
    )


def _wall_clock(item: pytest.Item) -> bool:
    rel = item.nodeid.removeprefix("tests/")
    return rel.startswith(WALL_CLOCK_FILES) or rel in WALL_CLOCK_IDS


def pytest_configure(config: pytest.Config) -> None:
    for name, (module, extra) in _EXTRAS.items():
        config.addinivalue_line("markers", f"{name}: needs {module} (pip install 'dmpc[{extra}]'); skipped without it")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = {name: module for name, (module, _) in _EXTRAS.items() if importlib.util.find_spec(module) is None}
    valgrind = config.getoption("--valgrind")
    for item in items:
        if _wall_clock(item):
            item.add_marker(pytest.mark.xdist_group("wall-clock"))
        if "valgrind" in item.keywords and not valgrind:
            item.add_marker(pytest.mark.skip(reason="counts under Valgrind take minutes: pytest --valgrind runs them"))
        for name, module in missing.items():
            if name in item.keywords:
                item.add_marker(pytest.mark.skip(reason=f"{module} is not installed (the '{name}' extra)"))
