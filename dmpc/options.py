"""The options of a team run, in one object: :class:`TeamOptions` (SPEC section 4).

Every option a team follows (its solver, its leader and pinning, its exchange, its NaN policy, ...) is
spelled, defaulted, documented and checked once, here: one field of a frozen dataclass, with its check.
:func:`dmpc.simulate`, :func:`dmpc.scheduler.build_team`, the array engine's seam
(:func:`dmpc.engine.run_arrays`), :func:`dmpc.runtime.run_fleet` and the fleet file's schema
(:data:`dmpc.runtime.fleetfile.SCHEMA`) all take the options from it.  The process runtime's own options
(timing, ports, credentials) are :class:`dmpc.runtime.options.FleetOptions`, built the same way.

>>> import dmpc
>>> opts = dmpc.TeamOptions(solver="daqp", on_nonfinite="exclude")
>>> opts.replace(solver="osqp").solver
'osqp'

A misspelled option is refused with the closest name (:class:`~dmpc.errors.ParameterTypeError`, also a
``TypeError``): ``TeamOptions(solvr="daqp")`` says ``did you mean 'solver'?``.  What a field's check
cannot know without the team (shapes that depend on ``N``, the pinning against the topology) is
checked by :func:`~dmpc.scheduler.build_team` when the team is built.

Deprecated spelling: the options were keywords of :func:`dmpc.simulate`, :func:`~dmpc.scheduler.build_team`
and :func:`~dmpc.runtime.run_fleet` up to dmpc 0.1.  Those keywords keep working for one release:
``simulate(..., solver="daqp")`` issues a :class:`DeprecationWarning` naming the new spelling
(``options=dmpc.TeamOptions(solver=...)``) and runs exactly as ``options=`` would (:func:`merge_legacy`).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import warnings
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

import numpy as np

from .errors import ParameterError, ParameterTypeError
from .validation import choice, flag, positive_float, positive_int

__all__ = [
    "EXCHANGES",
    "NONFINITE",
    "TEAM_OPTIONS",
    "TeamOptions",
    "as_options",
    "check_of",
    "default_of",
    "merge_legacy",
    "one_of",
    "option",
    "options_class",
    "unknown_option",
]

#: What agents broadcast: their state, or also their plan.
EXCHANGES = ("state", "plan")
#: What a run does when a state or a disturbance is not finite.
NONFINITE = ("raise", "exclude")
#: Largest ``max_age`` (steps) and largest step count of one run.
MAX_STEPS = 10**9

#: A field's check: ``check(name, value) -> value`` (normalised), raising a ParameterError that names ``name``.
Check = Callable[[str, Any], Any]
O = TypeVar("O")


def option(default: Any, check: Check, doc: str) -> Any:
    """Return a dataclass field of an options class: its default, its check and its one-line documentation."""
    return dataclasses.field(default=default, metadata={"check": check, "doc": doc})


def check_of(cls: type, name: str) -> Check:
    """Return the check of option ``name`` of the options class ``cls`` (what the fleet file's schema uses)."""
    return {f.name: f.metadata["check"] for f in dataclasses.fields(cls)}[name]


def default_of(cls: type, name: str) -> Any:
    """Return the default of option ``name`` of the options class ``cls``."""
    return {f.name: f.default for f in dataclasses.fields(cls)}[name]


def unknown_option(owner: str, name: str, known: Iterable[str]) -> ParameterTypeError:
    """Return the error for an option ``owner`` does not know, with the closest known name."""
    known = list(known)
    close = difflib.get_close_matches(str(name), known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ParameterTypeError(f"{owner} has no option {name!r}{hint}; its options: {', '.join(known)}")


def options_class(cls: type[O]) -> type[O]:
    """Make ``cls`` (a frozen keyword-only dataclass of :func:`option` fields) an options class.

    Its constructor refuses an unknown keyword with a did-you-mean :class:`~dmpc.errors.ParameterTypeError`,
    ``__post_init__`` runs every field's check (once, when the object is made: an options object is always
    valid), and ``replace(**changes)`` returns a checked copy.
    """
    init = cls.__init__
    known = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        if args:
            raise ParameterTypeError(f"{cls.__name__} takes its options by name, e.g. {cls.__name__}({known[0]}=...)")
        for name in kwargs:
            if name not in known:
                raise unknown_option(cls.__name__, name, known)
        init(self, **kwargs)
        __post_init__(self)

    def __post_init__(self: Any) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not f.default:
                object.__setattr__(self, f.name, f.metadata["check"](f.name, value))

    def replace(self: Any, **changes: Any) -> Any:
        """Return a copy with ``changes`` (checked as the constructor checks them)."""
        return cls(**{**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)}, **changes})

    def changed(self: Any) -> dict[str, Any]:
        """Return the options that differ from their defaults, by name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not f.default}  # fmt: skip

    def __eq__(self: Any, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    cls.__init__ = __init__  # type: ignore[method-assign]
    cls.__eq__ = __eq__  # type: ignore[method-assign,assignment]
    cls.__hash__ = None  # type: ignore[assignment]  # options hold arrays and mappings
    cls.__post_init__ = __post_init__  # type: ignore[attr-defined]
    cls.replace = replace  # type: ignore[attr-defined]
    cls.changed = changed  # type: ignore[attr-defined]
    return cls


def one_of(*values: str) -> Check:
    """Return a check: one of ``values`` (a misspelled value is refused with the closest one)."""

    def check(name: str, value: Any) -> str:
        try:
            return choice(name, value, values)
        except ParameterTypeError:
            raise
        except ParameterError as exc:
            close = difflib.get_close_matches(str(value), values, n=1)
            if not close:
                raise
            raise ParameterError(f"{exc} (did you mean {close[0]!r}?)") from None

    return check


def _same(a: Any, b: Any) -> bool:
    """Whether two option values are equal (arrays elementwise, NaN equal to NaN)."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        try:
            return bool(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True))
        except TypeError:
            return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # sequences of arrays
        return False


# ---------------------------------------------------------------------- checks of the team options
def _anything(name: str, value: Any) -> Any:
    """No check here: the value is checked against the team by :func:`~dmpc.scheduler.build_team`."""
    return value


def _solver(name: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ParameterTypeError(f"{name} must be a backend name (str) or None, got {value!r}")
    return value


def _settings(name: str, value: Any) -> dict[str, Any]:
    if not (isinstance(value, Mapping) and all(isinstance(k, str) for k in value)):
        raise ParameterTypeError(f"{name} must be a mapping of setting names to values, got {value!r}")
    return dict(value)


def _collision(name: str, value: Any) -> Any:
    if isinstance(value, str) and value not in ("all", "communication"):
        raise ParameterError(f"{name} must be 'all', 'communication' or an (N, N) array, got {value!r}")
    return value


def _callable(what: str) -> Check:
    def check(name: str, value: Any) -> Any:
        if not callable(value):
            raise ParameterError(f"{name} must be a callable {what}, got {value!r}")
        return value

    return check


def _max_age(name: str, value: Any) -> int:
    return positive_int(name, value, minimum=0, maximum=MAX_STEPS)


def _plant(name: str, value: Any) -> Any:
    if not callable(getattr(value, "step", None)):
        raise ParameterError(f"{name} must have a step(t, dt, x, u) method, got {type(value).__name__}")
    return value


def _dropout(name: str, value: Any) -> Any:
    if not isinstance(value, Mapping):
        raise ParameterError(f"{name} must map agents to a step or a (leave, rejoin) pair, got {value!r}")
    return value


def _tol(name: str, value: Any) -> float:
    return positive_float(name, value)


def _share(name: str, value: Any) -> float:
    share = positive_float(name, value)
    if share > 1:
        raise ParameterError(f"{name} is a share in (0, 1], got {share:g}")
    return share


def _leader(name: str, value: Any) -> Any:
    if isinstance(value, (str, bytes, Mapping)):
        raise ParameterTypeError(f"{name} must be a value (array) or a function t -> value, got {value!r}")
    return value


@options_class
@dataclasses.dataclass(frozen=True, kw_only=True)
class TeamOptions:
    """The options of a team run: what every agent of the team follows, and how the run is judged.

    Every field is checked when the object is made (a misspelled name gets a did-you-mean error); the
    checks that need the team (shapes with ``N``, pinning against the topology) run in
    :func:`~dmpc.scheduler.build_team`.  Frozen: vary a field with :meth:`replace`.

    Attributes
    ----------
    u0 : array_like, shape (N, m), or sequence of N vectors, optional
        Inputs before the first step (``u(-1)``); zero by default.
    solver : str, optional
        The QP backend of every agent's workspace (``solvers.available()``; the controller's default
        when ``None``).  On the array engine ``None`` solves with the compiled kernel
        (:class:`solvers.BatchedQP`), another name with that backend per agent.  How the decisions of
        a step are computed is ``strategy=`` of :func:`dmpc.simulate` (``"batched"``: many agents in one
        call); ``solver="batched"`` is the deprecated spelling of ``strategy="batched"`` there (a
        :class:`DeprecationWarning` names it).
    solver_settings : mapping, optional
        Settings of the backend (checked by it: an unknown setting gets a did-you-mean error); with
        ``strategy="batched"`` and no ``solver``, those of :class:`solvers.BatchedQP`.
    leader : array_like or callable, optional
        The leader's value (constant) or a function ``t -> value``, in the shared output space (p,) or,
        for a team of one state size, a state (n,).  Pinned agents receive its value and, with
        ``leader_preview``, its next ``Hp`` values.
    pinning : array_like, shape (N,), optional
        ``b_i >= 0``, required with ``leader``.
    leader_preview : bool
        Send pinned agents the leader's next ``Hp`` values (default); ``False`` sends only its current
        value (what the thesis's fixed-time observers get).
    weighted : bool
        Use ``a_ij`` as reference weights (otherwise the thesis's (3.14): every in-neighbour counts once).
    offsets : array_like, shape (N, p), optional
        Formation offsets ``delta_i`` on the shared output: agents agree on ``y_i - delta_i`` (and track
        ``y_0 + delta_i`` with a leader).
    exchange : {"state", "plan"}, optional
        ``"state"``: agents broadcast ``x(k)`` and the reference is the thesis's one-step average (3.14),
        held over the horizon; ``"plan"``: they also broadcast their predictions and the reference is
        averaged per prediction step.  Each controller's default when ``None`` (linear MPC: state;
        NMPC: plan).
    collision_graph : {"all", "communication"} or (N, N) array, optional
        Whom each agent avoids, for controllers with collision avoidance (default ``"all"``); refused for
        teams without any.
    disturbance : callable, optional
        ``disturbance(t, x) -> (N, m)``: unknown matched input disturbance, sampled at ``t = kT`` from the
        states ``x`` (N, n) and held over the step; the agents do not know it (in-process runs only).
    estimate_disturbance : bool
        Each agent estimates a matched disturbance from its last transition and holds it over its
        prediction (offset-free; linear MPC).
    max_age : int, optional
        Messages older than this many steps are not used.
    plant : Plant, optional
        How the agents' states advance (default: each controller's own plant; in-process runs only).
    on_nonfinite : {"raise", "exclude"}
        A state or disturbance that is not finite stops the run with a :class:`~dmpc.errors.NonFiniteError`
        naming the agent and the step (default), or takes that agent out of the team (``"exclude"``).
    dropout : mapping, optional
        ``{agent: step}`` (the agent leaves at ``step``) or ``{agent: (leave, rejoin)}``.
    tol : float, optional
        Settling tolerance recorded in the metadata (used by ``summary``).
    fallback_warning : float
        Share of fallback decisions (``0 < share <= 1``) above which the run issues a
        :class:`~dmpc.errors.FallbackWarning` and its summary says so (default 10%).
    """

    u0: Any = option(None, _anything, "inputs before the first step, (N, m); zero by default")
    solver: str | None = option(None, _solver, "QP backend of every agent's workspace")
    solver_settings: Mapping[str, Any] | None = option(None, _settings, "settings of the backend")
    leader: Any = option(None, _leader, "the leader's value, or a function t -> value")
    pinning: Any = option(None, _anything, "b_i >= 0, (N,), required with a leader")
    leader_preview: bool = option(True, flag, "send pinned agents the leader's next Hp values")
    weighted: bool = option(False, flag, "use a_ij as reference weights")
    offsets: Any = option(None, _anything, "formation offsets on the shared output, (N, p)")
    exchange: str | None = option(None, one_of(*EXCHANGES), "'state' or 'plan': what agents broadcast")
    collision_graph: Any = option(None, _collision, "'all', 'communication' or an (N, N) array: whom agents avoid")
    disturbance: Callable[..., Any] | None = option(None, _callable("(t, x) -> (N, m)"),
                                                    "unknown matched input disturbance (t, x) -> (N, m)")  # fmt: skip
    estimate_disturbance: bool = option(False, flag, "each agent estimates a matched disturbance")
    max_age: int | None = option(None, _max_age, "messages older than this many steps are not used")
    plant: Any = option(None, _plant, "how the agents' states advance")
    on_nonfinite: str = option("raise", one_of(*NONFINITE), "'raise' or 'exclude': what a non-finite state does")
    dropout: Mapping[int, Any] | None = option(None, _dropout, "{agent: step} or {agent: (leave, rejoin)}")
    tol: float | None = option(None, _tol, "settling tolerance recorded in the metadata")
    fallback_warning: float = option(0.1, _share, "share of fallbacks above which the run warns")

    def replace(self, **changes: Any) -> TeamOptions:  # type: ignore[empty-body]  # set by options_class
        """Return a copy with ``changes`` (checked as the constructor checks them)."""

    def changed(self) -> dict[str, Any]:  # type: ignore[empty-body]  # set by options_class
        """Return the options that differ from their defaults, by name."""


#: The field names of :class:`TeamOptions`, in order.
TEAM_OPTIONS = tuple(f.name for f in dataclasses.fields(TeamOptions))
#: Options :func:`~dmpc.scheduler.build_team` uses (the rest judge the run: ``tol``, ``fallback_warning``).
BUILD_OPTIONS = TEAM_OPTIONS[: TEAM_OPTIONS.index("dropout") + 1]


def as_options(cls: type[O], value: object, owner: str) -> O:
    """Return ``value`` as an options object: ``None`` (the defaults), an instance, or a mapping of names."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls(**{str(k): v for k, v in value.items()})
    raise ParameterTypeError(f"{owner}: options must be a {cls.__name__}, a mapping of option names or None, got "
                             f"{type(value).__name__}")  # fmt: skip


def merge_legacy(owner: str, cls: type[O], given: object, legacy: Mapping[str, Any], *, accepted: Iterable[str] = (),
                 argument: str = "options", stacklevel: int = 3) -> O:  # fmt: skip
    """Return the options of a call: ``given`` (``options=``) with the deprecated keywords ``legacy`` applied.

    Parameters
    ----------
    owner : str
        The function, for the messages (``"simulate"``).
    cls : type
        The options class (:class:`TeamOptions`, :class:`~dmpc.runtime.options.FleetOptions`).
    given : TeamOptions, mapping or None
        What the call passed as ``argument``.
    legacy : mapping
        The deprecated keywords of the call that are fields of ``cls``.
    accepted : iterable of str
        The other names the call takes (for the did-you-mean of a misspelled keyword).
    argument : str
        The name of the call's options parameter.

    Returns
    -------
    options object
        ``given`` with ``legacy`` applied; a :class:`DeprecationWarning` names the new spelling when
        ``legacy`` is not empty.

    Raises
    ------
    ParameterTypeError
        A keyword that is neither a parameter nor an option (with the closest name), or an option given
        both ways.
    """
    opts = as_options(cls, given, owner)
    if not legacy:
        return opts
    fields = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    for name in legacy:
        if name not in fields:
            raise unknown_option(f"{owner}()", name, [*accepted, *fields])
    twice = sorted(set(legacy) & set(opts.changed()))  # type: ignore[attr-defined]
    if twice:
        raise ParameterTypeError(f"{owner}() got {twice} both as keywords and in {argument}=: give them in {argument}=")
    spelled = ", ".join(f"{k}=..." for k in legacy)
    public = getattr(cls, "public_name", f"dmpc.{cls.__name__}")
    warnings.warn(f"{owner}({spelled}) is deprecated: pass {argument}={public}({spelled}) (the keywords keep working "
                  "until dmpc 0.3)", DeprecationWarning, stacklevel=stacklevel)  # fmt: skip
    return opts.replace(**legacy)  # type: ignore[attr-defined,no-any-return]
