"""Studies under faults: workers killed while a Dask cluster starts and during a study, a scheduler that does not
answer, bad options; every case ends in a correct retried result or a named error that keeps what finished."""

from __future__ import annotations

import os
import signal
import socket
import time

import pytest

from dmpc import studies
from dmpc.errors import DMPCError, ParameterError, ParameterTypeError

psutil = pytest.importorskip("psutil")
distributed = pytest.importorskip("distributed")
dask = pytest.importorskip("dask")

#: A worker preload that kills its process (SIGKILL) the first time any worker starts, as an unlucky user's
#: out-of-memory killer would, while the cluster is still starting.
KILL_AT_START = """
import os, signal, pathlib
marker = pathlib.Path(os.environ["DMPC_TEST_KILL_MARKER"])
if not marker.exists():
    marker.write_text(str(os.getpid()))
    os.kill(os.getpid(), signal.SIGKILL)
"""


def square(x: int) -> int:
    return x * x


def kill_on(task: tuple[int, int]) -> int:
    """Square ``x``, except that the task ``x == doomed`` kills its worker every time it runs."""
    x, doomed = task
    if x == doomed:
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


@pytest.fixture(autouse=True)
def no_processes_left_behind():
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    yield
    deadline = time.monotonic() + 30
    while True:
        left = [p for p in psutil.Process().children(recursive=True) if p.pid not in before and _ours(p)]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert not left, f"processes left behind: {[(p.pid, p.cmdline()) for p in left]}"


def _ours(proc) -> bool:
    try:
        return "resource_tracker" not in " ".join(proc.cmdline())
    except psutil.Error:
        return False


@pytest.fixture
def killer(tmp_path, monkeypatch):
    """Configure every Dask worker started in the test to run :data:`KILL_AT_START` first."""
    script = tmp_path / "kill_at_start.py"
    script.write_text(KILL_AT_START)
    marker = tmp_path / "killed"
    monkeypatch.setenv("DMPC_TEST_KILL_MARKER", str(marker))
    with dask.config.set({"distributed.worker.preload": [str(script)]}):
        yield marker


@pytest.mark.slow
def test_a_worker_killed_while_the_local_cluster_starts_is_survived(killer):
    report = {}
    with pytest.warns(studies.StudyWarning, match="did not start .*starting it again"):
        rows = studies.run(square, range(6), dask="local", workers=2, retries=1, progress=False, report=report)
    assert killer.exists()  # a worker really died at start
    assert rows == [x * x for x in range(6)] and report["backend"] == "dask"


@pytest.mark.slow
def test_a_cluster_that_never_starts_is_a_named_error_not_nanny_failed_to_start(killer):
    with pytest.raises(studies.StudyError, match=r"local Dask cluster of 2 worker\(s\) did not start in 1 attempt"):
        studies.run(square, range(4), dask="local", workers=2, retries=0, progress=False)
    assert killer.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_that_does_not_answer_is_a_named_error_within_the_connect_timeout():
    address = f"tcp://127.0.0.1:{_free_port()}"  # nobody listens there any more
    start = time.monotonic()
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        with pytest.raises(studies.StudyError, match=f"no Dask scheduler answered at {address} within 2s"):
            studies.run(square, range(3), dask=address, progress=False)
    assert time.monotonic() - start < 60  # the timeout, not a hang (bound for a loaded machine)


@pytest.mark.parametrize("address", ["tcp://", "tcp://127.0.0.1:notaport", "tcp://[::1"])
def test_an_address_dask_cannot_parse_is_a_parameter_error(address):
    with pytest.raises((ParameterError, studies.StudyError), match=r"dask=|no Dask scheduler"):
        with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
            studies.run(square, range(3), dask=address, progress=False)


def test_lost_tasks_on_processes_keep_the_finished_results():
    with pytest.raises(studies.StudyError, match=r"task\(s\) lost") as err:
        studies.run(kill_on, [(x, 2) for x in range(6)], workers=2, retries=1, progress=False)
    assert 2 in err.value.lost and 2 not in err.value.results
    assert err.value.results and all(r == i * i for i, r in err.value.results.items())
    assert sorted([*err.value.results, *err.value.lost]) == list(range(6))


@pytest.mark.slow
def test_lost_tasks_on_dask_keep_the_finished_results():
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None, silence_logs=50) as cl,
    ):
        with distributed.Client(cl) as client:
            ok = studies.run(square, range(4), dask=client, progress=False)  # the cluster works
            with pytest.raises(studies.StudyError, match=r"task\(s\) lost: their Dask workers died") as err:
                studies.run(kill_on, [(x, 3) for x in range(6)], dask=client, retries=0, progress=False)
    assert ok == [0, 1, 4, 9]
    assert 3 in err.value.lost and all(r == i * i for i, r in err.value.results.items())
    assert sorted([*err.value.results, *err.value.lost]) == list(range(6))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fn": 5}, "fn must be a callable"),
        ({"tasks": 5}, "tasks must be a sequence"),
        ({"tasks": "abc"}, "tasks must be a sequence"),
        ({"progress": "yes"}, "progress must be True or False"),
        ({"desc": 3}, "desc must be a str"),
        ({"report": []}, "report must be a dict"),
        ({"workers": 1.5}, "workers must be an integer"),
        ({"retries": None}, "retries must be an integer"),
        ({"chunksize": "2"}, "chunksize must be an integer"),
        ({"dask": 5}, "dask must be 'local'"),
    ],
)
def test_bad_options_are_named_errors(kwargs, match):
    args = {"fn": square, "tasks": [1, 2], "progress": False, **kwargs}
    with pytest.raises(DMPCError, match=match) as err:
        studies.run(args.pop("fn"), args.pop("tasks"), **args)
    assert isinstance(err.value, (ValueError, TypeError))
    if "must be a" in match and "'local'" not in match:
        assert isinstance(err.value, ParameterTypeError)
