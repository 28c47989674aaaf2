"""``dmpc.fixedtime.bounded`` split by job: every old name still imports from it, each part stays small.

Also the observer gains (2.68) the bounded consensus now shares with the chained one, checked against
the formulas on the eigenvalues of ``H = L + B`` computed here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from layout_checks import assert_imports_without_warning, assert_same_object, assert_small

import dmpc.fixedtime as ft
from dmpc.errors import DimensionError, GainConditionWarning, ParameterError
from dmpc.fixedtime.network import LeaderFollowerNetwork

#: The modules ``bounded.py`` (728 lines) was split into.
PARTS = ("bounded", "bounded_adapters", "bounded_base", "bounded_consensus", "bounded_system", "bounded_tracking")

#: Every name ``dmpc.fixedtime.bounded`` defined before the split (public and private), with its new home.
OLD_NAMES = {
    "NOT_STARTED": "bounded_system",
    "STATE_NAMES": "bounded_system",
    "UNITS": "bounded_system",
    "BoundedUnicycleProtocol": "bounded_consensus",
    "BoundedUnicycleTracking": "bounded_tracking",
    "as_chained": "bounded_system",
    "path_errors": "bounded_system",
    "twist_leader_rhs": "bounded_system",
    "twist_plant_step": "bounded_system",
    "_Adapter": "bounded_adapters",
    "_BoundedBase": "bounded_base",
    "_ConsensusAdapter": "bounded_adapters",
    "_TrackingAdapter": "bounded_adapters",
    "_fixed_steps": "bounded_system",
    "_leader_state": "bounded_system",
    "_validate_states": "bounded_system",
}


@pytest.mark.parametrize("part", PARTS)
def test_each_part_is_small(part: str) -> None:
    assert_small(part)


@pytest.mark.parametrize(("name", "home"), sorted(OLD_NAMES.items()))
def test_old_name_is_the_object_of_its_new_home(name: str, home: str) -> None:
    assert_same_object("bounded", name, home)


def test_old_path_imports_without_a_warning() -> None:
    """The old path is not deprecated: a fresh interpreter imports every old name from it with warnings as errors."""
    assert_imports_without_warning("bounded", list(OLD_NAMES))


def test_public_lists_unchanged() -> None:
    from dmpc.fixedtime import bounded

    assert bounded.__all__ == [
        "STATE_NAMES",
        "UNITS",
        "BoundedUnicycleProtocol",
        "BoundedUnicycleTracking",
        "as_chained",
        "twist_leader_rhs",
        "twist_plant_step",
    ]
    assert ft.BoundedUnicycleProtocol is bounded.BoundedUnicycleProtocol
    assert ft.BoundedUnicycleTracking is bounded.BoundedUnicycleTracking
    assert bounded.STATE_NAMES == ["x", "y", "theta", "v", "omega"]


# ----------------------------------------------------------------------------- shared observer gains (2.68)
def _net(name: str) -> LeaderFollowerNetwork:
    if name == "fig22":  # lambda_max(L + B) > 1
        a = np.zeros((6, 6))
        for i, j in ((0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)):
            a[i, j] = a[j, i] = 1.0
        return LeaderFollowerNetwork(a, np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0]))
    # weak edge and pinning: lambda_max(L + B) < 1, so (2.68) certifies less than the eps asked for
    return LeaderFollowerNetwork(np.array([[0.0, 0.2], [0.2, 0.0]]), np.array([0.3, 0.0]))


def _eig(net: LeaderFollowerNetwork) -> tuple[float, float]:
    lap = np.diag(net.A.sum(axis=1)) - net.A
    ev = np.linalg.eigvalsh(lap + np.diag(net.b))
    return float(ev[0]), float(ev[-1])


def _built(factory: Callable[[], Any], warned: bool) -> Any:
    """``factory()``, checking that it warns of the gain condition exactly when ``warned``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = factory()
    messages = [str(w.message) for w in caught if issubclass(w.category, GainConditionWarning)]
    assert bool(messages) == warned, messages
    if warned:
        assert any("certify only eps" in m for m in messages), messages
    return obj


@pytest.mark.parametrize("graph", ["fig22", "weak"])
@pytest.mark.parametrize("eps", [0.7, 10.0])
def test_gains_268_of_both_observers_follow_the_formulas(graph: str, eps: float) -> None:
    net = _net(graph)
    lmin, lmax = _eig(net)
    u0 = (0.3, 0.7)
    kappa = math.sqrt(lmax / (2 * lmin))
    sig = eps * math.sqrt(net.N) / (2 * lmin) ** 1.5
    bp = _built(lambda: ft.BoundedUnicycleProtocol(net, eps=eps, u0_max=u0), warned=lmax < 1)
    # (x, y, theta) are driven by the estimated speeds: no leader input enters them; (v, omega) by (a, alpha)
    np.testing.assert_allclose(bp.rho, eps * kappa + np.array([0.0, 0.0, 0.0, *u0]), rtol=1e-12)
    np.testing.assert_allclose(bp.sigma, np.full(5, sig), rtol=1e-12)
    up = _built(lambda: ft.UnicycleProtocol(net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, eps=eps, u0_max=u0), lmax < 1)
    np.testing.assert_allclose(up.rho, eps * kappa + np.array([0.0, u0[0], 0.0, u0[1]]), rtol=1e-12)
    np.testing.assert_allclose(up.sigma, np.full(4, sig), rtol=1e-12)
    # certified eps (proof of Theorem 6): min(sqrt(2 lmin) (rho - lead), sigma (2 lmin)^1.5 / sqrt(N))
    want = min(math.sqrt(2 * lmin) * eps * kappa, sig * (2 * lmin) ** 1.5 / math.sqrt(net.N))
    assert want == pytest.approx(eps * min(1.0, math.sqrt(lmax)), rel=1e-12)
    assert bp.eps == pytest.approx(want, rel=1e-12)
    assert up.eps == pytest.approx(want, rel=1e-12)
    # the cascades differ: three stages for the bounded observer, two (2.69) for the chained one
    assert bp.observer_time == pytest.approx(3 * math.pi / want, rel=1e-12)
    assert up.observer_time == pytest.approx(2 * math.pi / want, rel=1e-12)


def test_explicit_gains_certify_eps_and_are_checked_per_observer_size() -> None:
    net = _net("fig22")
    lmin, _ = _eig(net)
    rho, sigma = np.array([3.0, 2.5, 4.0, 3.5, 5.0]), np.array([2.0, 1.0, 3.0, 2.0, 2.0])
    bp = ft.BoundedUnicycleProtocol(net, rho=rho, sigma=sigma, u0_max=(0.5, 1.0))
    net_rho = rho - np.array([0.0, 0.0, 0.0, 0.5, 1.0])
    want = min(math.sqrt(2 * lmin) * net_rho.min(), sigma.min() * (2 * lmin) ** 1.5 / math.sqrt(net.N))
    assert bp.eps == pytest.approx(want, rel=1e-12)
    assert bp.eps_design is None
    # a scalar gain is every component's
    assert np.array_equal(ft.BoundedUnicycleProtocol(net, rho=2.0, sigma=3.0).sigma, np.full(5, 3.0))
    with pytest.raises(DimensionError, match=r"rho must be a scalar or have shape \(5,\)"):
        ft.BoundedUnicycleProtocol(net, rho=np.ones(4), sigma=1.0)
    with pytest.raises(DimensionError, match=r"sigma must be a scalar or have shape \(4,\)"):
        ft.UnicycleProtocol(net, 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8, rho=1.0, sigma=np.ones(5))
    with pytest.raises(ParameterError, match="sigma must be finite and > 0"):
        ft.BoundedUnicycleProtocol(net, rho=1.0, sigma=[1.0, 1.0, 0.0, 1.0, 1.0])
    with pytest.raises(ParameterError, match="either eps or"):
        ft.BoundedUnicycleProtocol(net, eps=1.0, rho=1.0)
    with pytest.raises(ParameterError, match="both rho and sigma"):
        ft.BoundedUnicycleProtocol(net, rho=1.0)


def test_a_sign_gain_below_the_leader_bound_is_refused_by_the_bounded_observer() -> None:
    """The bounded protocol refuses the gains outright (it holds still until ``T_o``, which would be infinite)."""
    with pytest.raises(ParameterError, match=r"rho\[4\] = 0\.5 must exceed the leader's acceleration bound 1"):
        ft.BoundedUnicycleProtocol(_net("fig22"), rho=[1.0, 1.0, 1.0, 1.0, 0.5], sigma=1.0, u0_max=(0.2, 1.0))
