"""The launcher's side of a fleet on one machine: its child processes, their start, their stop.

:class:`Supervisor` starts each member as a child process in its own session
(a Ctrl-C on the terminal reaches the launcher only) with its own log, and
reaps them all.  Every child is told the launcher's process id
(:data:`PARENT_ENV`), so a member whose launcher dies (killed) stops as on
``SIGTERM`` instead of running on unsupervised.  :class:`StopRequest` turns
``SIGINT``/``SIGTERM`` into a flag the launcher's loop polls, so a signal never
lands in the middle of starting a child.  :meth:`Supervisor.stop` ends a fleet in
order, each phase bounded: the agents and the leader first (``SIGTERM``: they
stop between two steps and send their last record), then the recorder (it saves
what it has), ``SIGKILL`` for whoever outlives its grace.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from ..errors import DMPCError

__all__ = ["AGENT_GRACE", "PARENT_ENV", "RECORDER_GRACE", "FleetError", "StopRequest", "Supervisor", "last_error"]

#: Environment variable that tells a member its launcher's process id.
PARENT_ENV = "DMPC_PARENT_PID"
#: Seconds the agents and the leader have to stop after ``SIGTERM`` before ``SIGKILL``.
AGENT_GRACE = 6.0
#: Seconds the recorder has to save after ``SIGTERM`` before ``SIGKILL`` (the launcher then assembles the
#: result from its journal).
RECORDER_GRACE = 6.0


class FleetError(DMPCError, RuntimeError):
    """A fleet could not run: a member failed (the message names it and quotes its error)."""


class StopRequest:
    """``SIGINT`` and ``SIGTERM`` set a flag instead of raising, while the launcher runs (a context manager).

    Outside the main thread nothing is installed (``KeyboardInterrupt`` behaves as usual).

    Attributes
    ----------
    event : threading.Event
        Set by the first signal.
    count : int
        Signals received (a second one asks to stop at once).
    t_signal : float or None
        Wall time of the first.
    """

    def __init__(self) -> None:
        self.event = threading.Event()
        self.count = 0
        self.t_signal: float | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        if self.t_signal is None:
            self.t_signal = time.time()
        self.event.set()

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def __bool__(self) -> bool:
        return self.event.is_set()


def last_error(log: str) -> str:
    """Return the one line that says why a member failed: its ``dmpc: error:`` line, else its last line."""
    lines = [line.strip() for line in log.splitlines() if line.strip()]
    for line in reversed(lines):
        if line.startswith("dmpc: error:"):
            return line.removeprefix("dmpc: error:").strip()
    return lines[-1] if lines else "(no output)"


class Supervisor:
    """The child processes of one launch: each in its own session and log file, always reaped.

    Parameters
    ----------
    workdir : Path
        Where the logs go (``<name>.log``).
    """

    def __init__(self, workdir: Path):
        self.workdir = Path(workdir)
        self.procs: dict[str, subprocess.Popen] = {}
        #: Children that had to be killed (``SIGKILL``) because they outlived their grace.
        self.killed: list[str] = []
        #: Wall time each child was seen to have exited.
        self.exited_at: dict[str, float] = {}

    def spawn(self, name: str, argv: Sequence[str]) -> subprocess.Popen:
        """Start ``argv`` as child ``name`` (output to ``<workdir>/<name>.log``)."""
        log = open(self.workdir / f"{name}.log", "ab")
        # The members import this very package, installed or not.
        root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p),
               PARENT_ENV: str(os.getpid())}  # fmt: skip
        try:
            proc = subprocess.Popen(list(argv), stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                    stdin=subprocess.DEVNULL)  # fmt: skip
        finally:
            log.close()
        self.procs[name] = proc
        return proc

    def codes(self) -> dict[str, int | None]:
        """Return ``{name: exit code or None while running}``."""
        out = {k: p.poll() for k, p in self.procs.items()}
        now = time.time()
        for k, code in out.items():
            if code is not None:
                self.exited_at.setdefault(k, now)
        return out

    def wait(
        self,
        names: Sequence[str],
        deadline: float,
        tick: Callable[[], None] | None = None,
        stop: StopRequest | None = None,
    ) -> bool:
        """Wait until every child of ``names`` has exited, ``deadline`` (monotonic) passed, or ``stop`` is set.

        ``tick()`` runs every 50 ms (it may raise to end the wait).  Returns ``True`` if they all exited.
        """
        while time.monotonic() < deadline and not (stop is not None and stop):
            codes = self.codes()
            if all(codes[n] is not None for n in names if n in codes):
                return True
            if tick is not None:
                tick()
            if stop is not None:
                stop.event.wait(0.05)
            else:
                time.sleep(0.05)
        codes = self.codes()
        return all(codes[n] is not None for n in names if n in codes)

    def terminate(self, names: Sequence[str], grace: float, stop: StopRequest | None = None) -> list[str]:
        """Send ``SIGTERM`` to the children of ``names`` still running, then ``SIGKILL`` after ``grace`` seconds.

        A second signal on ``stop`` (a second Ctrl-C) kills at once.  Returns the children it had to kill.
        """
        alive = [n for n in names if n in self.procs and self.procs[n].poll() is None]
        for n in alive:
            self.procs[n].terminate()
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(self.procs[n].poll() is None for n in alive):
            if stop is not None and stop.count > 1:
                break
            self.codes()
            time.sleep(0.02)
        killed = [n for n in alive if self.procs[n].poll() is None]
        for n in killed:
            self.procs[n].kill()
            self.procs[n].wait()
        self.killed += killed
        self.codes()
        return killed

    def close(self) -> None:
        """Kill every child still running and reap them all."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
        for proc in self.procs.values():
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - a process that ignores SIGKILL
                pass

    def stop(self, members: Sequence[str], stop: StopRequest | None = None) -> dict[str, Any]:
        """End the fleet in order: ``members`` (agents, leader), then the recorder; return the timeline.

        Returns
        -------
        dict
            ``members_seconds`` and ``recorder_seconds`` (from the call to each phase's end) and
            ``killed`` (the children that outlived their grace).
        """
        t0 = time.monotonic()
        killed = self.terminate(members, AGENT_GRACE, stop)
        t_members = time.monotonic() - t0
        killed += self.terminate(["recorder"], RECORDER_GRACE, stop)
        return {"members_seconds": t_members, "recorder_seconds": time.monotonic() - t0, "killed": killed}

    def log(self, name: str, chars: int = 3000) -> str:
        """Return the end of child ``name``'s log."""
        path = self.workdir / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.exists() else ""

    def failed(self, names: Sequence[str], injected: set[str] = frozenset()) -> list[str]:  # type: ignore[assignment]
        """Return the children of ``names`` that failed on their own (an error: a positive exit code)."""
        codes = self.codes()
        return [n for n in names if (codes.get(n) or 0) > 0 and n not in injected]
