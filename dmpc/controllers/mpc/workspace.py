"""One agent's solver workspace for a :class:`~dmpc.controllers.mpc.CondensedMPC`."""

from __future__ import annotations

import math
import sys
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

import solvers
from solvers.base import Solution
from solvers.errors import BackendMisuse, SettingsError, SolverNotFound

from ...errors import ParameterError, ParameterTypeError, SolverSettingsError, UnknownSolverError
from ...validation import MAX_MAGNITUDE
from ..contract import NONFINITE_STATUS

if TYPE_CHECKING:  # pragma: no cover
    from .condensed import CondensedMPC

__all__ = ["MPCWorkspace", "SolveInfo", "usable_qp_vectors"]

#: Inputs whose squared norm passes this take the validators' path (which refuse entries beyond MAX_MAGNITUDE).
_MAX_SQUARE = MAX_MAGNITUDE**2
#: The largest hypot(*q) whose square q.q is finite: sqrt of the largest float.
_ROOT_MAX = math.sqrt(sys.float_info.max)
#: Backend of a workspace created without ``solver=``.
DEFAULT_SOLVER = "osqp"


@dataclass(slots=True)
class SolveInfo:
    """What a solve returned besides the plan.

    Attributes
    ----------
    status : str
        Backend status (``"solved"``, ``"infeasible"``, ``"max_iter"``, ``"failed"``...).
    solve_time : float
        Seconds inside the solver.
    iterations : int
        Solver iterations (0 for the explicit gain).
    success : bool
        Whether the plan is usable (solved and finite).
    backend : str
        Name of the backend that produced it (``"explicit"`` for unconstrained problems).
    z : numpy.ndarray, shape (nz,)
        Full decision vector, slacks included.
    slack : numpy.ndarray, shape (n_slack,)
        State-bound slacks (empty without soft state bounds).
    extras : dict
        Backend extras (e.g. the infeasibility certificate).
    vectors : tuple of numpy.ndarray, optional
        The step's QP vectors ``(q, l, u)`` (with ``P`` and ``C`` of the controller, the whole QP).
    """

    status: str
    solve_time: float
    iterations: int
    success: bool
    backend: str
    z: np.ndarray
    slack: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)
    vectors: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)
    P: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def objective(self) -> float:
        """QP objective ``0.5 z'Pz + q'z`` of the returned point (NaN when not successful)."""
        if not self.success or self.vectors is None or self.P is None:
            return float("nan")
        q = self.vectors[0]
        return float(self.z @ (0.5 * (self.P @ self.z) + q))


class MPCWorkspace:
    """One agent's solver workspace and estimator memory for a :class:`CondensedMPC`.

    The backend is set up with the constant ``P`` and ``C`` on the first
    solve; each :meth:`solve` then only passes the new ``q``, ``l``, ``u``
    (warm-started).  Unconstrained controllers use the exact precomputed gain.

    Parameters
    ----------
    mpc : CondensedMPC
        The controller.
    solver : str, optional
        Backend name (``solvers.available()``); ``"osqp"`` by default.
    solver_settings : mapping, optional
        Backend settings, merged over the controller's ``solver_settings[solver]``.
    estimate_disturbance : bool
        Estimate a constant matched input disturbance from the last transition
        and hold it over the prediction (offset-free tracking).
    """

    def __init__(
        self,
        mpc: CondensedMPC,
        solver: str | None = None,
        solver_settings: Mapping[str, Any] | None = None,
        estimate_disturbance: bool = False,
    ):
        self.mpc = mpc
        requested = DEFAULT_SOLVER if solver is None else solver
        if not isinstance(requested, str):
            raise ParameterTypeError(f"solver must be a backend name (str), got {requested!r}")
        if solver_settings is not None and not (isinstance(solver_settings, Mapping)
                                                and all(isinstance(k, str) for k in solver_settings)):  # fmt: skip
            raise ParameterTypeError(f"solver_settings must be a mapping of setting names, got {solver_settings!r}")
        self.requested = requested
        self.solver = requested if mpc.constrained else "explicit"
        self.settings = {**mpc.solver_settings.get(requested, {}), **dict(solver_settings or {})}
        # An unknown backend, a missing package or a bad setting is refused now, not at the first solve
        # (also when the problem is unconstrained and the exact gain will solve it); the backend itself is
        # made on first use (a team whose solves run elsewhere, e.g. on the array engine, makes none).
        try:
            _check_backend(requested, self.settings)
        except SolverNotFound as exc:
            raise UnknownSolverError(str(exc)) from exc
        except SettingsError as exc:
            raise SolverSettingsError(str(exc)) from exc
        except (BackendMisuse, ValueError, OverflowError) as exc:
            raise ParameterError(f"solver={requested!r} with settings {self.settings}: {exc}") from exc
        except TypeError as exc:  # a setting of the wrong type that the backend's constructor refused
            raise ParameterTypeError(f"solver={requested!r}: a setting has the wrong type ({exc})") from exc
        self.estimate_disturbance = bool(estimate_disturbance)
        self.d_hat = np.zeros(mpc.m)
        self._backend: Any = None
        self._ready = False
        self._build_fast_path()

    def _build_fast_path(self) -> None:
        """Set up the per-call maps of :meth:`solve`: one product gives ``[q; l; u]``.

        ``M [x; u_prev; 0; ref; 1]`` stacks ``q`` (nz), ``l`` and ``u`` (nc):
        the last column holds the constant parts (the slack cost and the
        bounds, ``±inf`` for an open side).  One matrix for a constant
        reference (n,), one for a trajectory (Hp, n); the matrices are the
        controller's, shared by every workspace (:func:`_fast_maps`); each
        workspace has its own input buffers, whose last entry is the constant 1.
        """
        mpc = self.mpc
        n, m, nz, nc, nw = mpc.n, mpc.m, mpc.nz, mpc.nc, mpc.n_w
        self._fast: dict[int, tuple[np.ndarray, ...]] = {}
        for ndim, big in _fast_maps(mpc).items():
            cols = big.shape[1] - 1
            v = np.zeros(cols + 1)
            v[-1] = 1.0
            ref_view = v[n + 2 * m : cols] if ndim == 1 else v[n + 2 * m : cols].reshape(mpc.Hp, n)
            self._fast[ndim] = (big, v, v[:n], v[n : n + m], ref_view)
        self._sx, self._su_shape, self._sr = (n,), (m,), {1: (n,), 2: (mpc.Hp, n)}
        self._sq, self._sl, self._su = slice(0, nz), slice(nz, nz + nc), slice(nz + nc, nz + 2 * nc)
        self._nw, self._plan_shape = nw, (mpc.Hu, m)

    @property
    def backend(self) -> Any:
        """The backend, set up with ``P`` and ``C`` on first use."""
        if not self._ready:
            if self._backend is None:
                self._backend = solvers.make(self.solver, **(self.settings if self.mpc.constrained else {}))
            self._backend.setup(self.mpc.P, self.mpc.C)
            self._ready = True
        return self._backend

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The held disturbance estimate (m,) used in the prediction (zero when not estimating)."""
        return self.d_hat if self.estimate_disturbance else self.mpc._zero_m

    def solve(self, x: object, u_prev: object, ref: object, warm: bool = True) -> tuple[np.ndarray, SolveInfo]:
        """Validate inputs, solve, and return ``(plan (Hu, m), SolveInfo)``; see :meth:`CondensedMPC.solve`.

        The hot path (numeric arrays of the right shapes, finite values)
        checks the shapes by comparing ``.shape`` tuples, copies the inputs
        into a preallocated buffer, tests their finiteness with one dot product
        of that buffer and builds ``q``, ``l``, ``u`` with one matrix-vector
        product; anything else goes through the detailed validators, which
        raise a named error (or accept, e.g. lists, and take the general path).
        """
        vectors = self._fast_vectors(x, u_prev, ref)
        if vectors is None:
            xa, ua, r = self.mpc._check_inputs(x, u_prev, ref)
            vectors = self.mpc.step_vectors(xa, ua, r)
        return self.solve_vectors(*vectors, warm=warm)

    def _fast_vectors(self, x: object, u_prev: object, ref: object) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Return ``(q, l, u)`` for well-formed finite inputs, ``None`` when the validators must look at them.

        Arrays (any numeric dtype) of the expected shapes are copied into the
        buffer as they are; anything else (a list, a wrong shape, a value that
        does not convert to float, a non-finite entry) returns ``None``.
        """
        try:
            ndim = ref.ndim  # type: ignore[attr-defined]
            fast = self._fast.get(ndim)
            if fast is None or ref.shape != self._sr[ndim]:  # type: ignore[attr-defined]
                return None
            if x.shape != self._sx or u_prev.shape != self._su_shape:  # type: ignore[attr-defined]
                return None
            M, v, vx, vu, vr = fast
            vx[:] = x
            vu[:] = u_prev
            vr[...] = ref  # the d_hat entries stay 0: like step_vectors(x, u_prev, ref), solve() predicts without it
        except (AttributeError, TypeError, ValueError):  # not an array, or not numeric: the validators word it
            return None
        if not v.dot(v) <= _MAX_SQUARE:  # NaN / inf / a value near MAX_MAGNITUDE in an input: the validators decide
            return None
        out = M.dot(v)
        return out[self._sq], out[self._sl], out[self._su]

    def solve_vectors(
        self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, warm: bool = True, *, usable: bool = False
    ) -> tuple[np.ndarray, SolveInfo]:
        """Solve from precomputed QP vectors ``q`` (nz,), ``lo``, ``hi`` (nc,).

        Vectors that overflowed (a NaN anywhere, an infinite cost entry, a lower bound at ``+inf`` or an
        upper bound at ``-inf``) are not handed to the backend: the answer is a failed solve of status
        :data:`~dmpc.controllers.contract.NONFINITE_STATUS`, so that the loop applies its non-finite
        policy.  A backend that raises is a failed solve too (status ``"error: <exception>"``, the
        exception in ``extras["exception"]``): the agent falls back and the run goes on.  ``usable=True``
        says the caller has proved what that test checks (:meth:`CondensedMPC.decide` does, from the product
        that made the vectors), and skips it; ``False`` (the default) tests the vectors.
        """
        backend = self._backend if self._ready else self.backend
        # usable_qp_vectors(q, lo, hi) on Python floats (no floating-point flags to silence): q.q is finite
        # (hypot(*q) <= sqrt(max float): NaN fails it, an infinity or an overflowing square too), and
        # sum(l) - sum(u) < inf (open sides make it -inf; a NaN, l = +inf or u = -inf make it NaN or +inf)
        if not usable and not (math.hypot(*q.tolist()) <= _ROOT_MAX and sum(lo.tolist()) - sum(hi.tolist()) < math.inf):
            return self._failed(NONFINITE_STATUS, backend.name, (q, lo, hi), {})
        try:
            sol: Solution = backend.solve(q, lo, hi, warm=warm)
        except Exception as exc:  # a solver failure is recorded, never a crash of the run
            return self._failed(f"error: {type(exc).__name__}", backend.name, (q, lo, hi), {"exception": repr(exc)})
        z = sol.z
        nw = self._nw
        info = SolveInfo(sol.status, sol.solve_time, sol.iterations, sol.found, backend.name, z, z[nw:], sol.extras,
                         (q, lo, hi), self.mpc.P)  # fmt: skip
        return z[:nw].reshape(self._plan_shape), info

    def _failed(self, status: str, backend: str, vectors: tuple[np.ndarray, np.ndarray, np.ndarray],
                extras: dict[str, Any]) -> tuple[np.ndarray, SolveInfo]:  # fmt: skip
        """Return a failed solve: NaN plan and decision vector, the given status."""
        z = np.full(self.mpc.nz, np.nan)
        info = SolveInfo(status, 0.0, 0, False, backend, z, z[self._nw :], extras, vectors, self.mpc.P)
        return z[: self._nw].reshape(self._plan_shape), info


def usable_qp_vectors(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Any:
    """Whether QP vectors can be handed to a backend: finite cost, bounds without NaN and no impossible infinity.

    One test per vector: ``q . q`` is finite (a NaN, an infinity or an overflowing entry fails it) and
    ``sum(l) - sum(u) < inf``: open sides (``l = -inf``, ``u = +inf``) make it ``-inf``, while a NaN,
    ``l = +inf`` or ``u = -inf`` make it NaN or ``+inf``.

    Parameters
    ----------
    q : numpy.ndarray, shape (..., nz)
    lo, hi : numpy.ndarray, shape (..., nc)
        One problem's vectors, or stacks of them (one answer per leading index).

    Returns
    -------
    bool or numpy.ndarray of bool
    """
    ones = np.ones(lo.shape[-1])
    with np.errstate(over="ignore", invalid="ignore"):
        if q.ndim == 1:
            return math.isfinite(q.dot(q)) and float(lo.dot(ones)) - float(hi.dot(ones)) < math.inf
        return np.isfinite(np.einsum("...i,...i->...", q, q)) & (lo @ ones - hi @ ones < np.inf)


#: (backend, settings) pairs :func:`_check_backend` has accepted.
_ACCEPTED: set[tuple[str, str]] = set()


def _check_backend(name: str, settings: Mapping[str, Any]) -> None:
    """Make backend ``name`` with ``settings`` once (raising on a bad name, package or setting); remember the pair."""
    key = (name, repr(sorted(settings.items())))
    if key not in _ACCEPTED:
        solvers.make(name, **settings)
        _ACCEPTED.add(key)


#: The read-only maps of :meth:`MPCWorkspace._build_fast_path`, one pair per controller (every agent sharing a
#: controller shares them: 10,000 agents would otherwise hold 10,000 copies of the same two matrices).
_MAPS: weakref.WeakKeyDictionary[Any, dict[int, np.ndarray]] = weakref.WeakKeyDictionary()


def _fast_maps(mpc: CondensedMPC) -> dict[int, np.ndarray]:
    """Return ``{1: M_const, 2: M_traj}``: ``[q; l; u] = M [x; u_prev; d_hat; ref; 1]`` (read-only, cached)."""
    maps = _MAPS.get(mpc)
    if maps is None:
        nz, nc, nw = mpc.nz, mpc.nc, mpc.n_w
        maps = {}
        for ndim, M in ((1, mpc._M_const), (2, mpc._M_traj)):
            cols = M.shape[1]
            big = np.zeros((nz + 2 * nc, cols + 1))
            big[:nw, :cols] = M[:nw]
            big[nw:nz, cols] = mpc._q_slack
            big[nz : nz + nc, :cols] = -M[nw:]
            big[nz : nz + nc, cols] = mpc._lo_const
            big[nz + nc : nz + 2 * nc, :cols] = -M[nw:]
            big[nz + nc : nz + 2 * nc, cols] = mpc._hi_const
            big.setflags(write=False)
            maps[ndim] = big
        _MAPS[mpc] = maps
    return maps
