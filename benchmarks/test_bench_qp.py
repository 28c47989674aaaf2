"""pytest-benchmark timings of the solver layer (not part of the default test run).

Run with ``pytest -n 0 benchmarks/ --benchmark-only`` (one process: pytest-benchmark times nothing under the
test-suite's pytest-xdist workers); pin BLAS to one thread (``OPENBLAS_NUM_THREADS=1``) for numbers comparable
with docs/benchmarks.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import solvers
from dmpc.bench.team import record_team, team_controller
from solvers.batched import BatchedQP


@pytest.fixture(scope="module")
def seq():
    """200 agents x 6 steps of the team benchmark's closed loop (Hp=10, Hu=5), recorded by dmpc.simulate."""
    return record_team(200, 6, Hp=10, Hu=5, seed=7, warmup=15).stepwise()


@pytest.mark.parametrize("name", ["daqp", "osqp", "qpsolvers:quadprog", "batched"])
def test_backend_per_qp(benchmark, seq, name):
    """One warm-started backend solve."""
    ws = solvers.make(name)
    ws.setup(seq.P, seq.C)
    cycle = itertools.cycle([(k, 0) for k in range(len(seq.q))])  # one agent's sequence, warm starts as in a loop

    def step():
        k, i = next(cycle)
        return ws.solve(seq.q[k][i], seq.l[k][i], seq.u[k][i])

    sol = benchmark(step)
    assert sol.found


def test_condensed_solve_daqp(benchmark, seq):
    """``CondensedMPC.solve`` with DAQP, validation and packing included."""
    mpc = team_controller(10, 5)
    cycle = itertools.cycle(range(len(seq.q)))

    def step():
        k = next(cycle)
        return mpc.solve(seq.x[k][0], seq.u_prev[k][0], seq.reference[k][0], solver="daqp")

    _, info = benchmark(step)
    assert info.success


def test_batched_team_step(benchmark, seq):
    """One BatchedQP call for 200 agents."""
    bq = BatchedQP(seq.P, seq.C)
    cycle = itertools.cycle(range(len(seq.q)))

    def step():
        k = next(cycle)
        return bq.solve(seq.q[k], seq.l[k], seq.u[k])

    res = benchmark(step)
    assert res.found.all()


def test_daqp_loop_team_step(benchmark, seq):
    """A loop of 200 native DAQP models."""
    import daqp

    models = []
    for i in range(seq.N):
        d = daqp.Model()
        d.setup(seq.P, seq.q[0][i], seq.C, seq.u[0][i], seq.l[0][i])
        models.append(d)
    cycle = itertools.cycle(range(len(seq.q)))

    def step():
        k = next(cycle)
        out = np.empty((seq.N, seq.P.shape[0]))
        for i, d in enumerate(models):
            d.update(f=seq.q[k][i], bupper=seq.u[k][i], blower=seq.l[k][i])
            out[i] = d.solve()[0]
        return out

    benchmark(step)
