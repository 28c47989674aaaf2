"""Shared helpers of the runtime's fault-injection tests: fleet files on free ports, processes, cleanup.

Endpoints on distinct loopback addresses (127.0.0.2, 127.0.0.3, ...) stand in for robots, all on one
port that is free on every one of them.  :func:`nothing_left_behind` (import it into a test module: an
autouse fixture) checks that no process of the test outlives it.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HOSTS = [f"127.0.0.{k}" for k in range(2, 9)]  # agents 0..3, the leader, the recorder, spare

SI_FLEET = """
name = "{name}"
steps = {steps}
mode = "{mode}"
rate = {rate}
timeout = {timeout}
max_age = 3
solver = "osqp"
start_timeout = 90.0
finish_timeout = {finish_timeout}
{extra}
[topology]
kind = "periodic"
library = "thesis_ch3_switching"
[controllers.si]
type = "CondensedMPC"
Hp = 6
Hu = 2
model = {{ kind = "single_integrator", T = 0.1 }}
{agents}
{leader}
[recorder]
endpoint = "{recorder}"
mcap = {mcap}
"""


def procs_with(text: str) -> list[int]:
    """Process ids whose command line contains ``text`` (Linux /proc; zombies excluded)."""
    out = []
    for entry in os.listdir("/proc") if os.path.isdir("/proc") else []:
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if text in cmd and state != "Z":
                out.append(int(entry))
    return out


def concurrently(method: str, transports, timeout: float = 15.0) -> list:
    """Run ``transport.<method>(timeout)`` on every transport at once (handshakes need all sides).

    Returns each call's value, or the exception it raised (the caller decides whether that is a failure).
    """
    out: list = [None] * len(transports)

    def run(k: int) -> None:
        try:
            out[k] = getattr(transports[k], method)(timeout)
        except BaseException as exc:  # handed back to the caller
            out[k] = exc

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(transports))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout + 5.0)
    return out


def cmdline(pid: int) -> str:
    """The command line of process ``pid``."""
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")


def port_free(host: str, port: int) -> bool:
    """Whether ``host:port`` can be listened on (closed links in TIME_WAIT do not count)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_port(hosts: list[str] = HOSTS) -> int:
    """A port free on every host of ``hosts``."""
    for _ in range(500):
        port = random.randint(20000, 60000)
        if all(port_free(h, port) for h in hosts):
            return port
    raise OSError("no common free port")


def si_fleet(tmp_path: Path, name: str = "si", steps: int = 60, mode: str = "lockstep", rate: float = 20.0, *,
             insecure: bool = False, mcap: bool = False, leader: bool = False, timeout: float = 20.0,
             port: int | None = None, finish_timeout: float = 1.0) -> Path:  # fmt: skip
    """Write the thesis ch. 3 SI team as a fleet file: agents on 127.0.0.2..5, one free port.

    ``leader``: a constant leader at 0 (its own process, on 127.0.0.6) pinning agent 0.
    """
    port = free_port() if port is None else port
    pins = [1.0, 0.0, 0.0, 0.0] if leader else [0.0] * 4
    agents = "".join(
        f'[[agents]]\ncontroller = "si"\nx0 = [{x}]\nendpoint = "{HOSTS[i]}:{port}"\n'
        + (f"pinning = {pins[i]}\n" if leader else "")
        for i, x in enumerate((50.0, -35.0, 60.0, -200.0))
    )
    lead = f'[leader]\nkind = "constant"\nvalue = [0.0]\nendpoint = "{HOSTS[4]}:{port}"\n' if leader else ""
    path = tmp_path / f"{name}.toml"
    path.write_text(SI_FLEET.format(name=name, steps=steps, mode=mode, rate=rate, timeout=timeout, agents=agents,
                                    leader=lead, recorder=f"{HOSTS[5]}:{port}", mcap=str(mcap).lower(), finish_timeout=finish_timeout,
                                    extra="insecure = true" if insecure else ""))  # fmt: skip
    return path


def cli(*args: str, timeout: float = 240.0, check: bool = True, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``dmpc ARGS`` to its end."""
    proc = subprocess.run([sys.executable, "-m", "dmpc.cli", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env=env)  # fmt: skip
    if check:
        assert proc.returncode == 0, f"dmpc {' '.join(args)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


def popen(*args: str, env: dict | None = None) -> subprocess.Popen:
    """Start ``dmpc ARGS`` (output: stdout and stderr together)."""
    return subprocess.Popen([sys.executable, "-m", "dmpc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env)  # fmt: skip


def wait_progress(out: Path, step: int, timeout: float = 180.0, agent: str | None = None) -> dict:
    """Wait until the recorder's progress says every agent (or ``agent``) completed ``step``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            done = json.loads((out / "progress.json").read_text())["completed"]
            values = [done[agent]] if agent is not None else list(done.values())
            if values and min(values) >= step:
                return done
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"the fleet did not reach step {step} within {timeout} s")


def member_pid(fleet_file: Path, *words: str) -> int:
    """The one process of ``fleet_file`` whose command line holds every word of ``words``."""
    pids = [p for p in procs_with(str(fleet_file)) if all(w in cmdline(p).split() for w in words)]
    assert len(pids) == 1, (words, [cmdline(p) for p in pids])
    return pids[0]


def finish(proc: subprocess.Popen, timeout: float = 180.0) -> str:
    """Wait for ``proc`` and return its output (kill it if it outlives ``timeout``)."""
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out or ""


@pytest.fixture(autouse=True)
def nothing_left_behind(tmp_path):
    """No process of the test (its temporary directory in the command line) outlives it."""
    yield
    deadline = time.monotonic() + 10.0
    while procs_with(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = procs_with(str(tmp_path))
    for pid in left:
        os.kill(pid, 9)
    assert not left, "a fleet process outlived its test"
