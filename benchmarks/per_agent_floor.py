"""How far the per-agent step can go in this interpreter: one agent's step fused, with and without its records.

The per-agent loop (``engine="agents"``) runs each agent's step through the library's layers: the scheduler's
inbox, :meth:`Agent.decide` (the controller's reference and decision, the workspace's solve, the backend's
DAQP call, the settle rule), the commit and the broadcast.  This script counts (Valgrind's cachegrind,
instructions only) what one agent's step costs

``library``
    through those layers, as the loop runs it: inbox, decision, commit, output, message;
``fused``
    the same step written as one straight function, making every object the per-agent contract makes (the
    inbox and its dictionaries, the backend's :class:`~solvers.base.Solution`, the workspace's
    :class:`~dmpc.controllers.mpc.SolveInfo`, the :class:`~dmpc.controllers.contract.StepInfo`, the
    :class:`~dmpc.controllers.contract.Decision`, the plan and its shift, the
    :class:`~dmpc.agent.StepRecord`, the :class:`~dmpc.messages.StateMessage`), with the library's own
    arithmetic and the agent's own DAQP model;
``bare``
    the same arithmetic, the DAQP call, one step record and one message, and none of the other objects;

and ``step``, a whole step of the loop per agent (the team's share besides the agents' own stages: the
plant, the range test of the next states, the record, the transport's statistics).  Before counting, the
fused and the bare step are checked against the library's: the same reference, decision vector, first
input and message, bit for bit (a script that is not the same computation would measure nothing).  Each
variant is called on one agent that is not pinned to the leader (the step of 90% of the benchmark team), from
the same state every time (the agent's state, input, plan and output are put back after each call), so
every call solves the same QP from the same working set.

The fused and bare steps read the library's private attributes (the controller's work buffers, the DAQP
model): they are a measure of what the layers cost, not a second implementation.

Usage::

    python benchmarks/per_agent_floor.py --out docs/benchmarks/engines/per_agent/floor

Writes ``floor.csv`` and ``floor.json`` (parameters, versions, the rows) to ``--out``.  Needs ``valgrind``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from functools import reduce
from operator import add
from pathlib import Path
from typing import Any

#: Steps run before the counted calls (the solves set up the models, the caches of the code warm up).
WARMUP = 6
#: The agent whose step is counted: not pinned to the leader (the benchmark pins every 10th agent).
AGENT = 3
#: What each variant counts (the rows of the report).
VARIANTS = ("library", "fused", "bare", "step")


def build(N: int) -> dict[str, Any]:
    """Build the benchmark team on the per-agent loop with DAQP, run :data:`WARMUP` steps; return what the steps use."""
    import warnings

    from dmpc.bench import engines
    from dmpc.options import TeamOptions
    from dmpc.scheduler import Scheduler, prepare_run
    from dmpc.strategies import PerAgent
    from dmpc.transports import InProcessBus

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        options = TeamOptions(solver="daqp", leader=engines.leader, pinning=engines.pinning(N), fallback_warning=1.0)
        run = prepare_run(engines.controller(), engines.topology(N), engines.initial_states(N, 0), 10 * WARMUP,
                          options)  # fmt: skip
    s = Scheduler(run.team, InProcessBus(None, N=N), strategy=PerAgent())
    s.start()
    for k in range(WARMUP):
        s.step(k)
    agent = s.agents[AGENT]
    if agent.pinning != 0.0:
        raise RuntimeError(f"agent {AGENT} of the benchmark team is pinned: the fused step covers unpinned agents")
    k = WARMUP
    g = run.team.topology.index(k)
    t = k * run.team.dt
    x_next = s.plant.step(t, run.team.dt, [a.x for a in s.agents],
                          [a.decide(s.inbox(a, g, k, t)).plan.first_input for a in s.agents])[AGENT]  # fmt: skip
    return {"scheduler": s, "agent": agent, "k": k, "g": g, "t": t, "x_next": x_next,
            "saved": (agent.x, agent.u_prev, agent.plan, agent._y, agent._y_of)}  # fmt: skip


def restore(ctx: dict[str, Any]) -> None:
    """Put the agent's state, input, plan and kept output back (the next call solves the same QP)."""
    agent = ctx["agent"]
    agent.x, agent.u_prev, agent.plan, agent._y, agent._y_of = ctx["saved"]


def library_step(ctx: dict[str, Any]) -> tuple[Any, ...]:
    """One agent's step through the library: inbox, decision, commit, output, message."""
    s, agent, k, t = ctx["scheduler"], ctx["agent"], ctx["k"], ctx["t"]
    inbox = s.inbox(agent, ctx["g"], k, t)
    decision = agent.decide(inbox)
    x_next = ctx["x_next"]
    agent.output_of(x_next)
    record = agent.commit(decision, x_next)
    message = agent.message(k + 1, t + s.team.dt)
    restore(ctx)
    return decision.reference, decision.info.detail.z, record.u, message


def _parts(ctx: dict[str, Any]) -> tuple[Any, ...]:
    """Return what the fused and the bare step read, to be unpacked into local names.

    The agent, its controller and workspace, its in-neighbours, the bus's newest messages, the controller's work
    buffers and constants, the lift's getter and the output's selection, the agent's DAQP model, and the step's
    ``k``, ``t``, ``T`` and next state.
    """
    s, agent = ctx["scheduler"], ctx["agent"]
    ctrl, ws = agent.controller, agent.workspace
    M, v, vx, vu, _, vr = ctrl._const_parts
    return (agent, ctrl, ws, s._neighbors[ctx["g"]][agent.id][0], s.transport._latest, (M, v, vx, vu, vr),
            (ctrl._lo_const, ctrl._hi_const, ctrl.n_w), (ctrl._lift._pick, ctrl._select), ws._backend._model,
            (ctx["k"], ctx["t"], s.team.dt, ctx["x_next"]))  # fmt: skip


def fused_factory(ctx: dict[str, Any]) -> Callable[[], tuple[Any, ...]]:
    """Return the fused step of ``ctx``'s agent: the library's objects and arithmetic in one function."""
    import numpy as np

    from dmpc.agent import _make_record
    from dmpc.controllers.contract import Decision, StepInfo
    from dmpc.controllers.mpc import SolveInfo
    from dmpc.controllers.mpc.plan import LinearPlan
    from dmpc.loop import _make_inbox
    from dmpc.messages import _make_message
    from solvers.base import Solution

    agent, ctrl, ws, nbrs, latest, (M, v, vx, vu, vr), (lo_c, hi_c, nw), (pick, select), model, (k, t, dt, x_next) = (
        _parts(ctx))  # fmt: skip
    P, plan_shape = ctrl.P, ws._plan_shape
    perf, isfinite, hypot = time.perf_counter, math.isfinite, math.hypot

    def fused() -> tuple[Any, ...]:
        got = {j: latest[j] for j in nbrs if j in latest}
        inbox = _make_inbox(k, t, {j: (1.0, got[j]) for j in nbrs if j in got}, None, {})
        others = [msg.output for _, msg in inbox.neighbors.values()]
        mass = 1.0 + len(others)
        r = [reduce(add, col) / mass for col in zip(agent.y.tolist(), *others)]
        r.append(0.0)
        ref = np.array(pick(r), dtype=float)
        x, u_prev = agent.x, agent.u_prev
        vx[...] = x
        vu[...] = u_prev
        vr[...] = ref
        out = M.dot(v)
        offset = out[nw:]
        q, lo, hi = out[:nw], lo_c - offset, hi_c - offset
        if not hypot(*out.tolist()) < 1e150:
            raise RuntimeError("the benchmark's QP vectors are not usable")
        start = perf()
        model.update(f=q, bupper=hi, blower=lo)
        z, _, flag, info = model.solve()
        wall = perf() - start
        if not ((flag == 1 or flag == 2) and hypot(*z.tolist()) < math.inf):
            raise RuntimeError("the benchmark's QP was not solved")
        sol = Solution(z, info["lam"], "solved", info["iterations"], info["solve_time"], True,
                       {"daqp_exitflag": flag, "wall_time": wall})  # fmt: skip
        detail = SolveInfo(sol.status, sol.solve_time, sol.iterations, True, "daqp", z, z[nw:], sol.extras,
                           (q, lo, hi), P)  # fmt: skip
        plan = LinearPlan(ctrl, x, u_prev, z[:nw].reshape(plan_shape))
        step_info = StepInfo(detail.status, True, detail.solve_time, detail.iterations, {}, detail)
        u = u_prev + plan.decision[0]
        u.setflags(write=False)
        if not all(map(isfinite, u.tolist())):
            raise RuntimeError("the benchmark's first input is not finite")
        decision = Decision(ref, plan, step_info, False)
        y = x_next[select]
        y.setflags(write=False)
        agent.x, agent.u_prev = x_next, u
        agent.plan = decision.plan.shifted(x_next, u)
        record = _make_record(u, u - u_prev, step_info.status, step_info.solve_time, step_info.iterations, False, {})
        message = _make_message(agent.id, k + 1, tuple(x_next.tolist()), None, t + dt, tuple(y.tolist()), None,
                                ctrl.kind, {}, None, None)  # fmt: skip
        restore(ctx)
        return ref, z, record.u, message

    return fused


def bare_factory(ctx: dict[str, Any]) -> Callable[[], tuple[Any, ...]]:
    """Return the bare step of ``ctx``'s agent: the arithmetic, the DAQP call, one step record and one message."""
    import numpy as np

    from dmpc.agent import _make_record
    from dmpc.messages import _make_message

    agent, ctrl, _, nbrs, latest, (M, v, vx, vu, vr), (lo_c, hi_c, nw), (pick, select), model, (k, t, dt, x_next) = (
        _parts(ctx))  # fmt: skip
    m, hypot = ctrl.m, math.hypot

    def bare() -> tuple[Any, ...]:
        others = [latest[j].output for j in nbrs]
        mass = 1.0 + len(others)
        r = [reduce(add, col) / mass for col in zip(agent.y.tolist(), *others)]
        r.append(0.0)
        ref = np.array(pick(r), dtype=float)
        u_prev = agent.u_prev
        vx[...] = agent.x
        vu[...] = u_prev
        vr[...] = ref
        out = M.dot(v)
        offset = out[nw:]
        if not hypot(*out.tolist()) < 1e150:
            raise RuntimeError("the benchmark's QP vectors are not usable")
        model.update(f=out[:nw], bupper=hi_c - offset, blower=lo_c - offset)
        z, _, flag, info = model.solve()
        if not ((flag == 1 or flag == 2) and hypot(*z.tolist()) < math.inf):
            raise RuntimeError("the benchmark's QP was not solved")
        u = u_prev + z[:m]
        record = _make_record(u, u - u_prev, "solved", info["solve_time"], info["iterations"], False, {})
        message = _make_message(agent.id, k + 1, tuple(x_next.tolist()), None, t + dt,
                                tuple(x_next[select].tolist()), None, ctrl.kind, {}, None, None)  # fmt: skip
        return ref, z, record.u, message

    return bare


def check(ctx: dict[str, Any]) -> None:
    """Require the fused and the bare step to give the library's reference, ``z``, first input and message."""
    want = library_step(ctx)
    for name, got in (("fused", fused_factory(ctx)()), ("bare", bare_factory(ctx)())):
        for label, a, b in zip(("reference", "z", "first input"), want[:3], got[:3]):
            if a.shape != b.shape or a.tobytes() != b.tobytes():
                raise AssertionError(f"the {name} step's {label} differs from the library's: {b} against {a}")
        if want[3] != got[3] or want[3].state != got[3].state or want[3].output != got[3].output:
            raise AssertionError(f"the {name} step's message differs from the library's: {got[3]} against {want[3]}")


def child(variant: str, N: int, calls: int) -> None:
    """Build the team, check the steps, then call ``variant`` ``calls`` times with the collector off."""
    import gc

    ctx = build(N)
    check(ctx)
    s = ctx["scheduler"]
    fn: Callable[[], Any] = {
        "library": lambda: library_step(ctx),
        "fused": fused_factory(ctx),
        "bare": bare_factory(ctx),
        "step": lambda: s.step(ctx["k"]),
    }[variant]
    gc.collect()
    gc.disable()
    for _ in range(calls):
        fn()


def count(src: str | None, variant: str, N: int, calls: int) -> int:
    """Return the instructions Valgrind counts for one child run (``src`` first on ``PYTHONPATH``)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONHASHSEED": "0"}  # fmt: skip
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null", sys.executable,
           __file__, "--child", variant, str(N), str(calls)]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    hit = re.search(r"I\s+refs:\s+([\d,]+)", done.stderr)
    if done.returncode != 0 or hit is None:
        raise RuntimeError(f"valgrind failed (exit {done.returncode}) for {variant}:\n{done.stderr[-2000:]}")
    return int(hit.group(1).replace(",", ""))


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Count each variant, print the table and write the CSV and JSON files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", default=None, help="source tree to measure (default: this checkout)")
    ap.add_argument("--N", type=int, default=300, help="agents of the team (default 300)")
    ap.add_argument("--calls", type=int, default=2000, help="counted calls of each agent variant (default 2000)")
    ap.add_argument("--steps", type=int, default=10, help="counted whole steps of the loop (default 10)")
    ap.add_argument("--out", type=Path, default=None, help="directory of floor.csv and floor.json")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        ap.error("valgrind is not on the PATH (it counts the instructions)")
    if args.N <= AGENT or args.calls < 1 or args.steps < 1:
        ap.error(f"--N must exceed {AGENT}, --calls and --steps must be positive")
    from tqdm.auto import tqdm

    from dmpc.io import to_jsonable, versions

    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows: list[dict[str, Any]] = []
    base = None
    for variant in tqdm(VARIANTS, desc="count", leave=False):
        if base is None:
            base = count(args.src, "library", args.N, 0)  # build, check and warm-up: the same for every variant
        calls = args.steps if variant == "step" else args.calls
        total = count(args.src, variant, args.N, calls)
        per = (total - base) / (calls * args.N if variant == "step" else calls)
        rows.append({"variant": variant, "N": args.N, "calls": calls, "instructions_base": base,
                     "instructions_with_calls": total, "instructions_per_agent_step": per})  # fmt: skip
    by = {r["variant"]: r["instructions_per_agent_step"] for r in rows}
    team_share = by["step"] - by["library"]
    derived = {"team_share": team_share, "fused_with_team_share": by["fused"] + team_share,
               "bare_with_team_share": by["bare"] + team_share}  # fmt: skip
    valgrind = subprocess.run(["valgrind", "--version"], capture_output=True, text=True, check=False).stdout.strip()
    meta = {"benchmark": "benchmarks/per_agent_floor.py", "started": start, "N": args.N, "agent": AGENT,
            "warmup": WARMUP, "src": args.src or "(this checkout)",
            "counted": "instructions (valgrind cachegrind) per call of one unpinned agent's step (library, fused, "
            "bare) and per agent-step of whole loop steps (step), the build and warm-up subtracted; one BLAS "
            "thread, collector off, PYTHONHASHSEED=0",
            "team": "dmpc.bench.engines: 2-D double integrators, Hp 10, Hu 5, DAQP, per-agent loop",
            "derived": derived, "valgrind": valgrind, "versions": versions(), "rows": rows}  # fmt: skip
    for r in rows:
        print(f"{r['variant']:8s} {r['instructions_per_agent_step']:10.0f} instructions per agent-step")
    for name, value in derived.items():
        print(f"{name:22s} {value:10.0f}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "floor.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        (args.out / "floor.json").write_text(json.dumps(to_jsonable(meta), indent=1) + "\n")
    return meta


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        main()
