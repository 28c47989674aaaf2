"""Long studies (sweeps, Monte Carlo, fault matrices) on worker processes or on a Dask cluster.

One function, :func:`run`, maps a task function over a list of task specs and
returns the results in task order, streaming them back under a tqdm progress
bar:

- ``workers=1``: in this process;
- ``workers=N`` (default: the CPU count): a pool of ``N`` worker processes;
  when a worker dies mid-sweep (killed, out of memory) the pool is rebuilt and
  the unfinished tasks are resubmitted, up to ``retries`` times;
- ``dask="local"``: a :class:`distributed.LocalCluster` of ``workers``
  single-threaded worker processes, started for the run and closed after it;
- ``dask="tcp://HOST:PORT"`` (or a :class:`distributed.Client`): an existing
  cluster.  A task whose worker dies is rescheduled by the Dask scheduler
  (``distributed.scheduler.allowed-failures``, set to ``retries`` on a local
  cluster) and resubmitted by this runner if it still fails with
  :class:`distributed.KilledWorker`; a task that raises is retried
  ``retries`` times (Dask's ``retries=``).

Tasks are specs, not objects with state: each task is a small picklable value
(a frozen dataclass of parameters) and the task function builds its
controllers and solvers inside the worker.  The task function must be a
module-level function; one defined in a script or in a module that is not an
installed package is shipped to Dask workers by value (cloudpickle).

Adopting the runner in a script takes three lines::

    from dmpc import studies

    studies.add_arguments(parser)                       # --workers N, --dask local|tcp://HOST:PORT, --retries
    rows = studies.run(run_one, tasks, desc="my study", **studies.options(args))

Many runs of one team (a Monte Carlo over initial states, loss seeds or leader signals) need no workers:
:func:`simulate_batch` steps them together as one batch on the array engine (:mod:`dmpc.engine.batch`),
with the results of separate :func:`dmpc.simulate` calls.

Dask needs the ``dask`` extra (``pip install 'dmpc[dask]'``).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any, TypeVar

from tqdm.auto import tqdm

from .engine.batch import simulate_batch
from .errors import DMPCError, DMPCWarning, ParameterError, ParameterTypeError
from .validation import flag, positive_int

__all__ = [
    "StudyError",
    "StudyWarning",
    "add_arguments",
    "default_workers",
    "options",
    "ran_on",
    "run",
    "simulate_batch",
]

T = TypeVar("T")
R = TypeVar("R")


class StudyError(DMPCError, RuntimeError):
    """A study could not finish: tasks whose workers kept dying, a cluster that did not start or answer.

    Attributes
    ----------
    results : dict of int to object
        The results of the tasks that did finish, by task index (what a re-run need not compute again).
    lost : list of int
        The indices of the tasks without a result.
    """

    def __init__(self, message: str, *, results: dict[int, Any] | None = None, lost: Sequence[int] = ()):
        super().__init__(message)
        self.results = dict(results or {})
        self.lost = list(lost)


class StudyWarning(DMPCWarning):
    """A study recovered from a fault (a cluster started again after a worker died at its start)."""


def default_workers() -> int:
    """Return the number of CPUs this process may use (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def _run_chunk(fn: Callable[[T], R], chunk: Sequence[T]) -> list[R]:
    """Run ``fn`` over one chunk of tasks (in a worker)."""
    return [fn(task) for task in chunk]


def _annotate(exc: BaseException, fn: Callable[..., Any], chunk: Sequence[Any]) -> None:
    if hasattr(exc, "add_note"):
        exc.add_note(f"dmpc.studies.run: raised by {getattr(fn, '__name__', fn)!s} on one of the tasks {list(chunk)!r}")


def run(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    workers: int | None = None,
    dask: Any = None,
    retries: int = 2,
    chunksize: int = 1,
    progress: bool | None = None,
    desc: str = "study",
    report: dict[str, Any] | None = None,
) -> list[R]:
    """Run ``fn(task)`` for every task and return the results in task order.

    Parameters
    ----------
    fn : callable
        ``fn(task) -> result``, a module-level function; it builds whatever
        controllers and solvers it needs from the task's parameters.
    tasks : sequence
        Picklable task specs.
    workers : int, optional
        Worker processes (>= 1; ``1`` runs in this process without a pool),
        or the number of workers of a ``dask="local"`` cluster.  Default: the
        CPU count (:func:`default_workers`), capped at the number of chunks.
        Ignored with a remote cluster.
    dask : {"local"}, str or distributed.Client, optional
        Run on Dask: ``"local"`` starts a :class:`distributed.LocalCluster`
        for this run; ``"tcp://HOST:PORT"`` (any ``scheme://`` address)
        connects to a running scheduler; a ``Client`` is used as it is.
    retries : int
        How many times (>= 0) a task whose worker died is run again (process
        pool: rebuilds of the pool; Dask: the scheduler's allowed failures and
        resubmissions after :class:`distributed.KilledWorker`, plus Dask's
        ``retries=`` for a task that raises).
    chunksize : int
        Tasks per submission (>= 1): larger chunks cut the overhead of many
        short tasks.
    progress : bool, optional
        Show the progress bar (default: only on a terminal).
    desc : str
        Label of the progress bar.
    report : dict, optional
        Filled with how the study ran: ``backend`` (``"serial"``,
        ``"processes"``, ``"dask"``), ``workers``, ``address``, ``resubmitted``
        (tasks run again after a worker died), ``wall_s``.

    Returns
    -------
    list
        ``[fn(task) for task in tasks]``, whatever the order they finished in.

    Raises
    ------
    ParameterError
        Invalid ``workers``, ``retries``, ``chunksize`` or ``dask``.
    StudyError
        Tasks whose workers died more than ``retries`` times.
    ImportError
        ``dask=`` without the ``dask`` extra.
    """
    if not callable(fn):
        raise ParameterTypeError(f"fn must be a callable fn(task) -> result, got {fn!r}")
    try:
        if isinstance(tasks, (str, bytes)) or not isinstance(tasks, Iterable):
            raise TypeError
        tasks = list(tasks)
    except TypeError:
        raise ParameterTypeError(f"tasks must be a sequence of task specs, got {type(tasks).__name__}") from None
    if progress is not None:
        progress = flag("progress", progress)
    if not isinstance(desc, str):
        raise ParameterTypeError(f"desc must be a str, got {desc!r}")
    if report is not None and not isinstance(report, dict):
        raise ParameterTypeError(f"report must be a dict to fill (or None), got {type(report).__name__}")
    retries = positive_int("retries", retries, minimum=0)
    chunksize = positive_int("chunksize", chunksize)
    if workers is not None:
        workers = positive_int("workers", workers)
    chunks = [tasks[i : i + chunksize] for i in range(0, len(tasks), chunksize)]
    info: dict[str, Any] = {"resubmitted": 0}
    start = time.perf_counter()
    disable = None if progress is None else not progress
    with tqdm(total=len(tasks), desc=desc, disable=disable) as bar:
        if dask is not None:
            done = _run_dask(fn, chunks, dask, workers, retries, bar, info)
        else:
            n = min(workers or default_workers(), max(len(chunks), 1))
            if n <= 1:
                info.update(backend="serial", workers=1)
                done = []
                for chunk in chunks:
                    done.append(_run_chunk(fn, chunk))
                    bar.update(len(chunk))
            else:
                info.update(backend="processes", workers=n)
                done = _run_pool(fn, chunks, n, retries, bar, info)
    info["wall_s"] = time.perf_counter() - start
    if report is not None:
        report.update(info)
    return [r for chunk in done for r in chunk]


# ----------------------------------------------------------------------------- processes
def _run_pool(fn: Callable[[T], R], chunks: list[list[T]], workers: int, retries: int, bar: Any,
              info: dict[str, Any]) -> list[list[R]]:  # fmt: skip
    """Run the chunks on a process pool; rebuild it and resubmit what was lost when a worker dies."""
    results: dict[int, list[R]] = {}
    pending = list(range(len(chunks)))
    rebuilds = 0
    while pending:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(pending)))
        try:
            futures = {pool.submit(_run_chunk, fn, chunks[c]): c for c in pending}
            waiting = set(futures)
            while waiting:
                finished, waiting = wait(waiting, return_when=FIRST_COMPLETED)
                for fut in finished:
                    c = futures[fut]
                    try:
                        out = fut.result()
                    except BrokenProcessPool:
                        continue  # its worker died (or the pool broke under it): resubmitted below
                    except BaseException as exc:
                        _annotate(exc, fn, chunks[c])
                        raise
                    results[c] = out
                    bar.update(len(out))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        pending = [c for c in pending if c not in results]
        if pending:
            rebuilds += 1
            lost = sum(len(chunks[c]) for c in pending)
            if rebuilds > retries:
                raise StudyError(f"{lost} task(s) lost: a worker process died {rebuilds} times (retries={retries}); "
                                 "first lost tasks: " + repr(chunks[pending[0]][:3]) + "; the finished tasks' "
                                 "results are in the error's .results", **_partial(chunks, results))  # fmt: skip
            info["resubmitted"] += lost
            bar.write(f"a worker process died: resubmitting {lost} task(s) (retry {rebuilds} of {retries})")
    return [results[c] for c in range(len(chunks))]


# ----------------------------------------------------------------------------- Dask
def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - the extra is part of [all]
        raise ImportError("dask= needs Dask: pip install 'dmpc[dask]' (dask and distributed)") from exc
    return distributed


@contextmanager
def _client(dask: Any, workers: int | None, retries: int, info: dict[str, Any]) -> Iterator[Any]:
    """Yield a Dask client for ``dask`` (a LocalCluster started and closed here for ``"local"``)."""
    distributed = _import_distributed()
    import dask as dask_core

    if isinstance(dask, distributed.Client):
        info.update(backend="dask", address=str(dask.scheduler.address), workers=len(dask.scheduler_info()["workers"]))
        yield dask
        return
    if not isinstance(dask, str) or not (dask == "local" or "://" in dask):
        raise ParameterError(f"dask must be 'local', a scheduler address 'tcp://HOST:PORT' or a Client, got {dask!r}")
    if dask == "local":
        n = workers or default_workers()
        with dask_core.config.set({"distributed.scheduler.allowed-failures": retries}), warnings.catch_warnings():
            # No dashboard; the scheduler's small HTTP server (health checks) moves to a free port, say nothing.
            warnings.filterwarnings("ignore", message="Port .* is already in use")
            cluster = _local_cluster(distributed, n, retries)
            try:
                with distributed.Client(cluster) as client:
                    info.update(backend="dask", address="local", workers=n)
                    yield client
            finally:
                cluster.close()
        return
    client = _connect(distributed, dask)
    with client:
        info.update(backend="dask", address=dask, workers=len(client.scheduler_info()["workers"]))
        yield client


def _local_cluster(distributed: Any, n: int, retries: int) -> Any:
    """Start a LocalCluster of ``n`` workers, starting again (up to ``retries`` times) when a worker dies meanwhile.

    A worker process that dies while the cluster starts makes :class:`distributed.LocalCluster` raise
    (``Nanny failed to start``); the cluster it was part of is closed by Dask, and a new one is started.
    """
    for attempt in range(retries + 1):
        try:
            return distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                            silence_logs=40)  # fmt: skip
        except Exception as exc:  # a worker died at start (RuntimeError), a timeout, a port taken...
            if attempt == retries:
                raise StudyError(f"the local Dask cluster of {n} worker(s) did not start in {retries + 1} "
                                 f"attempt(s) (retries={retries}): {type(exc).__name__}: {exc}") from exc  # fmt: skip
            warnings.warn(f"the local Dask cluster did not start ({type(exc).__name__}: {exc}); starting it again "
                          f"(attempt {attempt + 2} of {retries + 1})", StudyWarning, 2)  # fmt: skip
    raise AssertionError("unreachable")  # pragma: no cover


def _connect(distributed: Any, address: str) -> Any:
    """Connect to the scheduler at ``address`` within Dask's connect timeout (``distributed.comm.timeouts.connect``)."""
    try:
        return distributed.Client(address)
    except (ValueError, TypeError) as exc:  # an address Dask cannot parse
        raise ParameterError(f"dask={address!r} is not a scheduler address Dask can use ({exc})") from exc
    except (OSError, TimeoutError) as exc:
        import dask as dask_core

        timeout = dask_core.config.get("distributed.comm.timeouts.connect")
        raise StudyError(f"no Dask scheduler answered at {address} within {timeout} "
                         f"(distributed.comm.timeouts.connect): {exc}") from exc  # fmt: skip


def _installed(module_name: str) -> bool:
    """Whether ``module_name`` belongs to an installed distribution (so workers import it by name)."""
    top = module_name.split(".")[0]
    return top in importlib.metadata.packages_distributions() or top in sys.builtin_module_names


@contextmanager
def _shipped_by_value(fn: Callable[..., Any]) -> Iterator[None]:
    """Pickle ``fn``'s module by value when workers could not import it (a script, a file loaded by path)."""
    module = sys.modules.get(getattr(fn, "__module__", "") or "")
    if module is None or module.__name__ == "__main__" or _installed(module.__name__):
        yield  # cloudpickle ships __main__ by value already; installed packages go by reference
        return
    import cloudpickle

    cloudpickle.register_pickle_by_value(module)
    try:
        yield
    finally:
        cloudpickle.unregister_pickle_by_value(module)


def _run_payload(payload: bytes) -> list[Any]:
    """Run one chunk shipped as ``cloudpickle.dumps((fn, chunk))`` (in a Dask worker)."""
    import cloudpickle

    fn, chunk = cloudpickle.loads(payload)
    return _run_chunk(fn, chunk)


def _run_dask(fn: Callable[[T], R], chunks: list[list[T]], dask: Any, workers: int | None, retries: int, bar: Any,
              info: dict[str, Any]) -> list[list[R]]:  # fmt: skip
    import cloudpickle

    distributed = _import_distributed()
    results: dict[int, list[R]] = {}
    with _client(dask, workers, retries, info) as client, _shipped_by_value(fn):
        run_id = uuid.uuid4().hex[:8]
        attempts = dict.fromkeys(range(len(chunks)), 0)
        # Each chunk goes as one cloudpickle payload: Dask pickles a task's arguments with plain pickle when it
        # can, which would send the tasks (instances of a script's dataclass, say) by reference to a module the
        # workers cannot import.  In one payload, the function and its tasks both go by value when they must.
        payloads = [cloudpickle.dumps((fn, chunk)) for chunk in chunks]

        def submit(c: int) -> Any:
            key = f"dmpc-study-{run_id}-{c}-{attempts[c]}"
            return client.submit(_run_payload, payloads[c], key=key, retries=retries, pure=False)

        index: dict[Any, int] = {}
        futures = []
        for c in range(len(chunks)):
            futures.append(submit(c))
            index[futures[-1].key] = c
        queue = distributed.as_completed(futures)
        for fut in queue:
            c = index[fut.key]
            try:
                out = fut.result()
            except distributed.KilledWorker:
                attempts[c] += 1
                if attempts[c] > retries:
                    raise StudyError(f"{len(chunks[c])} task(s) lost: their Dask workers died more than {retries} "
                                     f"times in a row; tasks {chunks[c][:3]!r}; the finished tasks' results are "
                                     "in the error's .results", **_partial(chunks, results)) from None  # fmt: skip
                info["resubmitted"] += len(chunks[c])
                bar.write(f"a Dask worker died under {len(chunks[c])} task(s): resubmitting them")
                again = submit(c)
                index[again.key] = c
                queue.add(again)
                continue
            except BaseException as exc:
                if fut.status != "error":  # not the task's own exception: the cluster lost it (a scheduler gone...)
                    raise StudyError(f"the Dask cluster lost {len(chunks[c])} task(s) ({type(exc).__name__}: {exc}); "
                                     "the finished tasks' results are in the error's .results",
                                     **_partial(chunks, results)) from exc  # fmt: skip
                _annotate(exc, fn, chunks[c])
                raise
            results[c] = out
            bar.update(len(out))
            fut.release()
    return [results[c] for c in range(len(chunks))]


def _partial(chunks: list[list[Any]], results: dict[int, list[Any]]) -> dict[str, Any]:
    """Return the ``results`` and ``lost`` of a :class:`StudyError`: per task index, from the finished chunks."""
    done: dict[int, Any] = {}
    lost: list[int] = []
    start = 0
    for c, chunk in enumerate(chunks):
        if c in results:
            done.update({start + j: r for j, r in enumerate(results[c])})
        else:
            lost.extend(range(start, start + len(chunk)))
        start += len(chunk)
    return {"results": done, "lost": lost}


# ----------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser, *, workers: int | None = None) -> argparse.ArgumentParser:
    """Add ``--workers N``, ``--dask local|tcp://HOST:PORT`` and ``--retries N`` to a script's parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    workers : int, optional
        Default of ``--workers`` (the CPU count when ``None``).

    Returns
    -------
    argparse.ArgumentParser
        ``parser``.
    """
    group = parser.add_argument_group("where the tasks run (dmpc.studies)")
    group.add_argument(
        "--workers",
        type=int,
        default=workers,
        help="worker processes, or workers of --dask local (default: the CPU count; 1: this process)",
    )
    group.add_argument(
        "--dask",
        metavar="local|tcp://HOST:PORT",
        default=None,
        help="run on Dask: a LocalCluster started for the run, or a running scheduler's address",
    )
    group.add_argument("--retries", type=int, default=2,
                       help="times a task whose worker died is run again (default 2)")  # fmt: skip
    return parser


def options(args: argparse.Namespace) -> dict[str, Any]:
    """Return the :func:`run` keywords of a namespace parsed with :func:`add_arguments`."""
    return {"workers": args.workers, "dask": args.dask, "retries": args.retries}


def ran_on(report: Mapping[str, Any]) -> str:
    """Say in words where a study ran, from the ``report`` that :func:`run` filled.

    ``"in this process"``, ``"on 2 worker processes"``, ``"on a local Dask cluster of 2 workers"`` or
    ``"on the Dask cluster at tcp://HOST:PORT (4 workers)"``, with ``", 1 task resubmitted"`` when
    tasks were run again after a worker died.
    """
    backend, workers = report.get("backend"), report.get("workers")
    plural = "" if workers == 1 else "s"
    if backend == "serial":
        where = "in this process"
    elif backend == "processes":
        where = f"on {workers} worker process{'' if workers == 1 else 'es'}"
    elif backend == "dask" and report.get("address") == "local":
        where = f"on a local Dask cluster of {workers} worker{plural}"
    elif backend == "dask":
        where = f"on the Dask cluster at {report.get('address')} ({workers} worker{plural})"
    else:
        where = f"on {backend!r} ({workers} worker{plural})"
    again = int(report.get("resubmitted") or 0)
    return where + (f", {again} task{'' if again == 1 else 's'} resubmitted" if again else "")
