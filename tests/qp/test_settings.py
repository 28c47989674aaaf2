"""Backend settings are checked when a workspace is created; unverified answers respect the hard bounds."""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
import solvers
from dmpc import graphs, models
from solvers.errors import SettingsError


def _mpc(**kw):
    return dmpc.CondensedMPC(models.double_integrator(0.1), Hp=20, Hu=10, u_bounds=(-1, 1), du_bounds=(-0.2, 0.2),
                             **kw)  # fmt: skip


@pytest.mark.parametrize(
    ("name", "settings", "match"),
    [
        ("osqp", {"eps_abz": 1e-1}, r"'osqp' has no setting 'eps_abz' \(did you mean 'eps_abs'\?\); valid settings:"),
        ("osqp", {"eps_abs": -1}, "'osqp' setting 'eps_abs' must be a finite number >= 0, got -1"),
        ("osqp", {"max_iter": 0.5}, "'max_iter' must be an integer >= 1"),
        ("osqp", {"feasibility_tol": 0}, "'feasibility_tol' must be a finite number > 0"),
        ("daqp", {"primal_tol": float("nan")}, "'daqp' setting 'primal_tol' must be a finite number > 0"),
        ("daqp", {"iterlimit": 10}, r"did you mean 'iter_limit'"),
        ("batched", {"daqp_settings": {"bogus": 1}}, "'batched daqp_settings' has no setting 'bogus'"),
        ("explicit", {"eps_abs": 1e-3}, "'explicit' takes no settings"),
        ("qpsolvers:quadprog", {"eps": 1e-3}, "refused the settings"),
    ],
)
def test_bad_settings_are_refused_naming_the_key(name, settings, match):
    with pytest.raises(SettingsError, match=match):
        solvers.make(name, **settings)


def test_a_settings_typo_is_refused_before_the_first_step():
    """On main a typo made 400 of 400 solves fail and the team never moved, without a warning."""
    with pytest.raises(SettingsError, match="eps_abz"):
        dmpc.simulate(
            _mpc(), graphs.ring(4), np.zeros((4, 2)), 400, dmpc.TeamOptions(solver_settings={"eps_abz": 1e-1})
        )
    with pytest.raises(SettingsError, match="eps_abz"):  # also when the problem is unconstrained (exact gain)
        dmpc.simulate(dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=1), graphs.ring(4), np.zeros((4, 1)), 3,
                      dmpc.TeamOptions(solver_settings={"eps_abz": 1e-1}))  # fmt: skip
    with pytest.raises(SettingsError, match="'batched' setting 'max_rounds'"):
        dmpc.simulate(_mpc(), graphs.ring(4), np.zeros((4, 2)), 3, {"solver_settings": {"max_rounds": -1}},
                      strategy="batched")  # fmt: skip
    with pytest.raises(SettingsError, match="'osqp' has no setting 'eps_abz'"):
        dmpc.CondensedMPC(models.single_integrator(0.1), Hp=3, Hu=1, u_bounds=(-1, 1),
                          solver_settings={"osqp": {"eps_abz": 1}}).workspace("osqp")  # fmt: skip


def test_osqp_answer_is_exact_at_huge_states():
    """Main's KKT check accepted an eps-accurate point 1.7e-5 off an active bound at x = 1e12 (DAQP: -1)."""
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1), Hp=10, Hu=5, u_bounds=(-1, 1), du_bounds=(-1, 1))
    for x in (1e6, 1e9, 1e12):
        osqp_plan, info = mpc.solve([x, 0.0], [0.0], [0.0, 0.0], solver="osqp")
        daqp_plan, _ = mpc.solve([x, 0.0], [0.0], [0.0, 0.0], solver="daqp")
        assert info.success
        np.testing.assert_allclose(osqp_plan, daqp_plan, atol=1e-9)


def test_an_unverified_answer_that_breaks_a_bound_is_a_failure():
    mpc = _mpc()
    backend = solvers.make("osqp", exact_polish=False, eps_abs=1e-2, eps_rel=1e-2)
    qp = mpc.qp([30.0, 0.0], [0.0], [0.0, 0.0])
    backend.setup(qp.P, qp.C)
    sol = backend.solve(qp.q, qp.l, qp.u)
    cz = qp.C @ sol.z
    violation = max(np.max(qp.l - cz), np.max(cz - qp.u))
    assert violation > 1e-4  # an inaccurate ADMM answer
    assert not sol.found and sol.status == "failed" and sol.extras["bound_violation"] > 1e-6
    loose = solvers.make("osqp", exact_polish=False, eps_abs=1e-2, eps_rel=1e-2, feasibility_tol=1.0)
    loose.setup(qp.P, qp.C)
    assert loose.solve(qp.q, qp.l, qp.u).found
