"""Discrete-time linear agent models ``x(k+1) = A x(k) + B u(k)``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import DimensionError, ParameterError
from .validation import as_array, positive_float, positive_int


@dataclass(frozen=True)
class LinearModel:
    """A discrete-time linear model ``x(k+1) = A x(k) + B u(k)``.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    T : float
        Sampling period in seconds (> 0).

    Raises
    ------
    DimensionError
        If ``A`` is not square or ``B`` has a different number of rows.
    ParameterError
        If an entry is non-finite or ``T <= 0``.
    """

    A: np.ndarray
    B: np.ndarray
    T: float

    def __post_init__(self) -> None:
        A = as_array("A", self.A, (None, None))
        if A.shape[0] != A.shape[1]:
            raise DimensionError(f"A must be square (n, n), got shape {A.shape}")
        B = np.asarray(self.B, dtype=float)
        if B.ndim == 1:
            B = B.reshape(-1, 1)
        B = as_array("B", B, (A.shape[0], None))
        if B.shape[1] < 1:
            raise DimensionError(f"B must have at least one column, got shape {B.shape}")
        A.setflags(write=False)
        B.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "T", positive_float("T", self.T))

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return ``A x + B u`` for ``x`` (n,) and ``u`` (m,)."""
        return self.A @ x + self.B @ u

    def describe(self) -> dict[str, object]:
        """Return a JSON-able description (for run metadata)."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "T": self.T}


def discretize(Ac: np.ndarray, Bc: np.ndarray, T: float, method: str = "zoh") -> LinearModel:
    """Discretise ``x' = Ac x + Bc u`` with sampling period ``T``.

    Parameters
    ----------
    Ac : array_like, shape (n, n)
        Continuous-time state matrix.
    Bc : array_like, shape (n, m)
        Continuous-time input matrix.
    T : float
        Sampling period in seconds.
    method : {"zoh", "euler"}
        ``"zoh"``: exact zero-order hold, ``A = e^{Ac T}``,
        ``B = int_0^T e^{Ac s} ds Bc`` (via the block matrix exponential);
        ``"euler"``: forward difference, ``A = I + T Ac``, ``B = T Bc``.

    Returns
    -------
    LinearModel
    """
    T = positive_float("T", T)
    Ac = as_array("Ac", Ac, (None, None))
    if Ac.shape[0] != Ac.shape[1]:
        raise DimensionError(f"Ac must be square (n, n), got shape {Ac.shape}")
    Bc = np.asarray(Bc, dtype=float)
    Bc = as_array("Bc", Bc.reshape(-1, 1) if Bc.ndim == 1 else Bc, (Ac.shape[0], None))
    n, m = Bc.shape
    if method == "zoh":
        block = np.zeros((n + m, n + m))
        block[:n, :n] = Ac * T
        block[:n, n:] = Bc * T
        E = scipy.linalg.expm(block)
        return LinearModel(E[:n, :n], E[:n, n:], T)
    if method == "euler":
        return LinearModel(np.eye(n) + T * Ac, T * Bc, T)
    raise ParameterError(f"method must be 'zoh' or 'euler', got {method!r}")


def single_integrator(T: float = 0.1, dim: int = 1) -> LinearModel:
    """Return the single integrator ``x(k+1) = x(k) + T u(k)`` in ``dim`` dimensions (thesis (3.22)).

    Parameters
    ----------
    T : float
        Sampling period in seconds.
    dim : int
        Number of independent axes; state and input are both ``(dim,)``.
    """
    dim = positive_int("dim", dim)
    return discretize(np.zeros((dim, dim)), np.eye(dim), T, "zoh")


def double_integrator(T: float = 0.1, dim: int = 1) -> LinearModel:
    """Return the zero-order-hold double integrator in ``dim`` dimensions (thesis (3.26)).

    The state is ``(p_1..p_dim, v_1..v_dim)`` and the input the accelerations.
    For ``T = 0.1`` and ``dim = 1`` this gives ``A = [[1, 0.1], [0, 1]]`` and
    ``B = [[0.005], [0.1]]``, the thesis's (3.26).  The thesis calls it a
    forward difference, but ``B[0] = T^2/2`` is the exact zero-order hold
    (forward difference would give ``B[0] = 0``).
    """
    dim = positive_int("dim", dim)
    Ac = np.zeros((2 * dim, 2 * dim))
    Ac[:dim, dim:] = np.eye(dim)
    Bc = np.vstack([np.zeros((dim, dim)), np.eye(dim)])
    return discretize(Ac, Bc, T, "zoh")
