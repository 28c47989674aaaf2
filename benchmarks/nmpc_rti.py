"""Real-time iteration against IPOPT on the Hp = 20 unicycle tracking problem, side by side in one process.

One robot follows the line-plus-circle path of thesis 5.4.1 from ``(-2, -2, 0)`` with rate bounds
``|dv| <= 0.1 m/s`` and ``|domega| <= 0.4 rad/s`` per step, through the team loop's per-step chain
(``shift`` + ``input_reference`` + ``solve``: every wrapper), for ``--steps`` steps.  The methods run
interleaved (``rti, ipopt, rti``) so that both see the same machine load.  Reported per method: median
and p95 wall time per step, median process CPU time per step (less sensitive to other processes),
and for RTI the QP solver's own wall time and the linearisation time separately; the closed loop's
summed squared tracking error shows what RTI gives up.

Usage::

    python benchmarks/nmpc_rti.py                      # 200 steps, prints the table
    python benchmarks/nmpc_rti.py --steps 400 --out results/nmpc_rti.json
    python benchmarks/nmpc_rti.py --methods rti --repeat 3   # RTI only, three closed loops

With ``--methods rti`` the script times whichever ``dmpc`` is imported, so two versions of the package can
be compared side by side by alternating runs with ``PYTHONPATH`` pointing at either.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from dmpc import UnicycleNMPC
from dmpc.controllers.nmpc.team import input_reference
from dmpc.io import to_jsonable, versions
from dmpc.plants.kinematics import exact_step
from dmpc.scenarios.nmpc_unicycle import line_circle_pose

HP, T = 20, 0.1


def run(method: str, steps: int) -> dict[str, Any]:
    """Run ``steps`` closed-loop steps with ``UnicycleNMPC(method=method)`` and return the timings (ms, us)."""
    ref = line_circle_pose(30.0)
    refs = np.array([ref(k * T) for k in range(steps + HP + 2)])
    c = UnicycleNMPC(T=T, Hp=HP, dv_bounds=0.1, domega_bounds=0.4, method=method)
    x, u_prev, sol = np.array([-2.0, -2.0, 0.0]), np.zeros(2), None
    wall, cpu, qp_wall, lin, err, iters, fallbacks = [], [], [], [], [], [], 0
    for k in range(steps):
        window = refs[k + 1 : k + 1 + HP]
        t0, c0 = time.perf_counter(), time.process_time()
        warm = c.shift(sol, x) if sol is not None else None
        U, info = c.solve(x, window, u_prev=u_prev, u_ref=input_reference(c, x, window), warm_start=warm)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if not info.success:
            raise RuntimeError(f"{method}: step {k} failed ({info.status})")
        if "qp_wall" in info.details:
            qp_wall.append(info.details["qp_wall"])
            lin.append(info.details["lin_time"])
            iters.append(info.details["rti_steps"])
            fallbacks += info.details["fallback"] == "ipopt"
        sol, u_prev = info.solution, U[0]
        x = exact_step(x, u_prev, T)
        err.append(float(np.linalg.norm(x[:2] - refs[k + 1, :2])))
    out: dict[str, Any] = {
        "method": method,
        "median_wall_ms": float(np.median(wall[1:]) * 1e3),
        "p95_wall_ms": float(np.percentile(wall[1:], 95) * 1e3),
        "median_cpu_ms": float(np.median(cpu[1:]) * 1e3),
        "sum_sq_error_m2": float(np.sum(np.square(err))),
        "final_error_m": err[-1],
    }
    if qp_wall:
        out.update(median_qp_wall_us=float(np.median(qp_wall[1:]) * 1e6),
                   median_linearisation_us=float(np.median(lin[1:]) * 1e6),
                   median_gauss_newton_qps=float(np.median(iters)), steps_with_one_qp=int(np.sum(np.array(iters) == 1)),
                   ipopt_fallbacks=int(fallbacks))  # fmt: skip
    return out


def cold_starts(n: int, seed: int = 0, Hp: int = 10) -> dict[str, Any]:
    """Solve ``n`` random cold starts with RTI and IPOPT (``Hp``, no rate bounds; the issue's experiment).

    Poses and references uniform in ``[-2, 2]^2 x [-pi, pi]``, previous inputs uniform in the boxes.  Reported:
    RTI's statuses, its Gauss-Newton QPs, the largest gap between a successful plan's states and the
    rollout of its inputs, the ratio of each successful RTI plan's true cost to IPOPT's (both recomputed
    on the rollout, with ``evaluate``), and the median wall times of the two solves.
    """
    rng = np.random.default_rng(seed)
    rti, ip = UnicycleNMPC(Hp=Hp, method="rti"), UnicycleNMPC(Hp=Hp)
    statuses: dict[str, int] = {}
    steps, ratio, gaps, t_rti, t_ip = [], [], [], [], []
    for _ in tqdm(range(n), desc="cold starts", unit="start"):
        x = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)]
        r = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)]
        up = np.r_[rng.uniform(-0.8, 0.8), rng.uniform(-2, 2)]
        t0 = time.perf_counter()
        U, info = rti.solve(x, r, u_prev=up)
        t_rti.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        U2, i2 = ip.solve(x, r, u_prev=up)
        t_ip.append(time.perf_counter() - t0)
        statuses[info.status] = statuses.get(info.status, 0) + 1
        steps.append(info.details["rti_steps"])
        if info.success and i2.success:
            p, _ = rti._parameters(x, r, up, None, None)
            X, J, _ = rti.evaluate(p, U)
            gaps.append(float(np.max(np.abs(X - info.predicted))))
            ratio.append(J / ip.evaluate(p, U2)[1])
    ratio_a = np.array(ratio)
    return {"starts": n, "seed": seed, "Hp": Hp, "statuses": statuses,
            "rti_steps_median": float(np.median(steps)), "rti_steps_p90": float(np.percentile(steps, 90)),
            "max_state_rollout_gap_m": float(max(gaps)) if gaps else None,
            "true_cost_ratio_rti_over_ipopt": {"min": float(ratio_a.min()), "median": float(np.median(ratio_a)),
                                               "max": float(ratio_a.max()), "above_1.05": int(np.sum(ratio_a > 1.05))},
            "median_wall_ms": {"rti": float(np.median(t_rti) * 1e3),
                               "ipopt": float(np.median(t_ip) * 1e3)}}  # fmt: skip


#: Pose jumps ``(dx, dy, dtheta)`` of :func:`pose_jumps`, applied at step 80 (on the circle).
JUMPS = ((0.0, 0.8, np.pi / 2), (0.0, 0.0, np.pi), (1.5, -1.5, 2.5))


def _jump_loop(method: str, steps: int, at: int, jump: np.ndarray) -> dict[str, Any]:
    """One tracking loop of :func:`run` with ``jump`` added to the pose at step ``at``; errors, costs, statuses."""
    ref = line_circle_pose(30.0)
    refs = np.array([ref(k * T) for k in range(steps + HP + 2)])
    c = UnicycleNMPC(T=T, Hp=HP, dv_bounds=0.1, domega_bounds=0.4, method=method)
    x, u_prev, sol = np.array([-2.0, -2.0, 0.0]), np.zeros(2), None
    err, cost, first, its, fb, failed = [], 0.0, None, [], 0, 0
    s = c.settings
    for k in range(steps):
        if k == at:
            x = x + jump
        window = refs[k + 1 : k + 1 + HP].copy()
        window[:, 2] -= 2 * np.pi * np.round((window[0, 2] - x[2]) / (2 * np.pi))
        warm = c.shift(sol, x) if sol is not None else None
        ur = input_reference(c, x, window)
        U, info = c.solve(x, window, u_prev=u_prev, u_ref=ur, warm_start=warm)
        u = U[0] if info.success else np.clip(u_prev, s.u_lower, s.u_upper)
        failed += not info.success
        if k == at and "first_step_norm" in info.details:
            first = info.details["first_step_norm"]
        if k >= at and "rti_steps" in info.details:
            its.append(info.details["rti_steps"])
            fb += info.details["fallback"] == "ipopt"
        e = x - window[0]
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
        cost += float(e @ s.Q @ e + (u - ur[0]) @ s.R @ (u - ur[0]) + (u - u_prev) @ s.S @ (u - u_prev))
        sol = info.solution if info.success else warm
        u_prev = u
        x = exact_step(x, u, T)
        err.append(float(np.linalg.norm(x[:2] - refs[k + 1, :2])))
    e = np.array(err)
    return {"error_after_1_2_4_s_m": [float(e[at + 9]), float(e[at + 19]), float(e[at + 39])], "cost": cost,
            "failed": failed, "first_step_norm": first, "median_qps_after": float(np.median(its)) if its else None,
            "max_qps_after": int(max(its)) if its else None, "fallbacks_after": fb}  # fmt: skip


def pose_jumps(steps: int = 160, at: int = 80) -> list[dict[str, Any]]:
    """Run the tracking loop with each pose jump of :data:`JUMPS` at step ``at``, RTI and IPOPT side by side."""
    out = []
    for jump in tqdm(JUMPS, desc="pose jumps", unit="jump"):
        r = {m: _jump_loop(m, steps, at, np.array(jump)) for m in ("rti", "ipopt")}
        out.append({"jump": list(jump), "rti": r["rti"], "ipopt": r["ipopt"],
                    "cost_rti_over_ipopt": r["rti"]["cost"] / r["ipopt"]["cost"]})  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table and optionally write JSON (results, parameters, versions, load)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=200, help="closed-loop steps per method (default 200)")
    p.add_argument("--out", type=Path, default=None, help="JSON file to write (refuses to overwrite)")
    p.add_argument("--methods", default="rti,ipopt,rti", help="comma-separated run order (default rti,ipopt,rti)")
    p.add_argument("--repeat", type=int, default=1, help="repeat the run order this many times (default 1)")
    p.add_argument("--cold", type=int, default=0, help="also solve this many random cold starts (RTI and IPOPT)")
    p.add_argument("--jumps", action="store_true", help="also run the pose-jump loops (RTI and IPOPT)")
    args = p.parse_args(argv)
    if args.steps < 2:
        p.error("--steps must be at least 2")
    if args.out is not None and args.out.exists():
        p.error(f"{args.out} exists; choose another --out")
    order = [m.strip() for m in args.methods.split(",") if m.strip()] * args.repeat
    if not order or any(m not in ("rti", "ipopt") for m in order):
        p.error(f"--methods takes rti and ipopt, got {args.methods!r}")
    loadavg = Path("/proc/loadavg")
    load_before = loadavg.read_text().split()[:3] if loadavg.exists() else None
    runs = [run(m, args.steps) for m in order]
    load = loadavg.read_text().split()[:3] if loadavg.exists() else None
    for r in runs:
        print(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))
    print(f"load average before {load_before}, after {load}")
    med = {m: min(r["median_wall_ms"] for r in runs if r["method"] == m) for m in set(order)}
    ratio = med["ipopt"] / med["rti"] if len(med) == 2 else None
    if ratio is not None:
        print(f"median wall time per step, ipopt / rti: {ratio:.1f}x")
    cold = cold_starts(args.cold) if args.cold > 0 else None
    if cold is not None:
        print("cold starts:", json.dumps(cold))
    jumps = pose_jumps() if args.jumps else None
    if jumps is not None:
        for j in jumps:
            print("pose jump:", json.dumps(to_jsonable(j)))
    if args.out is not None:
        meta = {"Hp": HP, "T": T, "steps": args.steps, "runs": runs, "ratio_ipopt_to_rti": ratio, "cold_starts": cold,
                "pose_jumps": jumps,
                "loadavg_before": load_before, "loadavg": load, "versions": versions()}  # fmt: skip
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(to_jsonable(meta), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
