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

What the count does not see: cache misses and the machine's speed.  A change that saves instructions saves
time on any machine; the memory traffic is measured apart with ``--cache``: cachegrind then simulates the
first-level data cache and, as its last level, a cache of this machine's second level (1 MiB, 16-way, by
default; ``--l2``), and the misses per agent-step of both are reported (a second-level miss goes to the
shared third level or to memory: what grows with N when the agents' objects and solver models stop fitting).
The simulation is of a cache, not of this processor (no prefetching), and about twice as slow.

Usage::

    python benchmarks/instructions.py                          # this checkout, N = 300, 40 steps
    python benchmarks/instructions.py --src /path/to/old /path/to/new --out DIR
    python benchmarks/instructions.py --cache --N 1000 --steps 10     # also the simulated cache misses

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


#: Valgrind's summary lines read per run: instructions, and with the cache simulated, the data misses.
_COUNTS = {"instructions": r"I\s+refs:\s+([\d,]+)", "d1_misses": r"D1\s+misses:\s+([\d,]+)",
           "l2_misses": r"LLd\s+misses:\s+([\d,]+)"}  # fmt: skip


def count(src: str | None, N: int, steps: int, l2: str | None = None) -> dict[str, int]:
    """Return what Valgrind counts for one child run (``src`` first on ``PYTHONPATH``).

    ``{"instructions": ...}``, and with ``l2`` (``"size,associativity,line"`` of the simulated last level) also
    ``"d1_misses"`` and ``"l2_misses"`` (data misses of the first level and of that level).
    """
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONHASHSEED": "0"}  # fmt: skip
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])])
    sim = ["--cache-sim=no"] if l2 is None else ["--cache-sim=yes", f"--LL={l2}"]
    cmd = ["valgrind", "--tool=cachegrind", *sim, "--cachegrind-out-file=/dev/null", sys.executable,
           __file__, "--child", str(N), str(steps)]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wanted = ["instructions"] if l2 is None else list(_COUNTS)
    found = {name: re.search(_COUNTS[name], done.stderr) for name in wanted}
    if done.returncode != 0 or not all(found.values()):
        raise RuntimeError(f"valgrind failed (exit {done.returncode}) for {src or 'this checkout'}:\n"
                           f"{done.stderr[-2000:]}")  # fmt: skip
    return {name: int(hit.group(1).replace(",", "")) for name, hit in found.items()}  # type: ignore[union-attr]


def measure(src: str | None, N: int, steps: int, l2: str | None = None) -> dict[str, Any]:
    """Return one row: the counts per agent-step of the tree ``src`` (this checkout for ``None``)."""
    base, more = count(src, N, 0, l2), count(src, N, steps, l2)
    row: dict[str, Any] = {
        "src": src or "(this checkout)",
        "N": N,
        "steps": steps,
        "instructions_base": base["instructions"],
        "instructions_with_steps": more["instructions"],
    }
    for name in base:
        row[f"{name}_per_agent_step"] = (more[name] - base[name]) / (N * steps)
    return row


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Count, print the table and write the CSV and JSON files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", nargs="+", default=[None], help="source trees to measure (default: this checkout)")
    ap.add_argument("--N", type=int, default=300, help="agents (default 300)")
    ap.add_argument("--steps", type=int, default=40, help="counted steps (default 40)")
    ap.add_argument("--out", type=Path, default=None, help="directory of instructions.csv and instructions.json")
    ap.add_argument("--cache", action="store_true", help="also simulate the caches and count the data misses")
    ap.add_argument(
        "--l2",
        default="1048576,16,64",
        help="the simulated second level with --cache: size,associativity,line (default 1 MiB, 16-way)",
    )
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        ap.error("valgrind is not on the PATH (it counts the instructions)")
    if args.N < 1 or args.steps < 1:
        ap.error(f"--N and --steps must be positive, got {args.N} and {args.steps}")
    if not re.fullmatch(r"[1-9]\d*,[1-9]\d*,[1-9]\d*", args.l2):
        ap.error(f"--l2 must be size,associativity,line in bytes (e.g. 1048576,16,64), got {args.l2!r}")
    l2 = args.l2 if args.cache else None
    from dmpc.io import to_jsonable, versions

    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows = [measure(src, args.N, args.steps, l2) for src in args.src]
    valgrind = subprocess.run(["valgrind", "--version"], capture_output=True, text=True, check=False).stdout.strip()
    meta = {"benchmark": "benchmarks/instructions.py", "started": start, "N": args.N, "steps": args.steps,
            "warmup": WARMUP, "counted": "instructions (valgrind cachegrind) of the steps after the warm-up, per "
            "agent-step; one BLAS thread, collector off, PYTHONHASHSEED=0" + ("" if l2 is None else
            f"; with the caches simulated (first level as the host's, last level {l2}): the data misses of the "
            "first level (d1_misses) and of the simulated second level (l2_misses)"),
            "team": "dmpc.bench.engines: 2-D double integrators, Hp 10, Hu 5, DAQP, per-agent loop",
            "valgrind": valgrind, "versions": versions(), "rows": rows}  # fmt: skip
    for r in rows:
        misses = (
            ""
            if l2 is None
            else (
                f", {r['d1_misses_per_agent_step']:9.0f} first-level and "
                f"{r['l2_misses_per_agent_step']:7.0f} second-level data misses"
            )
        )
        print(f"{r['instructions_per_agent_step']:12.0f} instructions per agent-step{misses}  {r['src']}")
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
