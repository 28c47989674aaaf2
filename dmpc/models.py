"""Discrete-time linear agent models ``x(k+1) = A x(k) + B u(k)``, ``y = C x``.

The output ``y = C x`` is the quantity a team agrees on (positions for the
integrator models).  A model built by :func:`discretize` remembers its
continuous-time matrices, so a plant can also advance it by other step
lengths (teams whose agents sample at different rates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import DimensionError, ParameterError
from .validation import as_array, choice, numbers, positive_float, positive_int
from .validation import names as text_names

#: Largest ``dim`` of the integrator models (their matrices are dense).
MAX_DIM = 1000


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
    C : array_like, shape (p, n), optional
        Output matrix of the shared output ``y = C x`` (the quantity the team
        agrees on); the identity (the whole state) by default.
    Ac, Bc : array_like, optional
        The continuous-time model ``x' = Ac x + Bc u`` this one discretises
        (set by :func:`discretize`); needed only to advance the model by a step
        other than ``T``.
    method : {"zoh", "euler"}
        How ``Ac, Bc`` were discretised.
    state_names : tuple of str, optional
        Names of the state components (e.g. ``("p_1", "v_1")``), used in
        figures and saved tables; ``x_1..x_n`` by default.
    state_units, input_units : tuple of str, optional
        Units of the states and the inputs (e.g. ``("m", "m/s")``, ``("m/s^2",)``),
        used to label figures; none by default.

    Raises
    ------
    DimensionError
        If ``A`` is not square, ``B`` or ``C`` do not match it.
    ParameterError
        If an entry is non-finite or ``T <= 0``.
    """

    A: np.ndarray
    B: np.ndarray
    T: float
    C: np.ndarray | None = None
    Ac: np.ndarray | None = None
    Bc: np.ndarray | None = None
    method: str = "zoh"
    state_names: tuple[str, ...] | None = None
    state_units: tuple[str, ...] | None = None
    input_units: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        A = as_array("A", self.A, (None, None))
        if A.shape[0] != A.shape[1]:
            raise DimensionError(f"A must be square (n, n), got shape {A.shape}")
        B = numbers("B", self.B, f"({A.shape[0]}, m)")
        if B.ndim == 1:
            B = B.reshape(-1, 1)
        B = as_array("B", B, (A.shape[0], None))
        if B.shape[1] < 1:
            raise DimensionError(f"B must have at least one column, got shape {B.shape}")
        n = A.shape[0]
        C = np.eye(n) if self.C is None else numbers("C", self.C, f"(p, {n})")
        if C.ndim == 1:
            C = C.reshape(1, -1)
        C = as_array("C", C, (None, n))
        if C.shape[0] < 1:
            raise DimensionError(f"C must have at least one row, got shape {C.shape}")
        if (self.Ac is None) != (self.Bc is None):
            raise ParameterError("Ac and Bc (the continuous-time model) go together")
        Ac = Bc = None
        if self.Ac is not None:
            Ac = as_array("Ac", self.Ac, (n, n))
            Bc = numbers("Bc", self.Bc, f"({n}, {B.shape[1]})")
            Bc = as_array("Bc", Bc.reshape(n, -1) if Bc.size == n * B.shape[1] else Bc, (n, B.shape[1]))
            Ac.setflags(write=False)
            Bc.setflags(write=False)
        choice("method", self.method, ("zoh", "euler"), pair=True)
        names = None if self.state_names is None else text_names("state_names", self.state_names, n)
        for arr in (A, B, C):
            arr.setflags(write=False)
        put = object.__setattr__
        put(self, "A", A)
        put(self, "B", B)
        put(self, "C", C)
        put(self, "Ac", Ac)
        put(self, "Bc", Bc)
        put(self, "state_names", names)
        for field_name, size in (("state_units", n), ("input_units", B.shape[1])):
            value = getattr(self, field_name)
            if value is not None:
                put(self, field_name, text_names(field_name, value, size))
        put(self, "T", positive_float("T", self.T))

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def p(self) -> int:
        """Output dimension (rows of ``C``)."""
        return self.C.shape[0]

    @property
    def output_is_state(self) -> bool:
        """Whether ``C`` is the identity (the team agrees on the whole state)."""
        return self.C.shape[0] == self.C.shape[1] and bool(np.array_equal(self.C, np.eye(self.n)))

    @property
    def names(self) -> tuple[str, ...]:
        """State names: ``state_names`` or ``x_1..x_n``."""
        return self.state_names or tuple(f"x_{i + 1}" for i in range(self.n))

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return ``A x + B u`` for ``x`` (n,) and ``u`` (m,)."""
        return self.A @ x + self.B @ u

    def with_output(self, C: object) -> LinearModel:
        """Return the same model with output matrix ``C`` (p, n)."""
        return LinearModel(self.A, self.B, self.T, C, self.Ac, self.Bc, self.method, self.state_names,
                           self.state_units, self.input_units)  # fmt: skip

    def describe(self) -> dict[str, object]:
        """Return a JSON-able description (for run metadata; :meth:`from_description` inverts it)."""
        out: dict[str, object] = {"A": self.A.tolist(), "B": self.B.tolist(), "T": self.T}
        if not self.output_is_state:
            out["C"] = self.C.tolist()
        if self.Ac is not None:
            out.update(Ac=self.Ac.tolist(), Bc=self.Bc.tolist(), method=self.method)
        for key in ("state_names", "state_units", "input_units"):
            if getattr(self, key) is not None:
                out[key] = list(getattr(self, key))
        return out

    @classmethod
    def from_description(cls, data: dict[str, object]) -> LinearModel:
        """Inverse of :meth:`describe`."""
        known = {"A", "B", "T", "C", "Ac", "Bc", "method", "state_names", "state_units", "input_units"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"model description has unknown keys {unknown}; known: {sorted(known)}")
        return cls(**{k: v for k, v in data.items()})  # type: ignore[arg-type]


def discretize(
    Ac: np.ndarray,
    Bc: np.ndarray,
    T: float,
    method: str = "zoh",
    *,
    C: object = None,
    state_names: object = None,
    state_units: object = None,
    input_units: object = None,
) -> LinearModel:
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
    C : array_like, shape (p, n), optional
        Output matrix (identity by default).
    state_names : sequence of str, optional
        Names of the states.
    state_units, input_units : sequence of str, optional
        Units of the states and inputs (figure labels).

    Returns
    -------
    LinearModel
        Remembering ``Ac``, ``Bc`` and ``method``.
    """
    T = positive_float("T", T)
    Ac = as_array("Ac", Ac, (None, None))
    if Ac.shape[0] != Ac.shape[1]:
        raise DimensionError(f"Ac must be square (n, n), got shape {Ac.shape}")
    Bc = numbers("Bc", Bc, f"({Ac.shape[0]}, m)")
    Bc = as_array("Bc", Bc.reshape(-1, 1) if Bc.ndim == 1 else Bc, (Ac.shape[0], None))
    n, m = Bc.shape
    choice("method", method, ("zoh", "euler"), pair=True)
    if method == "zoh":
        block = np.zeros((n + m, n + m))
        block[:n, :n] = Ac * T
        block[:n, n:] = Bc * T
        E = scipy.linalg.expm(block)
        return LinearModel(E[:n, :n], E[:n, n:], T, C, Ac, Bc, "zoh", state_names, state_units,
                           input_units)  # type: ignore[arg-type]  # fmt: skip
    return LinearModel(np.eye(n) + T * Ac, T * Bc, T, C, Ac, Bc, "euler", state_names, state_units,
                       input_units)  # type: ignore[arg-type]  # fmt: skip


def single_integrator(T: float = 0.1, dim: int = 1) -> LinearModel:
    """Return the single integrator ``x(k+1) = x(k) + T u(k)`` in ``dim`` dimensions (thesis (3.22)).

    Parameters
    ----------
    T : float
        Sampling period in seconds.
    dim : int
        Number of independent axes; state and input are both ``(dim,)``.

    Returns
    -------
    LinearModel
        State ``(p_1..p_dim)``, output the positions (the whole state).
    """
    dim = positive_int("dim", dim, maximum=MAX_DIM)
    names = tuple(f"p_{i + 1}" for i in range(dim))
    return discretize(np.zeros((dim, dim)), np.eye(dim), T, "zoh", state_names=names, state_units=("m",) * dim,
                      input_units=("m/s",) * dim)  # fmt: skip


def double_integrator(T: float = 0.1, dim: int = 1, output: str = "position") -> LinearModel:
    """Return the zero-order-hold double integrator in ``dim`` dimensions (thesis (3.26)).

    The state is ``(p_1..p_dim, v_1..v_dim)`` and the input the accelerations.
    With ``output="position"`` (default) the team agrees on the positions,
    ``y = (p_1..p_dim)``; ``output="state"`` shares the whole state, as the
    thesis's reference (3.14) does in its chapter 3 experiments.
    For ``T = 0.1`` and ``dim = 1`` this gives ``A = [[1, 0.1], [0, 1]]`` and
    ``B = [[0.005], [0.1]]``, the thesis's (3.26).  The thesis calls it a
    forward difference, but ``B[0] = T^2/2`` is the exact zero-order hold
    (forward difference would give ``B[0] = 0``).
    """
    dim = positive_int("dim", dim, maximum=MAX_DIM)
    choice("output", output, ("position", "state"), pair=True)
    Ac = np.zeros((2 * dim, 2 * dim))
    Ac[:dim, dim:] = np.eye(dim)
    Bc = np.vstack([np.zeros((dim, dim)), np.eye(dim)])
    C = np.hstack([np.eye(dim), np.zeros((dim, dim))]) if output == "position" else None
    names = tuple(f"{s}_{i + 1}" for s in "pv" for i in range(dim))
    return discretize(Ac, Bc, T, "zoh", C=C, state_names=names, state_units=("m",) * dim + ("m/s",) * dim,
                      input_units=("m/s^2",) * dim)  # fmt: skip
