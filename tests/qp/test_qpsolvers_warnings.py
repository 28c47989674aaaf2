"""A solver's own warnings through qpsolvers are kept with the solution, never printed."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import solvers

pytest.importorskip("qpsolvers")


def _problem():
    rng = np.random.default_rng(3)
    M = rng.standard_normal((8, 8))
    P = M @ M.T + 1e-3 * np.eye(8)  # ill-conditioned enough that 25 OSQP iterations do not converge
    C = np.vstack([np.eye(8), rng.standard_normal((4, 8))])
    return P, C, rng.standard_normal(8), -np.ones(12), np.ones(12)


def test_an_unconverged_osqp_through_qpsolvers_warns_nobody_and_says_so_in_its_solution():
    P, C, q, l, u = _problem()
    ws = solvers.make("qpsolvers:osqp", max_iter=25)
    ws.setup(P, C)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # a solver's warning that escapes fails the test
        sol = ws.solve(q, l, u)
    said = sol.extras.get("warnings", [])
    assert any("maximum iterations" in w for w in said), sol.extras
    assert sol.status == "failed" and not sol.found  # reported as a failure, where the harness counts it
    exact = solvers.make("daqp")  # the QP has an optimum: the failure is OSQP's iteration cap
    exact.setup(P, C)
    assert exact.solve(q, l, u).status == "solved"


def test_a_converged_solve_carries_no_warnings():
    P, C, q, l, u = _problem()
    ws = solvers.make("qpsolvers:osqp")
    ws.setup(P, C)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        sol = ws.solve(q, l, u)
    assert "warnings" not in sol.extras and sol.status == "solved"
