"""The team scenario of the solver benchmark (one QP shape over N agents), recorded by the real team loop.

N planar double integrators (``dim = 2``, full-state reference as in the
thesis's chapter 3) with bounds on ``u`` and ``du``, initial positions spread
over the thesis's range [-2, 10], and a fixed random in-neighbour set of 1-3
agents each.  :func:`record_team` runs :func:`dmpc.simulate` (DAQP, exact)
and records every agent's QP of ``steps`` steps after ``warmup`` steps;
``solvers.bench`` replays the recording with BatchedQP and per-agent loops.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from solvers.bench.sets import Recording

from .. import models
from ..controllers.mpc import CondensedMPC
from ..errors import GraphError, NoSpanningTreeWarning, ParameterError
from ..graphs.topology import FixedTopology
from ..scheduler import simulate
from ..validation import positive_int
from .capture import QPCapture

__all__ = ["NeighbourTopology", "random_neighbours", "record_team", "team_controller"]


def team_controller(Hp: int = 10, Hu: int = 5) -> CondensedMPC:
    """Return the team's shared controller: 2D double integrator (state output), ``|u| <= 1``, ``|du| <= 0.2``."""
    return CondensedMPC(models.double_integrator(0.1, 2, output="state"), Hp, Hu, u_bounds=(-1.0, 1.0),
                        du_bounds=(-0.2, 0.2))  # fmt: skip


def random_neighbours(N: int, rng: np.random.Generator, low: int = 1, high: int = 3) -> list[tuple[int, ...]]:
    """Return random in-neighbour sets of ``low..high`` other agents for each of ``N`` agents."""
    out = []
    for i in range(N):
        k = int(rng.integers(low, high + 1))
        others = rng.choice(N - 1, size=min(k, N - 1), replace=False)
        out.append(tuple(int(j + (j >= i)) for j in others))
    return out


class NeighbourTopology(FixedTopology):
    """A fixed graph given by in-neighbour lists, stored sparse, for teams of thousands of agents.

    A :class:`dmpc.graphs.FixedTopology` built from the CSR matrix of the lists (weights 1): ``O(N + E)``
    memory and checks (spanning tree from the strongly connected components); its description is the
    base one (an edge list above :data:`dmpc.graphs.DESCRIBE_DENSE_MAX_N` agents) plus the lists.

    Parameters
    ----------
    neighbours : sequence of sequences of int
        ``neighbours[i]``: the agents ``i`` receives from (each in ``0..N-1``, not ``i``).

    Raises
    ------
    ParameterError
        If an index is out of range.
    GraphError
        If ``neighbours[i]`` contains ``i`` (a self-loop).

    Warns
    -----
    NoSpanningTreeWarning
        If the graph has no directed spanning tree.
    """

    def __init__(self, neighbours: Sequence[Sequence[int]]):
        self.neighbours = [tuple(int(j) for j in nb) for nb in neighbours]
        N = len(self.neighbours)
        senders = np.array([j for nb in self.neighbours for j in nb], dtype=np.intp)
        receivers = np.repeat(np.arange(N), [len(nb) for nb in self.neighbours])
        bad = np.flatnonzero((senders < 0) | (senders >= N))
        if bad.size:
            i, j = int(receivers[bad[0]]), int(senders[bad[0]])
            raise ParameterError(f"neighbours[{i}] must hold agents in 0..{N - 1}, got {j}")
        loops = np.flatnonzero(senders == receivers)
        if loops.size:
            i = int(receivers[loops[0]])
            raise GraphError(f"neighbours[{i}] contains {i} itself (no self-loops)")
        # Duplicates are summed by the CSR conversion: a repeated neighbour keeps weight 1.
        adjacency = sp.csr_array((np.ones(senders.size), (receivers, senders)), shape=(N, N))
        adjacency.data[:] = 1.0
        super().__init__(adjacency)

    def describe(self) -> dict[str, Any]:
        """Return the :class:`~dmpc.graphs.FixedTopology` description plus ``neighbours`` (the lists)."""
        return {**super().describe(), "neighbours": [list(nb) for nb in self.neighbours]}


def record_team(
    N: int, steps: int, Hp: int = 10, Hu: int = 5, seed: int = 0, warmup: int = 0, kind: str = "team"
) -> Recording:
    """Run the team through :func:`dmpc.simulate` and record every agent's QP of ``steps`` steps after ``warmup``.

    Parameters
    ----------
    N : int
        Number of agents.
    steps, warmup : int
        Recorded steps, and unrecorded steps run before them.
    Hp, Hu : int
        Horizons.
    seed : int
        Seed of the initial positions (velocities zero) and the neighbour sets.
    kind : {"team", "table"}
        Label of the recording (what ``solvers.bench`` uses it for).

    Returns
    -------
    solvers.bench.sets.Recording
        ``steps * N`` QPs, step-major, named ``KIND-N{N}-Hp{Hp}-Hu{Hu}``.
    """
    N = positive_int("N", N, minimum=2)
    steps = positive_int("steps", steps)
    warmup = positive_int("warmup", warmup, minimum=0)
    rng = np.random.default_rng(seed)
    mpc = team_controller(Hp, Hu)
    x0 = np.zeros((N, 4))
    rec = QPCapture(start=warmup)
    # The benchmark times QPs, for which any in-neighbour sets do: a random graph without a spanning tree (no
    # consensus) is not a fault of the user's, so its NoSpanningTreeWarning is not shown.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoSpanningTreeWarning)
        topology = NeighbourTopology(random_neighbours(N, rng))
        x0[:, :2] = rng.uniform(-2.0, 10.0, size=(N, 2))  # the thesis's positions span [-2, 10]
        simulate(mpc, topology, x0, warmup + steps, {"solver": "daqp"}, hooks=[rec], progress=False)
    meta = {
        "N": N, "steps": steps, "warmup": warmup, "seed": seed, "loop_solver": "daqp",
        "topology": "random in-neighbour sets of 1-3 agents (fixed)", "x0": "positions U(-2, 10), velocities 0",
    }  # fmt: skip
    description = f"{N} planar double integrators, |u| <= 1, |du| <= 0.2, random 1-3 in-neighbours"
    return rec.recording(f"{kind}-N{N}-Hp{Hp}-Hu{Hu}", kind=kind, family=kind, meta=meta, description=description)
