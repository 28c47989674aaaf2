"""Settling-time bounds and observer gains against hand-evaluated thesis values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from dmpc.errors import ParameterError
from dmpc.fixedtime import (
    DoubleIntegratorProtocol,
    LeaderFollowerNetwork,
    SingleIntegratorProtocol,
    bounds,
)
from dmpc.graphs import thesis_fig22_followers


@pytest.fixture(scope="module")
def net6() -> LeaderFollowerNetwork:
    return LeaderFollowerNetwork(*thesis_fig22_followers())


def test_si_bound_thesis_232(net6):
    # 2.3.2: alpha = beta = 0.5, T_o = 1 s  ->  T = 1 + pi / 0.5 = 7.283 s ("T = 7.28s")
    p = SingleIntegratorProtocol(net6, alpha=0.5, beta=0.5, a=0.3, eps=math.pi, u0_max=0.1, d_max=0.2)
    assert p.observer_time == pytest.approx(1.0)
    assert p.settling_bound == pytest.approx(7.28, abs=5e-3)
    assert p.settling_bound == pytest.approx(1.0 + 2.0 * 3.14159265, rel=1e-8)
    # Remark 1 (mu = 2) on V = e^2/2: 1 + pi / (2 * 0.5) = 4.1416
    assert p.remark1_bound == pytest.approx(4.1416, abs=1e-4)


def test_di_bound_thesis_242(net6):
    # 2.4.2: eps = 4.18 -> T_o = 2 pi / 4.18 = 1.5032 s ("T_o = 1.5s");
    # 2/sqrt(10) + 2/sqrt(10) = 1.2649; 2 sqrt2/sqrt20 + 2 sqrt2/sqrt20 = 1.2649; T = 4.033 ("T = 4s")
    p = DoubleIntegratorProtocol(net6, 20, 20, 10, 10, a=0.3, eps=4.18, u0_max=0.1, d_max=0.2)
    assert p.observer_time == pytest.approx(1.5032, abs=1e-4)
    assert p.settling_bound == pytest.approx(1.5032 + 1.2649 + 1.2649, abs=2e-4)
    assert p.settling_bound == pytest.approx(4.0, abs=0.05)
    assert p.remark1_bound < p.settling_bound


@pytest.mark.parametrize(
    ("eps", "si", "di"),
    [(math.pi, 1.0, 2.0), (4.18, 0.75157, 1.50315), (0.52, 6.0415, 12.0830), (2 * math.pi, 0.5, 1.0)],
)
def test_observer_time_from_eps(eps, si, di):
    assert bounds.si_observer_time(eps) == pytest.approx(si, abs=1e-4)
    assert bounds.di_observer_time(eps) == pytest.approx(di, abs=1e-4)


def test_lemma2_and_remark1_by_hand():
    # V' <= -V^(1/2) - V^(3/2): Lemma 2 gives 1/(1/2) + 1/(1/2) = 4; Remark 1 (mu = 2) gives pi
    assert bounds.lemma2_bound(1.0, 1.0, 0.5, 1.5) == pytest.approx(4.0)
    assert bounds.remark1_bound(1.0, 1.0, 2.0) == pytest.approx(math.pi)
    assert bounds.remark1_bound(4.0, 1.0, 3.0) == pytest.approx(3 * math.pi / 4)
    # exact comparison time of |e|' = -alpha e^2 - beta from infinity: pi / (2 sqrt(alpha beta))
    alpha, beta = 0.5, 0.5
    exact = quad(lambda e: 1.0 / (alpha * e**2 + beta), 0, np.inf)[0]
    assert bounds.si_remark1_bound(alpha, beta, 0.0) == pytest.approx(exact, rel=1e-8)


def test_sqrt_comparison_time_matches_quadrature():
    for a, b in [(10.0, 10.0), (1.0, 4.0), (0.3, 25.0)]:
        ref = quad(lambda v, a=a, b=b: 1.0 / math.sqrt(a * v + b * v**3), 0, np.inf, limit=200)[0]
        assert bounds.sqrt_comparison_time(a, b) == pytest.approx(ref, rel=1e-6)
        assert bounds.sqrt_comparison_time(a, b) < 2 / math.sqrt(a) + 2 / math.sqrt(b)


def test_observer_gains_by_hand_two_follower_chain():
    # leader -> 1 -- 2: H = [[2, -1], [-1, 1]], eigenvalues (3 -+ sqrt5)/2
    net = LeaderFollowerNetwork([[0, 1], [1, 0]], [1, 0])
    lmin, lmax = (3 - math.sqrt(5)) / 2, (3 + math.sqrt(5)) / 2
    assert net.lambda_min == pytest.approx(lmin)
    assert net.lambda_max == pytest.approx(lmax)
    eps, u0 = 2.0, 0.2
    p = SingleIntegratorProtocol(net, 1.0, 1.0, 1.0, eps=eps, u0_max=u0)
    assert p.sigma == pytest.approx(eps * math.sqrt(2) / (2 * lmin) ** 1.5)
    assert p.rho == pytest.approx(u0 + eps * math.sqrt(lmax / (2 * lmin)))
    q = DoubleIntegratorProtocol(net, 2, 2, 2, 2, 1.0, eps=eps, u0_max=u0)
    assert q.rho1 == pytest.approx(eps * math.sqrt(lmax / (2 * lmin)))
    assert q.rho2 == pytest.approx(u0 + q.rho1)


def test_bound_functions_reject_bad_gains():
    with pytest.raises(ParameterError, match="alpha"):
        bounds.si_settling_bound(0.0, 1.0, 1.0)
    with pytest.raises(ParameterError, match="eps"):
        bounds.si_observer_time(-1.0)
    with pytest.raises(ParameterError, match="mu"):
        bounds.remark1_bound(1.0, 1.0, 1.0)
    with pytest.raises(ParameterError, match="p must"):
        bounds.lemma2_bound(1.0, 1.0, 1.5, 2.0)
