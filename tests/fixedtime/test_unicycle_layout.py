"""``dmpc.fixedtime.unicycle`` split by job: every old name still imports from it, each part stays small."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dmpc.fixedtime as ft
from dmpc.fixedtime.chained_observer import implicit_correction
from dmpc.fixedtime.network import LeaderFollowerNetwork

PACKAGE = Path(ft.__file__).resolve().parent
MAX_LINES = 400

#: The modules ``unicycle.py`` (1,325 lines) was split into.
PARTS = (
    "chained_adapters",
    "chained_consensus",
    "chained_laws",
    "chained_observer",
    "chained_system",
    "chained_tracking",
    "sliding_mode",
    "unicycle",
)

#: Every name ``dmpc.fixedtime.unicycle`` defined before the split (public, and the private ones other
#: modules and tests imported), with its new home.
OLD_NAMES = {
    "STATE_NAMES": "chained_system",
    "SlidingGains": "sliding_mode",
    "UnicycleProtocol": "chained_consensus",
    "UnicycleTracking": "chained_tracking",
    "implicit_smc": "sliding_mode",
    "surface_target": "sliding_mode",
    "chained_leader_rhs": "chained_system",
    "chained_plant_step": "chained_system",
    "_ChainedAdapter": "chained_system",
    "_ChainedDynamics": "chained_system",
    "_ConsensusAdapter": "chained_adapters",
    "_TrackingAdapter": "chained_adapters",
    "_check_pair": "chained_system",
    "_gain_issue": "chained_system",
    "_implicit_component": "chained_observer",
    "_post_process": "chained_system",
    "_realised_peaks": "chained_system",
    "_regularise": "sliding_mode",
    "_sigma_closed": "sliding_mode",
    "_u2_applied": "chained_system",
    "_validate_x0": "chained_system",
}


@pytest.mark.parametrize("part", PARTS)
def test_each_part_is_small(part: str) -> None:
    lines = (PACKAGE / f"{part}.py").read_text().count("\n")
    assert lines <= MAX_LINES, f"dmpc/fixedtime/{part}.py has {lines} lines (limit {MAX_LINES})"


@pytest.mark.parametrize(("name", "home"), sorted(OLD_NAMES.items()))
def test_old_name_is_the_object_of_its_new_home(name: str, home: str) -> None:
    old = importlib.import_module("dmpc.fixedtime.unicycle")
    new = importlib.import_module(f"dmpc.fixedtime.{home}")
    assert getattr(old, name) is getattr(new, name)


def test_old_path_imports_without_a_warning() -> None:
    """The old path is not deprecated: a fresh interpreter imports every old name from it with warnings as errors."""
    names = ", ".join(sorted(OLD_NAMES))
    code = f"from dmpc.fixedtime.unicycle import {names}"
    done = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr


def test_public_lists_unchanged() -> None:
    from dmpc.fixedtime import unicycle

    assert unicycle.__all__ == [
        "STATE_NAMES",
        "SlidingGains",
        "UnicycleProtocol",
        "UnicycleTracking",
        "implicit_smc",
        "surface_target",
    ]
    assert ft.UnicycleProtocol is unicycle.UnicycleProtocol
    assert ft.UnicycleTracking is unicycle.UnicycleTracking
    assert {"UnicycleProtocol", "UnicycleTracking"} <= set(ft.__all__)
    assert unicycle.STATE_NAMES == ["theta", "omega", "q2", "q3"]


def _fig22() -> LeaderFollowerNetwork:
    a = np.zeros((6, 6))
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)):
        a[i, j] = a[j, i] = 1.0
    return LeaderFollowerNetwork(a, np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0]))


@pytest.mark.parametrize("d", [4, 5])
@pytest.mark.parametrize("seed", range(4))
def test_implicit_correction_solves_the_implicit_step(d: int, seed: int) -> None:
    """``e+ = c + h (rho mu + sigma sig(y+)^2)``, ``y+ = -H e+``, ``mu in Sgn(y+)``, checked component by component."""
    net = _fig22()
    rng = np.random.default_rng(seed)
    h = 0.05
    x0 = rng.normal(size=d)
    # a spread of errors: some components inside the sign's dead zone (all followers at once), some far out
    xhat = x0 + rng.normal(size=(6, d)) * np.array([1e-3, 0.05, 0.5, 3.0, 10.0][:d])
    rho, sigma = rng.uniform(0.5, 3.0, d), rng.uniform(0.5, 5.0, d)
    out = implicit_correction(net.H, np.linalg.inv(net.H), xhat, x0, h, rho, sigma)
    c, e = xhat - x0, out - x0
    y = -net.H @ e
    mu = (e - c - h * sigma * np.sign(y) * y * y) / (h * rho)
    active = np.abs(y) > 1e-9 * (1.0 + np.abs(c).max(axis=0))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(mu[active], np.sign(y[active]), atol=1e-7)
    assert np.all(np.abs(mu[~active]) <= 1.0 + 1e-7)
