"""Instructions per agent-step of the per-agent loop, counted by Valgrind: a measure the machine's load does not move.

CPU times on a shared 2-core machine move by 1.2-2x from one minute to the next (see the benchmark report);
the number of instructions a step executes does not.  This script counts them with Valgrind's cachegrind
(``--cache-sim=no``: instructions only) for the team of :mod:`dmpc.bench.engines` (2-D double integrators,
Hp 10, Hu 5, input and rate bounds, ring plus chord, the leader pinned to every 10th agent, DAQP) on the
per-agent path (``engine="agents"``): each source tree named runs twice in a child process, once with the
team built and 4 steps run, once with ``--steps`` more steps; the difference over ``N * steps`` is the
count per agent-step, start-up and imports excluded.  BLAS runs on one thread (its spinning helper
threads would add instructions that vary from run to run), the collector is off during the counted steps
and hashing is seeded: two runs of one tree agree to about 0.03%.

What it does not see: cache misses and the machine's speed.  A change that saves instructions saves time
on any machine; a change of the memory traffic (the caches) shows only in the timed benchmark
(``python -m dmpc.bench.engines``).

Usage::

    python benchmarks/instructions.py                          # this checkout, N = 300, 40 steps
    python benchmarks/instructions.py --src /path/to/old /path/to/new --out DIR

``--src`` names source trees (each put first on ``PYTHONPATH``, so an unpacked ``git archive`` of another
commit is measured with this environment's packages).  Writes ``instructions.csv`` and
``instructions.json`` (parameters, versions, the rows) to ``--out``.  Needs ``valgrind`` on the ``PATH``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: Steps run before the counted ones (the first solves set up the models and warm the caches of the code).
WARMUP = 4


def child(N: int, steps: int) -> None:
    """Build the benchmark's team, run :data:`WARMUP` steps, then ``steps`` more with the collector off."""
    import gc
    import warnings

    from dmpc.bench import engines
    from dmpc.options import TeamOptions
    from dmpc.scheduler import Scheduler, prepare_run
    from dmpc.strategies import PerAgent
    from dmpc.transports import InProcessBus

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        options = TeamOptions(solver="daqp", leader=engines.leader, pinning=engines.pinning(N), fallback_warning=1.0)
        run = prepare_run(engines.controller(), engines.topology(N), engines.initial_states(N, 0),
                          WARMUP + steps, options)  # fmt: skip
    scheduler = Scheduler(run.team, InProcessBus(None, N=N), strategy=PerAgent())
    scheduler.start()
    for k in range(WARMUP):
        scheduler.step(k)
    gc.collect()
    gc.disable()
    for k in range(WARMUP, WARMUP + steps):
        scheduler.step(k)


def count(src: str | None, N: int, steps: int) -> int:
    """Return the instructions Valgrind counts for one child run (``src`` first on ``PYTHONPATH``)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONHASHSEED": "0"}  # fmt: skip
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null", sys.executable,
           __file__, "--child", str(N), str(steps)]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    found = re.search(r"I\s+refs:\s+([\d,]+)", done.stderr)
    if done.returncode != 0 or found is None:
        raise RuntimeError(f"valgrind failed (exit {done.returncode}) for {src or 'this checkout'}:\n"
                           f"{done.stderr[-2000:]}")  # fmt: skip
    return int(found.group(1).replace(",", ""))


def measure(src: str | None, N: int, steps: int) -> dict[str, Any]:
    """Return one row: the instructions per agent-step of the tree ``src`` (this checkout for ``None``)."""
    base, more = count(src, N, 0), count(src, N, steps)
    return {"src": src or "(this checkout)", "N": N, "steps": steps, "instructions_base": base,
            "instructions_with_steps": more, "instructions_per_agent_step": (more - base) / (N * steps)}  # fmt: skip


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Count, print the table and write the CSV and JSON files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", nargs="+", default=[None], help="source trees to measure (default: this checkout)")
    ap.add_argument("--N", type=int, default=300, help="agents (default 300)")
    ap.add_argument("--steps", type=int, default=40, help="counted steps (default 40)")
    ap.add_argument("--out", type=Path, default=None, help="directory of instructions.csv and instructions.json")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        ap.error("valgrind is not on the PATH (it counts the instructions)")
    if args.N < 1 or args.steps < 1:
        ap.error(f"--N and --steps must be positive, got {args.N} and {args.steps}")
    from dmpc.io import to_jsonable, versions

    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows = [measure(src, args.N, args.steps) for src in args.src]
    valgrind = subprocess.run(["valgrind", "--version"], capture_output=True, text=True, check=False).stdout.strip()
    meta = {"benchmark": "benchmarks/instructions.py", "started": start, "N": args.N, "steps": args.steps,
            "warmup": WARMUP, "counted": "instructions (valgrind cachegrind, --cache-sim=no) of the steps after the "
            "warm-up, per agent-step; one BLAS thread, collector off, PYTHONHASHSEED=0",
            "team": "dmpc.bench.engines: 2-D double integrators, Hp 10, Hu 5, DAQP, per-agent loop",
            "valgrind": valgrind, "versions": versions(), "rows": rows}  # fmt: skip
    for r in rows:
        print(f"{r['instructions_per_agent_step']:12.0f} instructions per agent-step  {r['src']}")
    if len(rows) > 1:
        first = rows[0]["instructions_per_agent_step"]
        for r in rows[1:]:
            print(f"{r['src']}: {r['instructions_per_agent_step'] / first:.4f}x of {rows[0]['src']}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "instructions.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        (args.out / "instructions.json").write_text(json.dumps(to_jsonable(meta), indent=1) + "\n")
    return meta


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        child(int(sys.argv[2]), int(sys.argv[3]))
    else:
        main()
