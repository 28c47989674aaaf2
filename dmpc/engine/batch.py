"""Many runs of one team as one batch: :func:`simulate_batch` (also :func:`dmpc.studies.simulate_batch`).

A Monte Carlo study over initial states, loss seeds, leader signals or fault cells runs ``R`` teams that
share their controllers, topology and options.  Each run is validated and built exactly as
:func:`dmpc.simulate` would (:func:`dmpc.runs.prepare_run`); on the array engine the ``R`` teams are
then stepped together as ``R x N`` rows (one sparse product, one batched solve per step for all of them),
on the per-agent loop one after the other.  Either way the results are those of ``R`` separate
:func:`dmpc.simulate` calls with the same options, in order: no agent's decision depends on another
run's rows; only the rounding of a matrix product over ``R N`` rows may differ in the last bit from one
over ``N`` rows (BLAS blocks the rows differently), and statuses, fallbacks and the channel's draws and
statistics are exactly those of the separate calls.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError
from ..options import TEAM_OPTIONS, TeamOptions, merge_legacy

__all__ = ["PER_RUN", "simulate_batch"]

#: Options a run may set for itself (``runs=[{...}, ...]``); every other option is shared by the batch.
PER_RUN = ("seed", "label", "tol", "channel", "leader", "plant", "dropout", "disturbance", "u0")


def simulate_batch(
    controllers: Any,
    topology: object,
    x0s: object,
    steps: int,
    *,
    seeds: Sequence[int] | None = None,
    leaders: Sequence[Any] | None = None,
    runs: Sequence[Mapping[str, Any]] | None = None,
    **options: Any,
) -> list[Any]:
    """Run ``R`` runs of one team and return their results, as ``R`` calls of :func:`dmpc.simulate` would.

    Parameters
    ----------
    controllers : Controller or sequence of N Controllers
        Shared by every run (one controller, or the same per-agent list).
    topology : Topology or array_like
        Shared by every run.
    x0s : array_like, shape (R, N, n), or sequence of R initial states
        Each run's initial states.
    steps : int
        Steps of every run.
    seeds : sequence of R int, optional
        Each run's ``seed=``; with a shared ``channel=``, also that channel's seed for the run
        (``dataclasses.replace(channel, seed=seeds[r])``: seeded losses, bursts and noise per run).
    leaders : sequence of R leader values or functions, optional
        Each run's ``leader=`` (with a shared ``pinning=``).
    runs : sequence of R mappings, optional
        Further options of each run, among :data:`PER_RUN` (``channel``, ``dropout``, ``plant``, ``label``,
        ``tol``, ``disturbance``, ``u0``, ``seed``, ``leader``).
    **options
        Every other parameter of :func:`dmpc.simulate` (``options=TeamOptions(...)``, ``engine``, ``channel``,
        ``progress``, ...), shared by the runs.  ``max_wall_s`` bounds the whole batch.  The fields of
        :class:`~dmpc.options.TeamOptions` as keywords are deprecated (a :class:`DeprecationWarning`).

    Returns
    -------
    list of SimulationResult
        One per run, in order.  Their numbers are those of separate :func:`dmpc.simulate` calls (to
        rounding: the module docstring says why);
        ``meta["strategy"]["runs"]`` says how many runs the array engine stepped together.

    Raises
    ------
    ParameterError, DimensionError
        As :func:`dmpc.simulate` for any run (the message of a per-run error names the run), or when the
        per-run sequences do not have one entry per run.
    NonFiniteError
        ``on_nonfinite="raise"`` and a run met a non-finite state (the message names the run).
    """
    from ..runs import prepare_run, run_prepared, simulate

    x0_list = _runs_of_x0(x0s)
    R = len(x0_list)
    run_args = set(inspect.signature(simulate).parameters) - {"controllers", "topology", "x0", "steps", "options",
                                                                "legacy"}  # fmt: skip
    unknown = sorted(set(options) - run_args - {"options", *TEAM_OPTIONS})
    if unknown:
        close = difflib.get_close_matches(unknown[0], [*run_args, "options", *TEAM_OPTIONS], n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ParameterError(f"simulate_batch got unknown options {unknown}{hint}; it takes those of dmpc.simulate")
    legacy = {k: options.pop(k) for k in list(options) if k in TEAM_OPTIONS}
    shared = merge_legacy("simulate_batch", TeamOptions, options.pop("options", None), legacy,
                          accepted=sorted(run_args))  # fmt: skip
    per_run = [dict(r) for r in _per_run("runs", runs, R)] if runs is not None else [{} for _ in range(R)]
    for r, extra in enumerate(per_run):
        bad = sorted(set(extra) - set(PER_RUN))
        if bad:
            raise ParameterError(f"runs[{r}] sets {bad}; a run may set only {list(PER_RUN)} (the rest is shared)")
    if seeds is not None:
        for r, seed in enumerate(_per_run("seeds", seeds, R)):
            per_run[r].setdefault("seed", seed)
            if options.get("channel") is not None and "channel" not in per_run[r]:
                per_run[r]["channel"] = dataclasses.replace(options["channel"], seed=int(seed))
    if leaders is not None:
        for r, leader in enumerate(_per_run("leaders", leaders, R)):
            per_run[r].setdefault("leader", leader)
    engine = options.pop("engine", None)
    prepared = []
    for r, (x0, extra) in enumerate(zip(x0_list, per_run)):
        own = {k: v for k, v in extra.items() if k in TEAM_OPTIONS}
        rest = {**options, **{k: v for k, v in extra.items() if k not in TEAM_OPTIONS}}
        try:
            prepared.append(prepare_run(controllers, topology, x0, steps, shared.replace(**own) if own else shared,
                                        **rest))  # fmt: skip
        except (ParameterError, DimensionError) as exc:
            raise type(exc)(f"run {r}: {exc}") from exc
    return run_prepared(prepared, engine)


def _runs_of_x0(x0s: object) -> list[Any]:
    """Split ``x0s`` into one initial state per run (an (R, N, n) array or a sequence of R of them)."""
    if isinstance(x0s, np.ndarray):
        if x0s.ndim != 3:
            raise DimensionError(f"x0s must have shape (R, N, n) (one initial state per run), got shape {x0s.shape}")
        out = list(x0s)
    else:
        try:
            out = list(x0s)  # type: ignore[call-overload]
        except TypeError:
            raise DimensionError(f"x0s must be an (R, N, n) array or a sequence of R initial states, got {x0s!r}"
                                 ) from None  # fmt: skip
    if not out:
        raise ParameterError("x0s must hold at least one run's initial states")
    return out


def _per_run(name: str, values: Sequence[Any], R: int) -> list[Any]:
    out = list(values)
    if len(out) != R:
        raise DimensionError(f"{name} must have one entry per run ({R}), got {len(out)}")
    return out
