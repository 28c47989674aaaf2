"""Today's code against the code an issue measured: CPU per whole step of two source trees, run alternately.

CPU times on this shared 2-core host move by 1.2-2x from one minute to the next, so an absolute time does not
say whether a target is met.  What does is a ratio measured side by side: this script runs an OLD and a NEW
source tree alternately (OLD, NEW in every pair, ``--pairs`` pairs), each run a child process with the tree
first on ``PYTHONPATH`` (so an unpacked ``git archive`` of an old commit runs with this environment's
packages) and BLAS on one thread, and reports the paired ratios NEW/OLD.  Multiplied by the numbers the issue
measured on OLD, a ratio gives an estimate of NEW's time that does not depend on the host's speed of the
moment (:data:`ISSUE`).

Two workloads, built only from the public API both trees share (:func:`dmpc.simulate` with keyword options,
``CondensedMPC``, ``UnicycleNMPC``, ``models``, ``graphs``, ``line_circle_pose``):

* ``per-agent``: the team of :mod:`dmpc.bench.engines` (2-D double integrators, Hp 10, Hu 5, ``|u| <= 1``,
  ``|du| <= 0.2``, a two-way ring with one chord of offset ``floor(sqrt(N))``, the circling leader pinned
  to every 10th agent), ``solver="daqp"``, the per-agent loop (``engine="agents"`` where the tree's
  ``simulate`` has an ``engine`` parameter; a tree without one has only the per-agent loop), N = 1,000.
  The definitions are repeated here because the old tree has no ``dmpc.bench.engines``.
* ``team-rti``: the team of ``benchmarks/nmpc_team.py`` (``benchmarks/nmpc_fleet.py`` at the filing: N
  unicycles in a grid formation following ``line_circle_pose(40.0)``, ring graph, every robot pinned,
  ``UnicycleNMPC(T=0.1, Hp=20, v_bounds=0.8, omega_bounds=2.0, dv_bounds=0.1, domega_bounds=0.4,
  consistency=5.0, method="rti")``), ``strategy="batched"``: the team RTI step (``FleetRTI`` at the filing,
  ``TeamRTI`` today; both trees read the string as their ``Batched`` strategy, which for one shared RTI
  ``UnicycleNMPC`` runs that step), N = 100.

What is timed, the same way on both trees: process CPU time (``time.process_time``) of whole steps,
every wrapper included.  A hook (``hooks=[clock]``, called by both trees' loops after every decision as
``hook(step, agent, decision)``) stamps the CPU clock at the first decision of every step; the time from one
stamp to the next is one full turn of the loop (plant, commits, records, messages of one step, then the
inboxes and decisions of the next), whatever the tree does inside it.  The first interval (it holds the end
of the cold first step) is left out, and the median of the others is reported.  The hook costs one Python
call per agent-step (a comparison and a return) on both trees alike, and it does not change the path: the
array engine that refuses hooks is not in play (``per-agent`` forces ``engine="agents"``, and the array
engine does not step unicycles).  (:class:`StepClock` is ``benchmarks/nmpc_team.py``'s clock without the wall
time: the child imports nothing the old tree lacks.)  The trees' results are checked against each other: the
largest absolute deviation between the states of OLD and NEW in a pair, over the whole run and at its end
(about 1e-9 or less where the trees compute the same thing), and between the repeated runs of one tree (zero:
the loop is deterministic). Against the code at issue 18's filing (``01befb0``) the per-agent team agrees to
rounding (6e-15: since ``cbf0bbb`` a reference sums its terms left to right, where the old code used a BLAS
product; ``577443a`` gives the old states exactly); the team RTI does not, by design: since ``5fe8a75`` an RTI
step iterates its Gauss-Newton QPs (with a line search) until the step norm and the dynamics defect meet their
tolerances, where the old warm step took one Gauss-Newton QP, so the unicycles' states differ by about 1e-2 m
(the commit before it gives the old states exactly). The ratio then compares each tree's team RTI step as it is.

With ``--instructions`` the per-agent workload is also counted by Valgrind (cachegrind, ``--cache-sim=no``),
a measure the host's speed does not move: each tree's child runs ``COUNT_WARMUP`` steps and then
``--count-steps`` more, at ``--count-N`` agents (300 by default, the size of ``benchmarks/instructions.py``);
the difference of the two counts over ``N * count_steps`` is the tree's instructions per agent-step, whole
loop included (the hook too, on both trees).  Two counts of one tree agree to about 0.1%.  The team RTI is not
counted: its first (cold) step alone is tens of billions of instructions on the old tree, an hour of Valgrind.

Usage::

    python benchmarks/against_filing.py --src /tmp/filing-src                 # OLD against this checkout
    python benchmarks/against_filing.py --src OLD NEW --pairs 3 --out docs/benchmarks/against_filing
    python benchmarks/against_filing.py --quick --src . .                     # a smoke test (seconds)
    python benchmarks/against_filing.py --src /tmp/filing-src --instructions --workloads per-agent

Writes ``against_filing.csv`` (one row per run) and ``against_filing.json`` (parameters, versions, the trees'
commits where known, the rows, every timed step's CPU time, the ratios and the estimates; with
``--instructions`` the counts) to ``--out``.  ``--instructions`` needs ``valgrind`` on the ``PATH``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

WORKLOADS = ("per-agent", "team-rti")
#: Default team sizes and steps per run (the issue's sizes), and those of ``--quick``.
SIZES = {"per-agent": 1000, "team-rti": 100}
QUICK_SIZES = {"per-agent": 20, "team-rti": 4}
STEPS, QUICK_STEPS = 32, 5
#: The issue's own measurements on the code at its filing (issue 18): CPU per agent-step of the per-agent
#: path with DAQP at N = 1,000 (us, a range), and CPU of a whole team RTI step at N = 100, Hp 20 (ms).
ISSUE = {"per-agent": {"value": (190.0, 230.0), "unit": "us per agent-step", "target": 60.0},
         "team-rti": {"value": (148.0, 148.0), "unit": "ms per team step", "target": 15.0}}  # fmt: skip
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: Steps of the instruction count's base run (the steps of the counted run come on top), and the default size
#: and counted steps (those of ``benchmarks/instructions.py``; ``--quick``: a smoke test).
COUNT_WARMUP, COUNT_N, COUNT_STEPS, QUICK_COUNT = 4, 300, 20, (8, 4)
HERE = Path(__file__).resolve().parent.parent


# ----------------------------------------------------------------------------- the child (one run, one tree)
class StepClock:
    """A loop hook that stamps the CPU clock at the first decision of every step."""

    def __init__(self) -> None:
        self.step = -1
        self.cpu: list[float] = []

    def __call__(self, k: int, agent: Any, decision: Any) -> None:
        """Stamp step ``k`` at its first decision."""
        if k != self.step:
            self.step = k
            self.cpu.append(time.process_time())

    def whole_steps(self) -> list[float]:
        """CPU seconds of every whole step, stamp to stamp, the first (cold) interval left out."""
        return [b - a for a, b in zip(self.cpu[1:-1], self.cpu[2:])]


def _simulate_kwargs(simulate: Any) -> dict[str, Any]:
    """Return ``{"engine": "agents"}`` where the tree's ``simulate`` has an ``engine`` parameter, else ``{}``.

    A tree without the parameter (the code at the issue's filing) has only the per-agent loop.
    """
    import inspect

    return {"engine": "agents"} if "engine" in inspect.signature(simulate).parameters else {}


def per_agent_run(N: int, steps: int, clock: StepClock) -> tuple[Any, dict[str, Any]]:
    """Run the per-agent DAQP team of :mod:`dmpc.bench.engines` (defined again here: the old tree lacks it)."""
    import numpy as np

    import dmpc
    from dmpc import CondensedMPC, graphs, models

    ctrl = CondensedMPC(models.double_integrator(0.1, dim=2), 10, 5, u_bounds=(-1.0, 1.0), du_bounds=(-0.2, 0.2))
    chord = max(2, math.isqrt(N)) if N > 3 else 1
    topology = graphs.fixed(graphs.ring(N, directed=False, chords=(chord,), sparse=True))
    pinning = np.zeros(N)
    pinning[::10] = 1.0
    x0 = np.zeros((N, 4))
    x0[:, :2] = np.random.default_rng(0).uniform(-2.0, 10.0, size=(N, 2))

    def leader(t: float) -> np.ndarray:
        return np.array([4.0 + 2.0 * np.sin(0.2 * t), 4.0 + 2.0 * np.cos(0.2 * t)])

    extra = _simulate_kwargs(dmpc.simulate)
    # The keyword spelling: the old simulate's only one, today's deprecated one (a DeprecationWarning, same options).
    res = dmpc.simulate(ctrl, topology, x0, steps, solver="daqp", leader=leader, pinning=pinning,
                        fallback_warning=1.0, hooks=[clock], progress=False, **extra)  # fmt: skip
    return res, {"engine_asked": extra.get("engine", "(no engine parameter: the per-agent loop)")}


def team_rti_run(N: int, steps: int, clock: StepClock) -> tuple[Any, dict[str, Any]]:
    """Run the unicycle team of ``benchmarks/nmpc_team.py`` with ``strategy="batched"`` (the team RTI step)."""
    import numpy as np

    import dmpc
    from dmpc import UnicycleNMPC, graphs
    from dmpc.scenarios.nmpc_unicycle import line_circle_pose

    ctrl = UnicycleNMPC(T=0.1, Hp=20, v_bounds=0.8, omega_bounds=2.0, dv_bounds=0.1, domega_bounds=0.4,
                        consistency=5.0, method="rti")  # fmt: skip
    offsets = np.array([(-0.8 * (i // 10), 0.8 * (i % 10 - 4.5)) for i in range(N)])
    rng = np.random.default_rng(N)
    x0 = np.column_stack([offsets - 0.5 + rng.uniform(-0.1, 0.1, (N, 2)), rng.uniform(-0.2, 0.2, N)])
    res = dmpc.simulate(ctrl, graphs.ring(N), x0, steps, leader=line_circle_pose(40.0), pinning=np.ones(N),
                        offsets=offsets, strategy="batched", hooks=[clock], progress=False)  # fmt: skip
    return res, {}


def child(workload: str, N: int, steps: int, save: str) -> None:
    """Run one workload on the tree first on ``sys.path``; print a JSON line; save the states to ``save``."""
    import warnings

    import numpy as np

    import dmpc

    clock = StepClock()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = per_agent_run if workload == "per-agent" else team_rti_run
        res, info = run(N, steps, clock)
    cpu = clock.whole_steps()
    x = np.asarray(res.x, dtype=float)
    np.save(save, x)
    meta = getattr(res, "meta", {}) or {}
    strategy = meta.get("strategy")
    out = {
        "dmpc_file": dmpc.__file__,
        "cpu_s": cpu,
        "engine": meta.get("engine", "(not recorded: a tree with one engine)"),
        "strategy": strategy.get("type") if isinstance(strategy, dict) else strategy,
        "fallbacks": int(np.asarray(res.fallback).sum()),
        "finite": bool(np.all(np.isfinite(x))),
        **info,
    }
    print(json.dumps(out))


# ----------------------------------------------------------------------------- the parent
def check_tree(src: str) -> Path:
    """Return the resolved source tree ``src``.

    Raises
    ------
    ValueError
        ``src`` is not a directory, or has no ``dmpc`` or no ``solvers`` package.
    """
    path = Path(src).resolve()
    if not path.is_dir():
        raise ValueError(f"--src {src!r} is not a directory")
    missing = [pkg for pkg in ("dmpc", "solvers") if not (path / pkg / "__init__.py").is_file()]
    if missing:
        raise ValueError(f"--src {src!r} is not a dmpc source tree: it has no {' and no '.join(missing)} package "
                         f"({path / missing[0] / '__init__.py'} is missing)")  # fmt: skip
    return path


def commit_of(tree: Path) -> str | None:
    """Return the git commit of ``tree`` (a checkout or worktree), or ``None`` for an unpacked archive."""
    done = subprocess.run(["git", "-C", str(tree), "rev-parse", "--show-toplevel", "HEAD"], capture_output=True,
                          text=True, check=False)  # fmt: skip
    lines = done.stdout.split()
    if done.returncode != 0 or len(lines) != 2 or Path(lines[0]).resolve() != tree:
        return None
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, check=False).stdout.strip()  # fmt: skip
    return lines[1] + (" (with uncommitted changes)" if dirty else "")


def _child_env(tree: Path) -> dict[str, str]:
    """Return the environment of a child on ``tree``: the tree first on ``PYTHONPATH``, one BLAS thread."""
    env = {**os.environ, **dict.fromkeys(BLAS_THREADS, "1"), "PYTHONHASHSEED": "0"}
    env["PYTHONPATH"] = os.pathsep.join([str(tree), *filter(None, [os.environ.get("PYTHONPATH")])])
    return env


def _child_command(workload: str, N: int, steps: int, save: Path) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "--child", workload, str(N), str(steps), str(save)]


def run_child(tree: Path, workload: str, N: int, steps: int, save: Path, env: dict[str, str] | None = None
              ) -> dict[str, Any]:  # fmt: skip
    """Run one child process on ``tree`` (in ``env``, :func:`_child_env` by default); return what it printed."""
    env = _child_env(tree) if env is None else env
    cmd = _child_command(workload, N, steps, save)
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, cwd=tempfile.gettempdir())
    if done.returncode != 0:
        raise RuntimeError(f"the {workload} run on {tree} failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    out = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(out["dmpc_file"]).resolve().parent.parent != tree:
        raise RuntimeError(f"the {workload} run on {tree} imported dmpc from {out['dmpc_file']}, not from the tree")
    return out


def count_instructions(tree: Path, N: int, steps: int, env: dict[str, str], save: Path) -> int:
    """Return the instructions Valgrind counts in one per-agent child run of ``steps`` steps on ``tree``, in ``env``."""
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
           *_child_command("per-agent", N, steps, save)]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, cwd=tempfile.gettempdir())
    hit = re.search(r"I\s+refs:\s+([\d,]+)", done.stderr)
    if done.returncode != 0 or hit is None:
        raise RuntimeError(f"valgrind failed (exit {done.returncode}) on {tree}:\n{done.stderr[-2000:]}")
    return int(hit.group(1).replace(",", ""))


def instructions_per_agent_step(trees: dict[str, Path], N: int, steps: int) -> dict[str, Any]:
    """Count each tree's per-agent loop (:func:`count_instructions` at ``COUNT_WARMUP`` and ``+ steps`` steps).

    The compiled functions' cache of each tree is a directory of its own in a temporary one (numba finds no cache
    location of its own for a source tree under Valgrind), filled by one run without Valgrind first: the counted
    runs load what they would otherwise compile.
    """
    out: dict[str, Any] = {"N": N, "steps": steps, "warmup_steps": COUNT_WARMUP}
    with tempfile.TemporaryDirectory() as tmp:
        save = Path(tmp) / "count.npy"
        for label, tree in trees.items():
            env = {**_child_env(tree), "NUMBA_CACHE_DIR": str(Path(tmp) / f"numba-cache-{label}")}
            run_child(tree, "per-agent", N, 3, save, env)  # fills the cache
            base = count_instructions(tree, N, COUNT_WARMUP, env, save)
            more = count_instructions(tree, N, COUNT_WARMUP + steps, env, save)
            out[label] = {"instructions_base": base, "instructions_with_steps": more,
                          "per_agent_step": (more - base) / (N * steps)}  # fmt: skip
            print(f"[instructions] {label}: {out[label]['per_agent_step']:,.0f} per agent-step", file=sys.stderr,
                  flush=True)  # fmt: skip
    out["ratio_new_over_old"] = out["new"]["per_agent_step"] / out["old"]["per_agent_step"]
    return out


def ratios(rows: list[dict[str, Any]], workload: str, labels: tuple[str, str], key: str = "median_cpu_ms"
           ) -> list[float]:  # fmt: skip
    """Return the NEW/OLD ratios of ``key`` (the runs' medians by default), one per pair."""
    by = {(r["label"], r["pair"]): r[key] for r in rows if r["workload"] == workload}
    pairs = sorted({p for _, p in by})
    return [by[(labels[1], p)] / by[(labels[0], p)] for p in pairs if (labels[0], p) in by and (labels[1], p) in by]


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Alternate the trees, print the runs, the ratios and the estimates, write the CSV and JSON files."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", nargs="+", required=True, metavar="TREE",
                    help="OLD [NEW]: source trees with dmpc and solvers (NEW defaults to this checkout)")  # fmt: skip
    ap.add_argument("--pairs", type=int, default=3, help="OLD, NEW pairs per workload (default 3)")
    ap.add_argument("--N", type=int, default=None, help=f"agents of the per-agent team (default {SIZES['per-agent']})")
    ap.add_argument("--N-rti", type=int, default=None, help=f"unicycles of the team RTI (default {SIZES['team-rti']})")
    ap.add_argument("--steps", type=int, default=None, help=f"steps per run (default {STEPS}; 2 are not timed)")
    ap.add_argument("--workloads", nargs="+", choices=WORKLOADS, default=list(WORKLOADS))
    ap.add_argument("--out", type=Path, default=None, help="directory of against_filing.csv and .json")
    ap.add_argument(
        "--commits",
        nargs="+",
        default=None,
        metavar="SHA",
        help="the commits of OLD [NEW] where git cannot tell (an unpacked archive), recorded as given",
    )
    ap.add_argument("--quick", action="store_true", help="tiny teams and few steps (a smoke test)")
    ap.add_argument(
        "--instructions",
        action="store_true",
        help="also count the per-agent loop's instructions per agent-step with Valgrind (both trees)",
    )
    ap.add_argument("--count-N", type=int, default=None, help=f"agents of the count (default {COUNT_N})")
    ap.add_argument("--count-steps", type=int, default=None, help=f"counted steps (default {COUNT_STEPS})")
    args = ap.parse_args(argv)
    if len(args.src) > 2:
        ap.error(f"--src takes OLD and optionally NEW, got {len(args.src)} trees")
    try:
        old = check_tree(args.src[0])
        new = check_tree(args.src[1] if len(args.src) == 2 else str(HERE))
    except ValueError as exc:
        ap.error(str(exc))
    sizes = dict(QUICK_SIZES if args.quick else SIZES)
    if args.N is not None:
        sizes["per-agent"] = args.N
    if args.N_rti is not None:
        sizes["team-rti"] = args.N_rti
    steps = args.steps or (QUICK_STEPS if args.quick else STEPS)
    if args.pairs < 1 or steps < 3 or min(sizes.values()) < 4:
        ap.error(f"--pairs >= 1, --steps >= 3 and team sizes >= 4 are needed, got {args.pairs}, {steps}, {sizes}")
    count_N = args.count_N or (QUICK_COUNT[0] if args.quick else COUNT_N)
    count_steps = args.count_steps or (QUICK_COUNT[1] if args.quick else COUNT_STEPS)
    if args.instructions:
        if shutil.which("valgrind") is None:
            ap.error("--instructions needs valgrind on the PATH (it is not installed here)")
        if "per-agent" not in args.workloads:
            ap.error("--instructions counts the per-agent workload: add it to --workloads")
        if count_N < 4 or count_steps < 1:
            ap.error(f"--count-N >= 4 and --count-steps >= 1 are needed, got {count_N} and {count_steps}")
    labels = ("old", "new")
    trees = {"old": old, "new": new}
    from dmpc.io import to_jsonable, versions

    start = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    rows: list[dict[str, Any]] = []
    every_step: list[dict[str, Any]] = []
    deviations: dict[str, dict[str, float]] = {}
    runs = [(w, p, lab) for w in args.workloads for p in range(args.pairs) for lab in labels]
    with tempfile.TemporaryDirectory() as tmp:
        states: dict[tuple[str, str, int], Path] = {}
        for i, (workload, pair, label) in enumerate(runs, 1):
            N = sizes[workload]
            save = Path(tmp) / f"{workload}-{label}-{pair}.npy"
            out = run_child(trees[label], workload, N, steps, save)
            states[(workload, label, pair)] = save
            cpu = out.pop("cpu_s")
            med = statistics.median(cpu) * 1e3
            row = {"workload": workload, "label": label, "pair": pair, "N": N, "steps": steps,
                   "steps_timed": len(cpu), "median_cpu_ms": med,
                   "median_cpu_us_per_agent_step": med * 1e3 / N,
                   "min_cpu_ms": min(cpu) * 1e3, "max_cpu_ms": max(cpu) * 1e3,
                   "load_1min": os.getloadavg()[0], "utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
                   "engine": out["engine"], "strategy": out["strategy"], "fallbacks": out["fallbacks"],
                   "finite": out["finite"], "tree": str(trees[label])}  # fmt: skip
            rows.append(row)
            every_step.append({"workload": workload, "label": label, "pair": pair, "cpu_ms": [c * 1e3 for c in cpu]})
            print(f"[{i}/{len(runs)}] {workload} {label} pair {pair}: {med:.3f} ms per step "
                  f"({row['median_cpu_us_per_agent_step']:.1f} us per agent-step), load {row['load_1min']:.2f}",
                  file=sys.stderr, flush=True)  # fmt: skip
        import numpy as np

        for workload in args.workloads:
            x = {(lab, p): np.load(states[(workload, lab, p)]) for lab in labels for p in range(args.pairs)}
            shapes = {a.shape for a in x.values()}
            if len(shapes) != 1:
                raise RuntimeError(f"{workload}: the runs' state arrays differ in shape ({sorted(shapes)})")
            between = [np.abs(x[("new", p)] - x[("old", p)]) for p in range(args.pairs)]
            repeats = [np.abs(x[(lab, p)] - x[(lab, 0)]) for lab in labels for p in range(args.pairs)]
            deviations[workload] = {
                "max_state_deviation": max(float(np.max(d)) for d in between),
                "max_final_state_deviation": max(float(np.max(d[-1])) for d in between),
                "max_deviation_between_repeats_of_one_tree": max(float(np.max(d)) for d in repeats),
            }

    summary: dict[str, Any] = {}
    print(f"\n{'workload':<10} {'tree':<4} {'pair':>4} {'N':>5} {'median ms':>10} {'us/agent':>9} {'load':>5}  utc")
    for r in rows:
        print(f"{r['workload']:<10} {r['label']:<4} {r['pair']:>4} {r['N']:>5} {r['median_cpu_ms']:10.3f} "
              f"{r['median_cpu_us_per_agent_step']:9.2f} {r['load_1min']:5.2f}  {r['utc']}")  # fmt: skip
    for workload in args.workloads:
        rs = ratios(rows, workload, labels)
        ratio = statistics.median(rs)
        issue = ISSUE[workload]
        lo, hi = issue["value"]
        N = sizes[workload]
        comparable = N == SIZES[workload] and not args.quick
        fastest = ratios(rows, workload, labels, "min_cpu_ms")
        summary[workload] = {"ratios_new_over_old": rs, "ratio_median": ratio, "ratio_min": min(rs),
                             "ratio_max": max(rs), "ratios_of_fastest_steps": fastest,
                             "ratio_of_fastest_steps_median": statistics.median(fastest), **deviations[workload],
                             "issue_old_value": [lo, hi], "unit": issue["unit"], "target": issue["target"],
                             "estimate_new": [ratio * lo, ratio * hi],
                             "estimate_new_from_ratio_range": [min(rs) * lo, max(rs) * hi],
                             "estimate_comparable": comparable}  # fmt: skip
        dev = deviations[workload]
        print(f"\n{workload}: NEW/OLD = {ratio:.3f} (median of {len(rs)} pairs; range {min(rs):.3f}-{max(rs):.3f}); "
              f"max state deviation {dev['max_state_deviation']:.2e} "
              f"(final states {dev['max_final_state_deviation']:.2e}; between repeats of one tree "
              f"{dev['max_deviation_between_repeats_of_one_tree']:.1e}); "
              f"ratio of the runs' fastest steps {statistics.median(fastest):.3f}")  # fmt: skip
        what = "" if comparable else "  [NOT comparable: not the issue's size]"
        span = f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}"
        print(f"  ESTIMATE scaled to the issue's measurement ({span} {issue['unit']} on OLD): "
              f"{ratio * lo:.3g}{'' if lo == hi else f'-{ratio * hi:.3g}'} {issue['unit']} "
              f"(from the ratio range: {min(rs) * lo:.3g}-{max(rs) * hi:.3g}); "
              f"target <= {issue['target']:g}{what}")  # fmt: skip
    counts = instructions_per_agent_step(trees, count_N, count_steps) if args.instructions else None
    if counts is not None:
        lo, hi = ISSUE["per-agent"]["value"]
        ratio = counts["ratio_new_over_old"]
        counts["estimate_new"] = [ratio * lo, ratio * hi]
        print(f"\nper-agent instructions per agent-step (N = {count_N}, {count_steps} steps counted): "
              f"old {counts['old']['per_agent_step']:,.0f}, new {counts['new']['per_agent_step']:,.0f}, "
              f"NEW/OLD = {ratio:.3f}\n  ESTIMATE scaled to the issue's measurement ({lo:g}-{hi:g} us per "
              f"agent-step on OLD): {ratio * lo:.3g}-{ratio * hi:.3g} us per agent-step at this host's speed, "
              f"the same instructions per cycle assumed; target <= {ISSUE['per-agent']['target']:g}")  # fmt: skip
    meta = {"benchmark": "benchmarks/against_filing.py", "started": start,
            "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "quick": args.quick,
            "pairs": args.pairs, "steps": steps, "steps_left_out": 2, "sizes": sizes,
            "trees": {lab: {"path": str(trees[lab]), "commit": commit_of(trees[lab]),
                            "commit_given": (args.commits or [])[i] if i < len(args.commits or []) else None}
                      for i, lab in enumerate(labels)},
            "timed": "process CPU time of whole steps, from the first decision of one step to the first decision "
                     "of the next (a hook), the first interval left out; median per run",
            "workloads": {"per-agent": "dmpc.bench.engines' team, solver='daqp', the per-agent loop",
                          "team-rti": "benchmarks/nmpc_team.py's team, strategy='batched' (the team RTI step)"},
            "issue": {w: {"value": list(v["value"]), "unit": v["unit"], "target": v["target"]}
                      for w, v in ISSUE.items()},
            "blas_threads": 1, "cpu_count": os.cpu_count(), "versions": versions(), "summary": summary,
            "instructions": counts,
            "rows": rows, "steps_cpu_ms": every_step}  # fmt: skip
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "against_filing.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        if counts is not None:
            with open(args.out / "instructions.csv", "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["label", "N", "steps", "instructions_base", "instructions_with_steps", "per_agent_step"])
                for label in labels:
                    c = counts[label]
                    w.writerow([label, count_N, count_steps, c["instructions_base"], c["instructions_with_steps"],
                                c["per_agent_step"]])  # fmt: skip
        (args.out / "against_filing.json").write_text(json.dumps(to_jsonable(meta), indent=1) + "\n")
    return meta


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--child":
        child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
    else:
        main()
