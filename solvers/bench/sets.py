"""Recorded test sets: the ``.npz`` files the benchmark reads, one per (test set, Hp, Hu).

``solvers.bench`` never runs a controller: the QPs are recorded by ``dmpc``'s
team loop (``dmpc.simulate`` with the ``dmpc.bench.QPCapture`` hook; ``dmpc
bench`` records them) and this module reads them.  The small quick grid ships
with the package (:data:`QUICK_SETS`, ``solvers/bench/data/quick/``), so
``python -m solvers.bench --quick`` runs on a fresh clone without ``dmpc``.

File layout (``format = "dmpc-qp-recording/1"``, ``numpy.savez_compressed``;
``K`` recorded QPs in step-major order, agents ascending within a step)::

    format, kind, name, family, description   0-d str arrays; kind is "set" (test-set benchmark),
                                              "team" (team benchmark: one QP shape over N agents) or
                                              "table" (headline table); files of the former kind
                                              "fleet" load as "team" (with a DeprecationWarning)
    Hp, Hu                                    0-d int arrays: the controller's horizons
    meta                                      0-d str array: JSON (controller description, topology,
                                              steps, stride, x0, loop solver, digests of spec and code)
    spec_digest, code_digest                  0-d str arrays: what the recorder checks for "up to date"
    P (nz, nz), C (nc, nz)                    the condensed QP's constant matrices, shared by all QPs
    row_labels (nc,)                          block of each row of C ("du", "u", "x_lower", ...)
    q (K, nz), l (K, nc), u (K, nc)           per-QP vectors: min 0.5 z'Pz + q'z  s.t.  l <= Cz <= u
    step (K,), agent (K,)                     where the QP was met in the loop
    x (K, n), u_prev (K, m)                   the agent's state and previous input before the step
    reference (K, n) or (K, Hp, n)            the state reference the agent's controller built
    status (K,)                               the loop solver's status for this QP
    sparse_P_{data,indices,indptr,shape}      optional: the non-condensed QP (CSC, upper triangle of P)
    sparse_A_{data,indices,indptr,shape}      and its constraint matrix, constant;
    sparse_q (K, nw), sparse_l, sparse_u      its per-QP vectors (K, nr);
    sparse_to_condensed (nz,)                 int: z = w[sparse_to_condensed] maps a sparse solution w
                                              to the condensed decision z

The first ``m`` entries of ``z`` are the first move (``du(k)`` or ``u(k)``).
Infinite bounds are stored as ``±inf``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..qp import QP

__all__ = [
    "FORMAT",
    "QUICK_SETS",
    "Recording",
    "SparseForm",
    "Stepwise",
    "export_qpbenchmark",
    "load",
    "load_dir",
]

#: Layout identifier written into every file.
FORMAT = "dmpc-qp-recording/1"
#: The quick recordings shipped as package data (the default of ``python -m solvers.bench``).
QUICK_SETS = Path(__file__).resolve().parent / "data" / "quick"
KINDS = ("set", "team", "table")
#: Former kinds, read as their new name (with a :class:`DeprecationWarning`) for one release.
RENAMED_KINDS = {"fleet": "team"}


@dataclass
class SparseForm:
    """The non-condensed QP of every recorded step, ``min 0.5 w'Pw + q'w  s.t.  l <= A w <= u``.

    Attributes
    ----------
    P : scipy.sparse.csc_matrix, shape (nw, nw)
        Upper triangle of the constant Hessian (OSQP's convention).
    A : scipy.sparse.csc_matrix, shape (nr, nw)
        Constant constraint matrix (dynamics equalities, then bounds).
    q : numpy.ndarray, shape (K, nw)
    l, u : numpy.ndarray, shape (K, nr)
    to_condensed : numpy.ndarray of int, shape (nz,)
        ``z = w[to_condensed]``.
    """

    P: sp.csc_matrix
    A: sp.csc_matrix
    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    to_condensed: np.ndarray

    def condensed(self, w: np.ndarray) -> np.ndarray:
        """Map a sparse solution ``w`` (nw,) to the condensed decision ``z`` (nz,)."""
        return np.asarray(w, dtype=float)[self.to_condensed]


@dataclass
class Stepwise:
    """A recording of every agent at every recorded step, as (S steps, N agents, ...) arrays.

    Attributes
    ----------
    P : numpy.ndarray, shape (nz, nz)
    C : numpy.ndarray, shape (nc, nz)
    q : numpy.ndarray, shape (S, N, nz)
    l, u : numpy.ndarray, shape (S, N, nc)
    x : numpy.ndarray, shape (S, N, n)
    u_prev : numpy.ndarray, shape (S, N, m)
    reference : numpy.ndarray, shape (S, N, n) or (S, N, Hp, n)
    steps : numpy.ndarray of int, shape (S,)
    """

    P: np.ndarray
    C: np.ndarray
    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    x: np.ndarray
    u_prev: np.ndarray
    reference: np.ndarray
    steps: np.ndarray

    @property
    def N(self) -> int:
        """Number of agents."""
        return int(self.q.shape[1])

    @property
    def S(self) -> int:
        """Number of recorded steps."""
        return int(self.q.shape[0])


@dataclass
class Recording:
    """QPs recorded along one closed-loop run (one file of the layout in the module docstring).

    Attributes
    ----------
    name : str
        File stem and label, e.g. ``"di-active-Hp10-Hu5"``.
    kind : {"set", "team", "table"}
        What the benchmark uses it for (the former ``"fleet"`` is read as ``"team"``, with a
        :class:`DeprecationWarning`).
    family : str
        Test-set name (``"di-active"``) or ``kind`` for team and table recordings.
    description : str
    Hp, Hu : int
    P : numpy.ndarray, shape (nz, nz)
    C : numpy.ndarray, shape (nc, nz)
    row_labels : numpy.ndarray of str, shape (nc,)
    q : numpy.ndarray, shape (K, nz)
    l, u : numpy.ndarray, shape (K, nc)
    step, agent : numpy.ndarray of int, shape (K,)
    x : numpy.ndarray, shape (K, n)
    u_prev : numpy.ndarray, shape (K, m)
    reference : numpy.ndarray, shape (K, n) or (K, Hp, n)
    status : numpy.ndarray of str, shape (K,)
    meta : dict
        Decoded ``meta`` JSON (includes ``spec_digest`` and ``code_digest``).
    sparse : SparseForm or None
    """

    name: str
    kind: str
    family: str
    description: str
    Hp: int
    Hu: int
    P: np.ndarray
    C: np.ndarray
    row_labels: np.ndarray
    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    step: np.ndarray
    agent: np.ndarray
    x: np.ndarray
    u_prev: np.ndarray
    reference: np.ndarray
    status: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    sparse: SparseForm | None = None

    def __post_init__(self) -> None:
        if self.kind in RENAMED_KINDS:
            old, self.kind = self.kind, RENAMED_KINDS[self.kind]
            warnings.warn(f"recording {self.name!r}: kind {old!r} is deprecated, read as {self.kind!r} (record it "
                          f"again, or save it, to write the new kind)", DeprecationWarning, stacklevel=3)  # fmt: skip
            if self.family == old:
                self.family = self.kind
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        K, nz, nc = self.q.shape[0], self.P.shape[0], self.C.shape[0]
        shapes = {"P": (nz, nz), "C": (nc, nz), "q": (K, nz), "l": (K, nc), "u": (K, nc), "step": (K,),
                  "agent": (K,), "status": (K,), "row_labels": (nc,)}  # fmt: skip
        for key, shape in shapes.items():
            if np.shape(getattr(self, key)) != shape:
                raise ValueError(f"{key} must have shape {shape}, got {np.shape(getattr(self, key))}")
        for key in ("x", "u_prev", "reference"):
            if np.shape(getattr(self, key))[0] != K:
                raise ValueError(f"{key} must have {K} rows (one per QP), got shape {np.shape(getattr(self, key))}")

    # ------------------------------------------------------------------ sizes
    def __len__(self) -> int:
        return int(self.q.shape[0])

    @property
    def nz(self) -> int:
        """Number of decision variables."""
        return int(self.P.shape[0])

    @property
    def nc(self) -> int:
        """Number of two-sided constraint rows."""
        return int(self.C.shape[0])

    @property
    def n(self) -> int:
        """State size of the agents."""
        return int(self.x.shape[1])

    @property
    def m(self) -> int:
        """Input size (the first ``m`` entries of ``z`` are the first move)."""
        return int(self.u_prev.shape[1])

    @property
    def N(self) -> int:
        """Number of distinct agents recorded."""
        return int(np.unique(self.agent).size)

    # ------------------------------------------------------------------ views
    def qp(self, j: int) -> QP:
        """Return QP ``j`` as a :class:`~solvers.qp.QP` named ``NAME-kSTEP-aAGENT``."""
        return QP(self.P, self.q[j], self.C, self.l[j], self.u[j],
                  name=f"{self.name}-k{int(self.step[j])}-a{int(self.agent[j])}")  # fmt: skip

    def qps(self) -> list[QP]:
        """Return every recorded QP, in order."""
        return [self.qp(j) for j in range(len(self))]

    def subset(self, indices: Iterable[int]) -> Recording:
        """Return a recording of the QPs ``indices`` only (same matrices)."""
        idx = np.asarray(list(indices), dtype=int)
        sparse = None
        if self.sparse is not None:
            sparse = replace(self.sparse, q=self.sparse.q[idx], l=self.sparse.l[idx], u=self.sparse.u[idx])
        return replace(self, q=self.q[idx], l=self.l[idx], u=self.u[idx], step=self.step[idx], agent=self.agent[idx],
                       x=self.x[idx], u_prev=self.u_prev[idx], reference=self.reference[idx],
                       status=self.status[idx], sparse=sparse)  # fmt: skip

    def stepwise(self) -> Stepwise:
        """Return the recording as (steps, agents, ...) arrays.

        Raises
        ------
        ValueError
            If some agent was not recorded at some recorded step.
        """
        steps, agents = np.unique(self.step), np.unique(self.agent)
        S, N = steps.size, agents.size
        if len(self) != S * N or not np.array_equal(self.step.reshape(S, N), np.repeat(steps, N).reshape(S, N)) \
                or not np.array_equal(self.agent.reshape(S, N), np.tile(agents, (S, 1))):  # fmt: skip
            raise ValueError(f"recording {self.name!r} does not hold every agent at every recorded step")

        def shape(a: np.ndarray) -> np.ndarray:
            return a.reshape(S, N, *a.shape[1:])

        return Stepwise(self.P, self.C, shape(self.q), shape(self.l), shape(self.u), shape(self.x),
                        shape(self.u_prev), shape(self.reference), steps)  # fmt: skip

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write the recording to ``path`` (``.npz``, compressed) in the layout of the module docstring."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            "format": np.array(FORMAT), "kind": np.array(self.kind), "name": np.array(self.name),
            "family": np.array(self.family), "description": np.array(self.description),
            "Hp": np.array(self.Hp), "Hu": np.array(self.Hu),
            "meta": np.array(json.dumps(self.meta, sort_keys=True)),
            "spec_digest": np.array(str(self.meta.get("spec_digest", ""))),
            "code_digest": np.array(str(self.meta.get("code_digest", ""))),
            "P": self.P, "C": self.C, "row_labels": np.asarray(self.row_labels, dtype=str),
            "q": self.q, "l": self.l, "u": self.u, "step": self.step.astype(np.int64),
            "agent": self.agent.astype(np.int64), "x": self.x, "u_prev": self.u_prev, "reference": self.reference,
            "status": np.asarray(self.status, dtype=str),
        }  # fmt: skip
        if self.sparse is not None:
            s = self.sparse
            for key, mat in (("P", s.P), ("A", s.A)):
                mat = sp.csc_matrix(mat)
                arrays[f"sparse_{key}_data"], arrays[f"sparse_{key}_indices"] = mat.data, mat.indices
                arrays[f"sparse_{key}_indptr"], arrays[f"sparse_{key}_shape"] = mat.indptr, np.array(mat.shape)
            arrays.update({"sparse_q": s.q, "sparse_l": s.l, "sparse_u": s.u,
                           "sparse_to_condensed": s.to_condensed.astype(np.int64)})  # fmt: skip
        with open(path, "wb") as fh:  # savez_compressed would append ".npz" to a name without it
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        """Read a file written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is not a recording of this layout.
        """
        with np.load(path, allow_pickle=False) as d:
            fmt = str(d["format"]) if "format" in d else ""
            if fmt != FORMAT:
                raise ValueError(f"{path} is not a QP recording of layout {FORMAT!r} (format {fmt!r})")
            sparse = None
            if "sparse_q" in d:

                def mat(key: str) -> sp.csc_matrix:
                    parts = (d[f"sparse_{key}_data"], d[f"sparse_{key}_indices"], d[f"sparse_{key}_indptr"])
                    return sp.csc_matrix(parts, shape=tuple(d[f"sparse_{key}_shape"]))

                sparse = SparseForm(mat("P"), mat("A"), d["sparse_q"], d["sparse_l"], d["sparse_u"],
                                    d["sparse_to_condensed"].astype(int))  # fmt: skip
            return cls(
                name=str(d["name"]), kind=str(d["kind"]), family=str(d["family"]), description=str(d["description"]),
                Hp=int(d["Hp"]), Hu=int(d["Hu"]), P=d["P"], C=d["C"], row_labels=d["row_labels"], q=d["q"],
                l=d["l"], u=d["u"], step=d["step"].astype(int), agent=d["agent"].astype(int), x=d["x"],
                u_prev=d["u_prev"], reference=d["reference"], status=d["status"], meta=json.loads(str(d["meta"])),
                sparse=sparse,
            )  # fmt: skip


def load(path: str | Path) -> Recording:
    """Read one recording (see :meth:`Recording.load`)."""
    return Recording.load(path)


def load_dir(directory: str | Path | None = None, kinds: Sequence[str] | None = None) -> list[Recording]:
    """Read every recording ``*.npz`` of ``directory`` (default :data:`QUICK_SETS`), sorted by kind and name.

    Parameters
    ----------
    directory : path, optional
        Directory holding the recordings (not searched recursively).
    kinds : sequence of str, optional
        Only recordings of these kinds (``"fleet"`` is the former name of ``"team"``).

    Raises
    ------
    FileNotFoundError
        If ``directory`` holds no recording.
    """
    directory = QUICK_SETS if directory is None else Path(directory)
    paths = sorted(Path(directory).glob("*.npz"))
    if not paths:
        raise FileNotFoundError(f"sets directory {directory} holds no recordings (*.npz); record them with "
                                "`dmpc bench --record-only --sets DIR`")  # fmt: skip
    recs = [Recording.load(p) for p in paths]
    if kinds is not None:
        kinds = {RENAMED_KINDS.get(k, k) for k in kinds}
        recs = [r for r in recs if r.kind in kinds]
    order = {k: i for i, k in enumerate(KINDS)}
    return sorted(recs, key=lambda r: (order[r.kind], r.family, r.Hp, r.Hu, r.name))


def export_qpbenchmark(recordings: Iterable[Recording], directory: str | Path) -> list[Path]:
    """Write every QP as ``directory/<family>/<name>-kSTEP-aAGENT.npz`` (qpbenchmark's one-file-per-QP layout).

    Each file holds ``P, q, C, l, u`` plus the inequality form ``G, h`` and
    empty ``A, b`` (:meth:`solvers.QP.save`).  Returns the paths.
    """
    paths = []
    for rec in recordings:
        for qp in rec.qps():
            paths.append(qp.save(Path(directory) / rec.family / f"{qp.name}.npz"))
    return paths
