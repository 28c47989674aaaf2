"""Closed-loop DMPC runs that record the QPs met along the way.

The loop is the synchronous Jacobi update of SPEC section 4: at step k every
agent builds its reference from its own and its in-neighbours' states at k,
solves its condensed QP (here with the exact DAQP backend), and applies
``u(k) = u(k-1) + du(k)``.  It is a self-contained recorder for test sets,
not the toolkit's scheduler.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..daqp_backend import DAQPBackend
from ..qp import QP

#: The thesis's switching graphs G1 -> G2 -> G3 (SPEC section 5) as in-neighbour lists, agents 0..3.
THESIS_GRAPHS: tuple[tuple[tuple[int, ...], ...], ...] = (
    ((), (0,), (1,), (2,)),  # G1: chain 1 -> 2 -> 3 -> 4
    ((1,), (), (1,), (1,)),  # G2: star rooted at 2
    ((1,), (2,), (3,), ()),  # G3: reverse chain 4 -> 3 -> 2 -> 1
)


@dataclass
class Record:
    """One QP met along a run.

    Attributes
    ----------
    step, agent : int
        Where it was met.
    x : numpy.ndarray, shape (n,)
    u_prev : numpy.ndarray, shape (m,)
    ref : numpy.ndarray, shape (n,)
        The agent's consensus reference.
    """

    step: int
    agent: int
    x: np.ndarray
    u_prev: np.ndarray
    ref: np.ndarray


def references(x: np.ndarray, neighbours: Sequence[Sequence[int]]) -> np.ndarray:
    """Return the consensus references ``r_i = (x_i + sum_j x_j) / (|N_i| + 1)``.

    Parameters
    ----------
    x : numpy.ndarray, shape (N, n)
    neighbours : sequence of N sequences of int
        In-neighbours of each agent.

    Returns
    -------
    numpy.ndarray, shape (N, n)
    """
    r = x.copy()
    for i, nb in enumerate(neighbours):
        if len(nb):
            r[i] = (x[i] + x[list(nb)].sum(axis=0)) / (len(nb) + 1)
    return r


def consensus_run(
    mpc: object,
    x0: np.ndarray,
    steps: int,
    graphs: Sequence[Sequence[Sequence[int]]] = THESIS_GRAPHS,
) -> list[Record]:
    """Run the synchronous DMPC consensus loop and record every agent's QP inputs.

    Parameters
    ----------
    mpc : dmpc.mpc.condensed.CondensedMPC
        Shared controller (incremental form).
    x0 : numpy.ndarray, shape (N, n)
        Initial states.
    steps : int
        Number of steps.
    graphs : sequence of graphs
        Each graph lists every agent's in-neighbours; the active graph cycles
        every step.

    Returns
    -------
    list of Record
        ``steps * N`` records in step-major order.
    """
    x = np.array(x0, dtype=float)
    N = x.shape[0]
    u_prev = np.zeros((N, mpc.m))
    ws = []
    for _ in range(N):
        b = DAQPBackend()
        b.setup(mpc.P, mpc.C)
        ws.append(b)
    out: list[Record] = []
    for k in range(steps):
        ref = references(x, graphs[k % len(graphs)])
        x_next = np.empty_like(x)
        for i in range(N):
            out.append(Record(k, i, x[i].copy(), u_prev[i].copy(), ref[i].copy()))
            du = _first_move(mpc, ws[i], x[i], u_prev[i], ref[i])
            u_prev[i] = u_prev[i] + du
            x_next[i] = mpc.model.A @ x[i] + mpc.model.B @ u_prev[i]
        x = x_next
    return out


def _first_move(mpc: object, backend: DAQPBackend, x: np.ndarray, u_prev: np.ndarray, ref: np.ndarray) -> np.ndarray:
    if mpc.nc == 0:
        q, _, _ = mpc.vectors(x, u_prev, np.tile(ref, mpc.Hp))
        return -np.linalg.solve(mpc.P, q)[: mpc.m]
    q, lo, hi = mpc.vectors(x, u_prev, np.tile(ref, mpc.Hp))
    sol = backend.solve(q, lo, hi)
    if not sol.found:
        return np.zeros(mpc.m)
    return sol.z[: mpc.m]


def to_qps(mpc: object, records: Sequence[Record], name: str) -> list[QP]:
    """Return the QPs of ``records`` (one :class:`~solvers.qp.QP` each), labelled ``name-kSTEP-aAGENT``."""
    qps = []
    for r in records:
        q, lo, hi = mpc.vectors(r.x, r.u_prev, np.tile(r.ref, mpc.Hp))
        qps.append(QP(mpc.P, q, mpc.C, lo, hi, name=f"{name}-k{r.step}-a{r.agent}"))
    return qps


def random_neighbours(N: int, rng: np.random.Generator, low: int = 1, high: int = 3) -> list[tuple[int, ...]]:
    """Return random in-neighbour sets of ``low..high`` other agents for each of ``N`` agents."""
    out = []
    for i in range(N):
        k = int(rng.integers(low, high + 1))
        others = rng.choice(N - 1, size=min(k, N - 1), replace=False)
        out.append(tuple(int(j + (j >= i)) for j in others))
    return out
