"""The topology's graphs as edge lists over the team's rows, and the consensus sums of one step.

The array engine stacks ``R`` runs of ``N`` agents into ``L = R N`` rows (run ``r``, agent ``i`` is row
``r N + i``).  Every directed edge ``j -> i`` of any graph of the topology is one *link* (the union of the
graphs, sorted by receiver then sender, repeated per run); each distinct graph is a subset of the links
with its weights ``a_ij`` and a CSR matrix (rows: receivers, columns: the graph's links) whose data are
set each step to ``a_ij`` times "the message was heard".  One sparse product then gives every agent's
``sum_j a_ij y_j`` over the messages it heard, in the order of its in-neighbours (the order the
per-agent reference sums them in), and one weighted count its normaliser ``1 + sum_j a_ij``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..graphs import Topology

__all__ = ["GraphLinks", "TeamGraphs"]


@dataclass
class GraphLinks:
    """The links of one distinct graph, over all runs.

    Attributes
    ----------
    link : numpy.ndarray of int, shape (E,)
        Index of each edge among the team's links (:attr:`TeamGraphs.receiver`...).
    receiver, sender : numpy.ndarray of int, shape (E,)
        Rows of the receiving and the sending agent.
    weight : numpy.ndarray, shape (E,)
        ``a_ij`` (``weighted``) or 1 (the thesis's unweighted average (3.14)).
    sums : scipy.sparse.csr_array, shape (L, E)
        Receivers by edges; its ``data`` (``weight`` times the heard mask) is rewritten every step.
    """

    link: np.ndarray
    receiver: np.ndarray
    sender: np.ndarray
    weight: np.ndarray
    sums: sp.csr_array

    def heard_sums(self, heard: np.ndarray, content: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(sum_j a_ij c_j, 1 + sum_j a_ij)`` per row over the heard edges.

        Parameters
        ----------
        heard : numpy.ndarray of bool, shape (E,)
            Whether each edge's message is used at this step.
        content : numpy.ndarray, shape (E, P)
            What each edge carries (finite where ``heard``; anything elsewhere).

        Returns
        -------
        total : numpy.ndarray, shape (L, P)
        mass : numpy.ndarray, shape (L,)
        """
        data = np.where(heard, self.weight, 0.0)
        self.sums.data[:] = data
        masked = np.where(heard[:, None], content, 0.0)  # an unheard edge may hold NaN: 0 * NaN would leak
        total = self.sums @ masked
        mass = 1.0 + np.bincount(self.receiver, weights=data, minlength=self.sums.shape[0])
        return total, mass


class TeamGraphs:
    """Every graph of a topology as links over ``runs`` copies of the team, built once per distinct graph.

    Parameters
    ----------
    topology : Topology
        The team's (validated) topology, ``N`` agents.
    runs : int
        Number of runs stacked (``R``).
    weighted : bool
        Use ``a_ij`` as weights (else 1 for every in-neighbour).

    Attributes
    ----------
    receiver, sender : numpy.ndarray of int, shape (R E_u,)
        Rows of every link (the union of the graphs' edges, per run).
    run : numpy.ndarray of int, shape (R E_u,)
        Run of every link.
    local_receiver, local_sender : numpy.ndarray of int, shape (R E_u,)
        Agent ids of every link within its run (what the channel's draws are a function of).
    """

    def __init__(self, topology: Topology, runs: int, weighted: bool):
        self.topology = topology
        N = topology.n_agents
        self.N, self.R, self.L = N, int(runs), N * int(runs)
        mats = topology.sparse_graphs
        pattern = sp.csr_array((N, N), dtype=float)
        for m in mats:  # the stored entries of every graph (the per-agent loop's in-neighbour lists)
            m = sp.csr_array(m)
            pattern = pattern + sp.csr_array((np.ones(m.indices.size), m.indices, m.indptr), shape=(N, N))
        pattern = sp.csr_array(pattern)
        pattern.sort_indices()
        recv_u = np.repeat(np.arange(N), np.diff(pattern.indptr))
        send_u = pattern.indices.astype(np.intp)
        self.n_union = recv_u.size
        keys_u = recv_u * N + send_u
        offs = np.repeat(np.arange(self.R), self.n_union)
        self.run = offs
        self.local_receiver = np.tile(recv_u, self.R)
        self.local_sender = np.tile(send_u, self.R)
        self.receiver = offs * N + self.local_receiver
        self.sender = offs * N + self.local_sender
        self._graphs: list[GraphLinks] = []
        built: dict[int, GraphLinks] = {}
        for g in range(topology.n_graphs):
            key = id(topology.neighbors(g))  # identical graphs share one neighbour tuple
            if key not in built:
                built[key] = self._graph(mats[g], keys_u, weighted)
            self._graphs.append(built[key])

    def _graph(self, csr: sp.csr_array, keys_u: np.ndarray, weighted: bool) -> GraphLinks:
        N, R, n_union = self.N, self.R, self.n_union
        csr = sp.csr_array(csr)
        csr.sort_indices()
        recv = np.repeat(np.arange(N), np.diff(csr.indptr))
        send = csr.indices.astype(np.intp)
        w = csr.data.astype(float) if weighted else np.ones(send.size)
        local = np.searchsorted(keys_u, recv * N + send)
        E = send.size
        run = np.repeat(np.arange(R), E)
        link = run * n_union + np.tile(local, R)
        receiver = run * N + np.tile(recv, R)
        sender = run * N + np.tile(send, R)
        counts = np.bincount(receiver, minlength=self.L)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        sums = sp.csr_array((np.zeros(R * E), np.arange(R * E), indptr), shape=(self.L, R * E))
        return GraphLinks(link, receiver, sender, np.tile(w, R), sums)

    @property
    def n_links(self) -> int:
        """Number of links over all runs (``R E_u``)."""
        return self.receiver.size

    def graph(self, g: int) -> GraphLinks:
        """Return the links of graph ``g`` (shared by identical graphs)."""
        return self._graphs[g]
