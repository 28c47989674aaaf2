"""dmpc's unicycle NMPC and do-mpc solve the identical NLP (benchmarks/nmpc_dompc.py).

One fixed tracking problem (Hp = 20, rate bounds binding on the first inputs) is solved from the same cold
start by both, to an IPOPT tolerance of 1e-10; the optimal inputs must agree to 1e-6.  The do-mpc
formulation is built independently from do-mpc's own model and objective API, so a difference in the
dynamics, a weight, a bound or the horizon indexing shows up as a different optimum.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("do_mpc")
pytest.importorskip("casadi")


def _bench():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "nmpc_dompc.py"
    spec = importlib.util.spec_from_file_location("nmpc_dompc", path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def test_dmpc_and_dompc_give_the_same_optimal_inputs() -> None:
    b = _bench()
    out = b.solve_fixed(tol=1e-10)
    assert out["dmpc_status"] == "Solve_Succeeded"
    assert out["dompc_status"] == "Solve_Succeeded"
    U, V = out["dmpc"], out["do-mpc"]
    assert U.shape == V.shape == (b.HP, 2)
    assert np.all(np.isfinite(U)) and np.all(np.isfinite(V))
    # The problem is not trivial: the rate bound on v binds at the start (0.2 -> 0.3 -> 0.4 m/s) ...
    assert np.allclose(np.diff(np.r_[out["u_prev"][0], U[:3, 0]]), 0.1, atol=1e-6)
    # ... and the optimum differs from the feedforward.
    assert np.max(np.abs(U - out["u_ref"])) > 1e-2
    assert np.max(np.abs(U - V)) < 1e-6
