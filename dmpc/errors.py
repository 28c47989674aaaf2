"""Exceptions and warnings raised by :mod:`dmpc`.

Every error raised for bad input derives from :class:`DMPCError` and from the
matching built-in (``ValueError`` or ``TypeError``) so that callers can catch
either.  Messages name the parameter, what was given and what was expected.
"""

from __future__ import annotations

from solvers.errors import SettingsError, SolverNotFound


class DMPCError(Exception):
    """Base class of every exception raised by :mod:`dmpc`."""


class DimensionError(DMPCError, ValueError):
    """An array has the wrong shape for the parameter it was passed as."""


class ParameterError(DMPCError, ValueError):
    """A parameter is out of its admissible range (sign, bounds, finiteness...)."""


class ParameterTypeError(ParameterError, TypeError):
    """A parameter has the wrong type (a string where a number is wanted, a path that is not a path).

    Both a :class:`ParameterError` (so a ``ValueError``) and a ``TypeError``.
    """


class UnknownSolverError(ParameterError, SolverNotFound):
    """A solver backend that is unknown or not installed was asked for (also a :class:`solvers.SolverNotFound`)."""


class SolverSettingsError(ParameterError, SettingsError):
    """A solver setting is unknown or out of range (also a :class:`solvers.errors.SettingsError`)."""


class GraphError(DMPCError, ValueError):
    """An adjacency matrix or topology violates its structural requirements."""


class InfeasibleBoundsError(ParameterError):
    """Lower bounds exceed upper bounds, so no point can satisfy them."""


class SolverFailure(DMPCError, RuntimeError):
    """A solver did not return a usable solution.

    Carries the problem and the raw solver result so the failure can be
    reproduced outside the run.
    """

    def __init__(self, message: str, *, problem: object = None, result: object = None):
        super().__init__(message)
        self.problem = problem
        self.result = result


class ResultFileError(DMPCError, OSError):
    """A saved result is missing, incomplete, altered or inconsistent, or cannot be written (naming the file)."""


class SaveConflictError(ResultFileError, FileExistsError):
    """A save was refused because its target is taken.

    Another save into the same directory is in progress, or the directory already holds a result (or other
    files) and ``overwrite`` was not given.
    """


class DMPCWarning(UserWarning):
    """Base class of every warning issued by :mod:`dmpc`."""


class NoSpanningTreeWarning(DMPCWarning):
    """An active communication graph has no directed spanning tree."""


class GainConditionWarning(DMPCWarning):
    """A controller or observer gain condition of the thesis does not hold."""


class NonFiniteError(DMPCError, ArithmeticError):
    """A run met a NaN or infinite value (a state, a leader sample, a disturbance) and was stopped.

    Attributes
    ----------
    agent : int or None
        The agent whose value was not finite (``None`` for the leader).
    step : int
        The step at which it happened.
    """

    def __init__(self, message: str, *, agent: int | None = None, step: int = -1):
        super().__init__(message)
        self.agent = agent
        self.step = step


class BudgetExceeded(DMPCError, TimeoutError):
    """A simulation engine exceeded its step or wall-clock budget (a stall turned into an error)."""


class FallbackWarning(DMPCWarning):
    """A run applied the fallback plan on a large share of its steps (its numbers mostly reflect the fallback)."""
