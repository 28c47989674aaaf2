"""Team RTI step against the per-agent RTI loop: N unicycles sharing one ``UnicycleNMPC(method="rti")``, Hp = 20.

N robots in a grid formation (rows of 10, 0.8 m apart) follow the line-plus-circle reference of
thesis 5.4.1 (:func:`dmpc.scenarios.nmpc_unicycle.line_circle_pose`, the leader) shifted by their
offsets, every robot pinned, ring communication graph, rate bounds ``|dv| <= 0.1 m/s`` and
``|domega| <= 0.4 rad/s`` per step, consistency weight 5, no avoidance; each starts 0.5 m behind and
beside its slot.  Each configuration runs through the team loop (:func:`dmpc.simulate`) with:

* ``per-agent``: the default strategy, every agent's RTI step alone (``UnicycleNMPC.solve``, one
  compiled linearisation call and one ``daqp.solve`` per agent);
* ``team``: ``strategy="batched"``, the team RTI step of :mod:`dmpc.controllers.nmpc.team_rti` (one
  CasADi call for all linearisations, batched numpy condensing, one ``solvers.kernel.solve_batch``
  call);
* ``team-daqp-loop``: the same team step with the N QPs solved by a loop of ``daqp.solve`` calls
  (what the team step does without the kernel).

The arms run one after the other in one process, in the order team, per-agent, team-daqp-loop,
team (the team arm twice, pooled, so that a burst of load does not fall on one arm only).  Timed
per step: the wall and process CPU time of the strategy's ``decide`` (references from the inboxes,
shifts, feedforward, linearisation, QP building, solve, decisions: all Python included; the inboxes
are built by the loop before the call and are the same for every arm), and for the team arms the
split of that time.  The first step (cold start: Gauss-Newton steps iterated to convergence) is
reported apart and left out of the statistics.  The trajectories of the team arms are checked
against the per-agent ones.  BLAS is pinned to one thread.

Usage::

    python benchmarks/nmpc_team.py                                   # N = 10, 100; prints the table
    python benchmarks/nmpc_team.py --sizes 10 100 300 --out docs/benchmarks/nmpc
    python benchmarks/nmpc_team.py --quick                           # N = 4, 5 steps (a smoke test)

Writes ``team.csv`` (one row per size and arm) and ``team.json`` (parameters, machine load,
versions, the rows) to ``--out``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import dmpc  # noqa: E402
from dmpc import UnicycleNMPC, graphs  # noqa: E402
from dmpc.controllers.nmpc.team_rti import TeamRTI  # noqa: E402
from dmpc.io import to_jsonable, versions  # noqa: E402
from dmpc.scenarios.nmpc_unicycle import line_circle_pose  # noqa: E402
from dmpc.strategies import Batched, PerAgent  # noqa: E402

HP, T = 20, 0.1
SPLIT = ("prepare", "lin", "build", "kernel", "finish")


class Timed:
    """A team strategy wrapper that times every ``decide`` (wall, CPU) and keeps the team step's split."""

    def __init__(self, inner: Any, team_step: Any = None):
        self.inner = inner
        self.team_step = team_step
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.split: list[dict[str, float]] = []
        self.steps: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))

    def bind(self, agents: Sequence[Any]) -> None:
        """Bind the wrapped strategy."""
        self.inner.bind(agents)

    def decide(self, agents: Sequence[Any], inboxes: Sequence[Any]) -> list[Any]:
        """Time the wrapped strategy's decisions."""
        t0, c0 = time.perf_counter(), time.process_time()
        out = self.inner.decide(agents, inboxes)
        self.wall.append(time.perf_counter() - t0)
        self.cpu.append(time.process_time() - c0)
        step = self.team_step if self.team_step is not None else getattr(self.inner, "team_step", None)
        if step is not None:
            self.split.append(dict(step.last_timing))
        return out

    def describe(self) -> dict[str, Any]:
        """Return the wrapped strategy's description."""
        return self.inner.describe()


class DaqpLoopTeam:
    """The team RTI step with a loop of ``daqp.solve`` calls as its QP solver (a strategy)."""

    def __init__(self) -> None:
        self.team_step: TeamRTI | None = None

    def bind(self, agents: Sequence[Any]) -> None:
        """Build the team step for the shared controller."""
        self.team_step = TeamRTI(agents[0].controller, kernel="daqp-loop")

    def decide(self, agents: Sequence[Any], inboxes: Sequence[Any]) -> list[Any]:
        """Return the team step's decisions."""
        assert self.team_step is not None
        return self.team_step.decide(agents, inboxes)

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "DaqpLoopTeam", "team_step": None if self.team_step is None else self.team_step.describe()}


@functools.lru_cache(maxsize=1)
def _leader() -> Any:
    """Return the leader's pose ``t -> (x, y, theta)`` (built once: it is integrated on a fine grid)."""
    return line_circle_pose(40.0)


def scenario(N: int) -> dict[str, Any]:
    """Return the team of the benchmark: topology, initial poses, leader, pinning and offsets."""
    offsets = np.array([(-0.8 * (i // 10), 0.8 * (i % 10 - 4.5)) for i in range(N)])
    rng = np.random.default_rng(N)
    x0 = np.column_stack([offsets - 0.5 + rng.uniform(-0.1, 0.1, (N, 2)), rng.uniform(-0.2, 0.2, N)])
    return dict(topology=graphs.ring(N), x0=x0, leader=_leader(), pinning=np.ones(N), offsets=offsets)


class StepClock:
    """A loop hook that stamps the first decision of every step: whole steps (messages, plant, records) timed."""

    def __init__(self) -> None:
        self.step = -1
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __call__(self, k: int, agent: Any, decision: Any) -> None:
        """Stamp step ``k`` at its first decision."""
        if k != self.step:
            self.step = k
            self.wall.append(time.perf_counter())
            self.cpu.append(time.process_time())

    def whole_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """Wall and CPU seconds of every whole step but the first (cold) one: stamp to stamp."""
        return np.diff(self.wall)[1:], np.diff(self.cpu)[1:]


def run_arm(arm: str, N: int, steps: int, ctrl: UnicycleNMPC) -> tuple[Timed, Any, float]:
    """Run one arm and return its timer, its result and the whole run's wall time."""
    if arm == "team":
        timed = Timed(Batched())
    elif arm == "per-agent":
        timed = Timed(PerAgent())
    else:
        inner = DaqpLoopTeam()
        timed = Timed(inner)
        timed.team_step = None
    sc = scenario(N)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        options = dmpc.TeamOptions(leader=sc["leader"], pinning=sc["pinning"], offsets=sc["offsets"])
        clock = StepClock()
        res = dmpc.simulate(ctrl, sc["topology"], sc["x0"], steps, options, strategy=timed, hooks=[clock])
    wall = time.perf_counter() - t0
    timed.steps = clock.whole_steps()
    if arm == "team-daqp-loop":
        timed.team_step = timed.inner.team_step
    return timed, res, wall


def _calibration() -> float:
    """Median wall time (us) of a 7x20 by 20x7 ``np.dot`` (about 1 us on an idle core)."""
    a, b = np.random.default_rng(0).random((7, 20)), np.random.default_rng(1).random((20, 7))
    times = []
    for _ in range(2000):
        t0 = time.perf_counter()
        np.dot(a, b)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def measure(N: int, steps: int) -> list[dict[str, Any]]:
    """Run the arms for N agents; return one row per arm (times in ms)."""
    ctrl = UnicycleNMPC(T=T, Hp=HP, v_bounds=0.8, omega_bounds=2.0, dv_bounds=0.1, domega_bounds=0.4,
                        consistency=5.0, method="rti")  # fmt: skip
    runs: dict[str, list[tuple[Timed, Any, float]]] = {}
    for arm in ("team", "per-agent", "team-daqp-loop", "team"):
        runs.setdefault(arm, []).append(run_arm(arm, N, steps, ctrl))
        print(f"  N = {N}: {arm} done ({runs[arm][-1][2]:.1f} s)", flush=True)
    ref = runs["per-agent"][0][1]
    rows = []
    for arm, items in runs.items():
        wall = np.concatenate([np.asarray(t.wall[1:]) for t, _, _ in items]) * 1e3
        cpu = np.concatenate([np.asarray(t.cpu[1:]) for t, _, _ in items]) * 1e3
        row: dict[str, Any] = {
            "N": N, "Hp": HP, "arm": arm, "runs": len(items), "steps_timed": int(wall.size),
            "median_ms": float(np.median(wall)), "p95_ms": float(np.percentile(wall, 95)),
            "median_cpu_ms": float(np.median(cpu)),
            "whole_step_ms": float(np.median(np.concatenate([t.steps[0] for t, _, _ in items])) * 1e3),
            "whole_step_cpu_ms": float(np.median(np.concatenate([t.steps[1] for t, _, _ in items])) * 1e3),
            "cold_step_ms": float(np.median([t.wall[0] for t, _, _ in items]) * 1e3),
        }  # fmt: skip
        for key in SPLIT:
            vals = [s[key] for t, _, _ in items for s in t.split[1:]]
            row[f"{key}_ms"] = float(np.median(vals) * 1e3) if vals else float("nan")
        row["median_ms_per_agent"] = row["median_ms"] / N
        dev = max(float(np.max(np.abs(np.asarray(r.x) - np.asarray(ref.x)))) for _, r, _ in items)
        row["max_state_deviation_vs_per_agent"] = dev
        row["fallbacks"] = int(sum(int(np.asarray(r.fallback).sum()) for _, r, _ in items))
        row["final_tracking_error_m"] = float(np.asarray(items[0][1].tracking_error())[-1])
        rows.append(row)
    base = next(r for r in rows if r["arm"] == "per-agent")
    for r in rows:
        r["speedup_vs_per_agent"] = base["median_ms"] / r["median_ms"]
    return rows


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark and write the CSV and JSON files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100])
    ap.add_argument("--steps", type=int, default=None, help="steps per run (default: 60 for N <= 10, else 30)")
    ap.add_argument("--out", type=Path, default=None, help="directory of team.csv and team.json")
    ap.add_argument("--quick", action="store_true", help="N = 4, 5 steps (a smoke test)")
    args = ap.parse_args(argv)
    sizes = [4] if args.quick else args.sizes
    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load0, cal0 = os.getloadavg(), _calibration()
    rows = []
    for N in sizes:
        steps = 5 if args.quick else (args.steps or (60 if N <= 10 else 30))
        rows.extend(measure(N, steps))
    load1, cal1 = os.getloadavg(), _calibration()
    probe = TeamRTI(UnicycleNMPC(T=T, Hp=HP, dv_bounds=0.1, domega_bounds=0.4, method="rti"))
    meta = {
        "benchmark": "benchmarks/nmpc_team.py", "started": start, "sizes": sizes, "Hp": HP, "T": T,
        "scenario": "grid formation on the line-plus-circle reference (thesis 5.4.1), ring graph, all pinned, "
                    "rate bounds 0.1 m/s and 0.4 rad/s per step, consistency 5, no avoidance",
        "timed": "wall and process CPU time of the strategy's decide() per step, and of whole steps (first "
                 "decision to first decision: messages, plant and records included), first (cold) step excluded",
        "team_step": probe.describe(),
        "load_average_before_after": [list(load0), list(load1)],
        "np_dot_7x20x7_us_before_after": [cal0, cal1],
        "blas_threads": {v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
        "cpu_count": os.cpu_count(), "versions": versions(), "rows": rows,
    }  # fmt: skip
    cols = ["N", "Hp", "arm", "runs", "steps_timed", "median_ms", "p95_ms", "median_cpu_ms", "whole_step_ms",
            "whole_step_cpu_ms", "median_ms_per_agent",
            "speedup_vs_per_agent", *[f"{k}_ms" for k in SPLIT], "cold_step_ms", "max_state_deviation_vs_per_agent",
            "fallbacks", "final_tracking_error_m"]  # fmt: skip
    print(f"{'N':>4} {'arm':<16} {'median':>9} {'p95':>9} {'cpu':>9} {'lin':>7} {'build':>7} {'kernel':>8} "
          f"{'prep':>7} {'finish':>7} {'speedup':>8} {'dev':>8} {'step':>9} {'stepcpu':>9}")  # fmt: skip
    for r in rows:
        print(
            f"{r['N']:>4} {r['arm']:<16} {r['median_ms']:9.2f} {r['p95_ms']:9.2f} {r['median_cpu_ms']:9.2f} "
            f"{r['lin_ms']:7.2f} {r['build_ms']:7.2f} {r['kernel_ms']:8.2f} {r['prepare_ms']:7.2f} "
            f"{r['finish_ms']:7.2f} {r['speedup_vs_per_agent']:8.2f} {r['max_state_deviation_vs_per_agent']:8.1e} "
            f"{r['whole_step_ms']:9.2f} {r['whole_step_cpu_ms']:9.2f}"
        )
    print(f"load average {load0[0]:.1f} -> {load1[0]:.1f}; np.dot 7x20x7 {cal0:.1f} -> {cal1:.1f} us (idle: ~1 us)")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "team.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        (args.out / "team.json").write_text(json.dumps(to_jsonable(meta), indent=1) + "\n")
    return meta


if __name__ == "__main__":
    main()
