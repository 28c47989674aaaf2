"""The benchmark's QP capture: a :func:`dmpc.simulate` hook that stores the condensed QP every agent solves.

>>> from dmpc import graphs, models, simulate
>>> from dmpc.bench import QPCapture
>>> from dmpc.controllers.mpc import CondensedMPC
>>> mpc = CondensedMPC(models.single_integrator(0.1), 5, 2, u_bounds=(-20, 20), du_bounds=(-5, 5))
>>> rec = QPCapture(stride=4)
>>> res = simulate(mpc, graphs.periodic(graphs.thesis_ch3_switching()), [[50], [-35], [60], [-200]], 8,
...                {"solver": "daqp"}, hooks=[rec], progress=False)
>>> len(rec), rec.recording("demo").q.shape
(8, (8, 2))

The QP vectors are the ones the agent's workspace was handed
(``decision.info.detail.vectors`` of a :class:`~dmpc.controllers.mpc.CondensedMPC`
decision); a strategy that does not expose them (the batched one) gets them
recomputed from the agent's state, previous input and reference with the same
formula.  The recording is a :class:`solvers.bench.sets.Recording`, the file
layout ``solvers.bench`` reads.
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np

from solvers.bench.sets import Recording, SparseForm

from ..agent import Agent, Decision
from ..controllers.mpc import CondensedMPC
from ..controllers.mpc.sparse import SparseMPC
from ..errors import ParameterError
from ..validation import positive_int

__all__ = ["QPCapture"]


class QPCapture:
    """Record every (or every ``stride``-th step's) agent QP of a :func:`dmpc.simulate` run.

    Pass it in ``hooks=[capture]``; it is called as ``capture(step, agent,
    decision)`` after every decision, before the plant moves.  All recorded
    agents must share one :class:`~dmpc.controllers.mpc.CondensedMPC` (the
    constant ``P`` and ``C`` are stored once).

    Parameters
    ----------
    stride : int
        Record steps ``start, start + stride, ...``.
    start : int
        First recorded step.
    stop : int, optional
        Steps ``>= stop`` are not recorded.
    agents : collection of int, optional
        Record only these agents (all by default).
    sparse : bool
        Also record the non-condensed QP of every step
        (:class:`~dmpc.controllers.mpc.sparse.SparseMPC`: its constant ``P``,
        ``A``, the per-step vectors and the map back to the condensed ``z``),
        for OSQP on the sparse formulation.  Incremental form only.

    Attributes
    ----------
    mpc : CondensedMPC or None
        The recorded controller (``None`` before the first record).
    """

    def __init__(
        self,
        *,
        stride: int = 1,
        start: int = 0,
        stop: int | None = None,
        agents: Collection[int] | None = None,
        sparse: bool = False,
    ):
        self.stride = positive_int("stride", stride)
        self.start = positive_int("start", start, minimum=0)
        self.stop = None if stop is None else positive_int("stop", stop, minimum=0)
        self.agents = None if agents is None else {int(a) for a in agents}
        self.sparse = bool(sparse)
        self.mpc: CondensedMPC | None = None
        self._sparse_mpc: SparseMPC | None = None
        self._rows: dict[str, list[Any]] = {k: [] for k in ("step", "agent", "q", "l", "u", "x", "u_prev",
                                                             "reference", "status", "sq", "sl", "su")}  # fmt: skip

    def __len__(self) -> int:
        return len(self._rows["step"])

    def wants(self, step: int, agent_id: int) -> bool:
        """Whether the QP of ``agent_id`` at ``step`` is recorded."""
        if step < self.start or (self.stop is not None and step >= self.stop) or (step - self.start) % self.stride:
            return False
        return self.agents is None or agent_id in self.agents

    def __call__(self, step: int, agent: Agent, decision: Decision) -> None:
        """Record the QP ``agent`` solved at ``step`` (the hook protocol of :func:`dmpc.simulate`)."""
        if not self.wants(step, agent.id):
            return
        mpc = agent.controller
        if not isinstance(mpc, CondensedMPC):
            raise ParameterError(f"QPCapture records CondensedMPC agents; agent {agent.id} has a "
                                 f"{type(mpc).__name__}")  # fmt: skip
        if self.mpc is None:
            self.mpc = mpc
            if self.sparse:
                self._sparse_mpc = SparseMPC(mpc)
        elif mpc is not self.mpc:
            raise ParameterError("QPCapture records agents sharing one CondensedMPC (one P and C); agent "
                                 f"{agent.id} has another controller")  # fmt: skip
        ref = np.array(decision.reference, dtype=float)
        d_hat = agent.workspace.disturbance_estimate
        vectors = getattr(decision.info.detail, "vectors", None)
        if vectors is None:  # e.g. the Batched strategy: the same formula, per agent
            vectors = mpc.step_vectors(agent.x, agent.u_prev, ref, d_hat)
        q, lo, hi = vectors
        r = self._rows
        r["step"].append(int(step))
        r["agent"].append(agent.id)
        r["q"].append(np.array(q, dtype=float))
        r["l"].append(np.array(lo, dtype=float))
        r["u"].append(np.array(hi, dtype=float))
        r["x"].append(agent.x.copy())
        r["u_prev"].append(agent.u_prev.copy())
        r["reference"].append(ref)
        r["status"].append(str(decision.info.status))
        if self._sparse_mpc is not None:
            if np.any(d_hat != 0.0):
                raise ParameterError("QPCapture(sparse=True) cannot record agents that estimate a disturbance")
            sq, sl, su = self._sparse_mpc.vectors(agent.x, agent.u_prev, mpc.reference_vector(ref))
            r["sq"].append(sq)
            r["sl"].append(sl)
            r["su"].append(su)

    def recording(
        self, name: str, *, kind: str = "set", family: str = "", description: str = "", meta: dict | None = None
    ) -> Recording:
        """Return what was recorded as a :class:`solvers.bench.sets.Recording`.

        Parameters
        ----------
        name : str
            Label and file stem.
        kind : {"set", "team", "table"}
            What ``solvers.bench`` uses it for.
        family : str
            Test-set name (default ``kind``).
        description : str
        meta : dict, optional
            JSON-able metadata; the controller's description is added as ``controller``.

        Raises
        ------
        ParameterError
            If nothing was recorded.
        """
        if self.mpc is None or not len(self):
            raise ParameterError("QPCapture has recorded nothing (was it passed in hooks= of a CondensedMPC run?)")
        mpc, r = self.mpc, self._rows
        refs = r["reference"]
        if len({a.shape for a in refs}) > 1:  # mixed constant and trajectory references: store trajectories
            refs = [a if a.ndim == 2 else np.tile(a, (mpc.Hp, 1)) for a in refs]
        sparse = None
        if self._sparse_mpc is not None:
            sm = self._sparse_mpc
            to_z = np.rint(sm.to_condensed(np.arange(sm.nw, dtype=float))).astype(int)
            sparse = SparseForm(sm.P, sm.A, np.array(r["sq"]), np.array(r["sl"]), np.array(r["su"]), to_z)
        return Recording(
            name=name, kind=kind, family=family or kind, description=description, Hp=mpc.Hp, Hu=mpc.Hu,
            P=mpc.P.copy(), C=mpc.C.copy(), row_labels=np.array(mpc.row_labels, dtype=str).reshape(mpc.nc),
            q=np.array(r["q"]).reshape(-1, mpc.nz), l=np.array(r["l"]).reshape(-1, mpc.nc),
            u=np.array(r["u"]).reshape(-1, mpc.nc), step=np.array(r["step"], dtype=int),
            agent=np.array(r["agent"], dtype=int), x=np.array(r["x"]), u_prev=np.array(r["u_prev"]),
            reference=np.array(refs), status=np.array(r["status"], dtype=str),
            meta={**(meta or {}), "controller": mpc.describe()}, sparse=sparse,
        )  # fmt: skip

    def save(self, path: str | Path, name: str | None = None, **kwargs: Any) -> Path:
        """Write the recording to ``path`` (``.npz``); ``name`` defaults to the file stem; see :meth:`recording`."""
        path = Path(path)
        return self.recording(name or path.stem, **kwargs).save(path)
