"""Input validation helpers shared by the public entry points.

Each helper converts its input to a float ``numpy`` array, checks shape and
finiteness, and raises a :class:`~dmpc.errors.DMPCError` subclass whose message
names the parameter, the value received and the value expected.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import DimensionError, InfeasibleBoundsError, ParameterError, ParameterTypeError

Shape = Sequence[int | None]

#: Largest magnitude the NaN policy counts as a number.  Beyond it a square overflows (1e150 ** 2 = 1e300,
#: within a few decades of the largest float64), so a quadratic cost, a distance or a consensus measure of
#: the value would be infinite or NaN: such a value is treated as non-finite.
MAX_MAGNITUDE = 1e150


#: The dtype of float64 arrays, compared by identity (``arr.dtype is FLOAT64``) on the hot paths.
FLOAT64 = np.dtype(np.float64)


def in_range(values: np.ndarray) -> bool:
    """Whether every entry of ``values`` is finite and at most :data:`MAX_MAGNITUDE` in magnitude.

    Parameters
    ----------
    values : numpy.ndarray
        Float array of any shape (an empty array is in range).

    Returns
    -------
    bool
        ``False`` for NaN, infinite or overflowing entries: the test of the NaN policy of
        :func:`dmpc.simulate` (``on_nonfinite``).
    """
    if values.ndim == 1 and values.shape[0] <= 16 and values.dtype.kind == "f":  # one agent's vector, as floats
        return all(-MAX_MAGNITUDE <= v <= MAX_MAGNITUDE for v in values.tolist())
    # float(...): the bound compared as a float64 (against a float32 maximum it would round up to inf)
    return float(np.abs(values).max(initial=0.0)) <= MAX_MAGNITUDE


def _shape_text(shape: Shape) -> str:
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def as_array(name: str, value: object, shape: Shape, *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a float array of the given ``shape``.

    Parameters
    ----------
    name : str
        Parameter name used in error messages.
    value : array_like
        The value to convert.
    shape : sequence of int or None
        Expected shape; ``None`` entries match any length.
    finite : bool, optional
        Reject NaN and infinite entries (default ``True``).

    Returns
    -------
    numpy.ndarray
        A float64 copy-free view when possible.

    Raises
    ------
    DimensionError
        If the shape differs from ``shape``.
    ParameterError
        If ``finite`` and the array has non-finite entries or entries beyond :data:`MAX_MAGNITUDE`.
    """
    arr = numbers(name, value, _shape_text(shape))
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise DimensionError(f"{name} must have shape {_shape_text(shape)}, got shape {arr.shape}")
    if finite and not in_range(arr):
        if not np.all(np.isfinite(arr)):
            where = np.argwhere(~np.isfinite(arr))[:3].tolist()
            raise ParameterError(f"{name} must be finite, got non-finite entries at {where}")
        where = np.argwhere(np.abs(arr) > MAX_MAGNITUDE)[:3].tolist()
        raise ParameterError(f"{name} must be at most {MAX_MAGNITUDE:g} in magnitude (beyond it a square "
                             f"overflows), got entries beyond it at {where}")  # fmt: skip
    return arr


def numbers(name: str, value: object, shape: str) -> np.ndarray:
    """``value`` as a float array: numbers (bool, integers, floats) only, never text or complex numbers.

    Raises :class:`ParameterTypeError` for what is not numbers, :class:`DimensionError` for a ragged
    nesting and :class:`ParameterError` for an integer too large for a float.
    """
    if type(value) is np.ndarray and value.dtype.kind in "biuf":  # the hot path: already numbers
        return value.astype(float, copy=False)

    def wrong() -> str:  # the message, built only when it is raised (repr of a large array is slow)
        return f"{name} must be a numeric array of shape {shape}, got {_short(value)}"

    if isinstance(value, (str, bytes, dict, set)) or value is None:
        raise ParameterTypeError(wrong())
    try:
        arr = np.asarray(value)
    except ValueError as exc:  # a ragged nesting
        raise DimensionError(f"{name} must be a numeric array of shape {shape}, got a ragged nesting "
                             f"{_short(value)}") from exc  # fmt: skip
    except (TypeError, OverflowError) as exc:
        raise ParameterTypeError(wrong()) from exc
    if arr.dtype.kind in "biuf":
        return arr.astype(float, copy=False)
    if arr.dtype.kind != "O":  # text, bytes, complex numbers, dates
        raise ParameterTypeError(wrong())
    try:
        return arr.astype(float)
    except OverflowError as exc:
        raise ParameterError(f"{name} must hold float64 numbers, got {_short(value)} (too large)") from exc
    except (TypeError, ValueError) as exc:
        raise ParameterTypeError(wrong()) from exc


def choice(name: str, value: object, options: Sequence[str], *, pair: bool = False) -> str:
    """Validate a string option: one of ``options`` (a :class:`ParameterTypeError` for a value that is not a str).

    The message says ``one of ('a', 'b', 'c')``, or ``'a' or 'b'`` for two options with ``pair``.
    """
    wanted = f"{options[0]!r} or {options[1]!r}" if pair and len(options) == 2 else f"one of {tuple(options)}"
    if not isinstance(value, str):
        raise ParameterTypeError(f"{name} must be {wanted}, got {_short(value)}")
    if value not in options:
        raise ParameterError(f"{name} must be {wanted}, got {value!r}")
    return value


def flag(name: str, value: object) -> bool:
    """Validate a boolean option (``True``/``False``, numpy booleans included)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterTypeError(f"{name} must be True or False, got {_short(value)}")
    return bool(value)


def names(name: str, value: object, size: int) -> tuple[str, ...]:
    """Validate ``size`` names (or units): a sequence of str, not a str itself."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or \
            not all(isinstance(v, str) for v in value):  # fmt: skip
        raise ParameterTypeError(f"{name} must be a sequence of {size} str, got {_short(value)}")
    if len(value) != size:
        raise DimensionError(f"{name} must give {size} entries, got {len(value)}")
    return tuple(value)


def _short(value: object) -> str:
    """``repr(value)`` cut to 80 characters."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def as_vector_or_scalar(name: str, value: object, size: int) -> np.ndarray:
    """Broadcast a scalar or a length-``size`` vector to a vector of ``size``.

    Infinite entries are allowed (they mean "unbounded"); NaN is not.
    """
    arr = numbers(name, value, f"() or ({size},)")
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise DimensionError(f"{name} must be a scalar or have shape ({size},), got shape {arr.shape}")
    if np.any(np.isnan(arr)):
        raise ParameterError(f"{name} must not contain NaN")
    return arr


def as_bounds(name: str, value: object, size: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Validate a ``(lower, upper)`` box of dimension ``size``.

    Parameters
    ----------
    name : str
        Parameter name used in error messages.
    value : None or tuple
        ``None`` (no bounds) or ``(lower, upper)`` where each side is a scalar
        or a length-``size`` vector; ``-inf``/``inf`` entries mean unbounded.
    size : int
        Dimension of the bounded vector.

    Returns
    -------
    tuple of numpy.ndarray or None
        ``(lower, upper)`` as float vectors, or ``None``.

    Raises
    ------
    InfeasibleBoundsError
        If some ``lower[i] > upper[i]``.
    """
    if value is None:
        return None
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ParameterError(f"{name} must be None or a (lower, upper) pair, got {value!r}")
    lo = as_vector_or_scalar(f"{name}[0] (lower)", value[0], size)
    hi = as_vector_or_scalar(f"{name}[1] (upper)", value[1], size)
    for side, arr, value in (("lower", lo, np.inf), ("upper", hi, -np.inf)):
        hit = np.flatnonzero(arr == value)
        if hit.size:
            i = int(hit[0])
            raise InfeasibleBoundsError(f"{name} has {side}[{i}] = {value:g}: no value satisfies it (use "
                                        f"{-value:g} for an unbounded side, or None)")  # fmt: skip
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        i = int(bad[0])
        raise InfeasibleBoundsError(f"{name} is inverted: lower[{i}] = {lo[i]:g} > upper[{i}] = {hi[i]:g}")
    return lo, hi


def positive_int(name: str, value: object, *, minimum: int = 1, maximum: int | None = None) -> int:
    """Validate an integer in ``[minimum, maximum]``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ParameterTypeError(f"{name} must be an integer, got {_short(value)}")
    v = int(value)
    if v < minimum or (maximum is not None and v > maximum):
        rng = f"{minimum}..{maximum}" if maximum is not None else f">= {minimum}"
        raise ParameterError(f"{name} must be in {rng}, got {v}")
    return v


def positive_float(name: str, value: object, *, strict: bool = True) -> float:
    """Validate a finite positive (or non-negative when ``strict=False``) float."""
    if isinstance(value, (str, bytes, bool, np.bool_)) or value is None:
        raise ParameterTypeError(f"{name} must be a number, got {_short(value)}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError) as exc:
        raise ParameterTypeError(f"{name} must be a number, got {_short(value)}") from exc
    if not np.isfinite(v) or (v <= 0 if strict else v < 0):
        raise ParameterError(f"{name} must be {'> 0' if strict else '>= 0'} and finite, got {v:g}")
    return v
