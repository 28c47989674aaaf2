"""The options of the process runtime, in one object: :class:`FleetOptions`.

What :func:`~dmpc.runtime.run_fleet` needs besides the team and its :class:`~dmpc.options.TeamOptions`:
timing, ports, handshake deadlines, credentials, where the processes run.  Built like ``TeamOptions``
(:func:`dmpc.options.options_class`: frozen, every field checked when the object is made, a misspelled
name refused with the closest one); the fleet file's schema (:data:`~dmpc.runtime.fleetfile.SCHEMA`) takes
its checks and defaults for the keys that mean the same (``timeout``, ``start_timeout``,
``finish_timeout``, ``auth``, ``step_window``, ``insecure``) from here.

>>> from dmpc.runtime.options import FleetOptions
>>> FleetOptions(mode="async", period=0.05).replace(timeout=5.0).timeout
5.0
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ParameterError, ParameterTypeError
from ..options import one_of, option, options_class
from ..transports.zenoh import HOST, MODES
from ..validation import flag, positive_int
from .security import AUTH

__all__ = ["FLEET_OPTIONS", "FleetOptions", "seconds"]


def seconds(lo: float, hi: float, *, lo_open: bool = True) -> Any:
    """Return a check: a finite number of seconds in ``(lo, hi]`` (``[lo, hi]`` without ``lo_open``)."""
    interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"

    def check(name: str, value: Any) -> float:
        if isinstance(value, (bool, str, bytes)) or not isinstance(value, (int, float)):
            raise ParameterTypeError(f"{name} must be a finite number of seconds in {interval}, got {value!r}")
        v = float(value)
        if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo):
            raise ParameterError(f"{name} must be a finite number of seconds in {interval}, got {v!r}")
        return v

    return check


def _faults(name: str, value: Any) -> Any:
    if not isinstance(value, Mapping):
        raise ParameterError(f"{name} must be a mapping {{agent: {{'crash_at': k, ...}}}}, got {value!r}")
    return value


def _port(name: str, value: Any) -> int:
    return positive_int(name, value, minimum=1, maximum=65535)


def _host(name: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ParameterTypeError(f"{name} must be a host address (str), got {value!r}")
    return value


def _path(name: str, value: Any) -> Any:
    if not isinstance(value, (str, Path)):
        raise ParameterTypeError(f"{name} must be a path, got {value!r}")
    return value


def _window(name: str, value: Any) -> int:
    return positive_int(name, value, maximum=10**9)


_period = seconds(0.0, 86400.0)


@options_class
@dataclasses.dataclass(frozen=True, kw_only=True)
class FleetOptions:
    """The options of a networked run: timing, ports, deadlines, credentials and processes.

    Attributes
    ----------
    mode : {"sync", "async"}
        Wait for each step's messages (``"sync"``) or run on a wall-clock period with the newest
        messages (``"async"``).
    period : float, optional
        Seconds per step (required for ``"async"``; paces ``"sync"`` when given).
    timeout : float
        Synchronous wait per step before using the newest messages, seconds in (0, 3600].
    faults : mapping, optional
        Fault injection per agent: ``{3: {"crash_at": 20}}`` (process killed with ``SIGKILL`` at step
        20) or ``{1: {"stall_at": 10, "stall_seconds": 0.2}}``.
    base_port : int, optional
        Port of agent 0; ``N + 2`` consecutive free loopback ports are probed when omitted.
    host : str
        Endpoint address (loopback by default).
    start_timeout : float
        Bound on the start handshake of every member, seconds in (0, 86400].
    finish_timeout : float
        Bound on the stop handshake, seconds in [0, 3600].
    run_timeout : float, optional
        Deadline for the whole fleet, after which every process still running is killed (default: a
        bound from the other timeouts).
    keys : path, optional
        A credentials directory (:func:`~dmpc.runtime.security.create_keys`).  Without it the run creates
        credentials of its own in its workdir: the fleet always runs secured, unless ``insecure``.
    insecure : bool
        Run without credentials (a ``RuntimeWarning``; ``meta["runtime"]["security"]`` says so).
    auth : {"ed25519", "hmac"}
        Message authenticator.
    step_window : int, optional
        Receivers refuse messages more than this many steps from their own step.
    workdir : path, optional
        Directory for configs, logs and the recorder's output (a temporary one by default).
    python : str
        Interpreter for the member processes.
    """

    mode: str = option("sync", one_of(*MODES), "'sync' (wait for each step's messages) or 'async' (on a period)")
    period: float | None = option(None, _period, "seconds per step")
    timeout: float = option(2.0, seconds(0.0, 3600.0), "synchronous wait per step, seconds")
    faults: Mapping[int, Mapping[str, Any]] | None = option(None, _faults, "fault injection per agent")
    base_port: int | None = option(None, _port, "port of agent 0")
    host: str = option(HOST, _host, "endpoint address")
    start_timeout: float = option(30.0, seconds(0.0, 86400.0), "bound on the start handshake, seconds")
    finish_timeout: float = option(2.0, seconds(0.0, 3600.0, lo_open=False), "bound on the stop handshake, seconds")
    run_timeout: float | None = option(None, seconds(0.0, 10.0**9), "deadline for the whole fleet, seconds")
    keys: str | Path | None = option(None, _path, "credentials directory")
    insecure: bool = option(False, flag, "run without credentials")
    auth: str = option("ed25519", one_of(*AUTH), "message authenticator")
    step_window: int | None = option(None, _window, "refuse messages more than this many steps away")
    workdir: str | Path | None = option(None, _path, "directory of configs, logs and the recorder's output")
    python: str = option(sys.executable, _host, "interpreter of the member processes")

    #: How the deprecation warnings of the old keywords spell this class.
    public_name = "dmpc.runtime.FleetOptions"

    def replace(self, **changes: Any) -> FleetOptions:  # type: ignore[empty-body]  # set by options_class
        """Return a copy with ``changes`` (checked as the constructor checks them)."""

    def changed(self) -> dict[str, Any]:  # type: ignore[empty-body]  # set by options_class
        """Return the options that differ from their defaults, by name."""


#: The field names of :class:`FleetOptions`, in order.
FLEET_OPTIONS = tuple(f.name for f in dataclasses.fields(FleetOptions))
