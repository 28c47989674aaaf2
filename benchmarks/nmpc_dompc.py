"""dmpc's unicycle NMPC (IPOPT and RTI modes) against do-mpc on the identical NLP, side by side in one process.

The problem is the tracking NMPC of :class:`dmpc.controllers.nmpc.UnicycleNMPC` with ``Hp = 20`` on the
line-plus-circle path of thesis 5.4.1 (``LINE_CIRCLE_PARAMS`` of ``dmpc/scenarios/nmpc_unicycle.py``: start
``(-2, -2, 0)``, 0.3 m/s, radius 1 m, 6 s of line) with the bounds of that scenario (``|v| <= 0.8 m/s``,
``|omega| <= 2 rad/s``, ``|dv| <= 0.1 m/s`` and ``|domega| <= 0.4 rad/s`` per step).  do-mpc gets the same
NLP, term by term:

* dynamics: a ``discrete`` do-mpc model whose right-hand side is dmpc's own CasADi RK4 step
  (:func:`~dmpc.plants.kinematics.casadi_rk4`, same substeps), multiple shooting in both;
* cost: ``lterm = |x - r_k|_Q^2 + |u - u_ref,k|_R^2 + |u - u_{k-1}|_S^2`` and ``mterm = |x - r_Hp|_Qf^2``
  with the references as time-varying parameters; the stage-0 reference is the measured pose, so the
  constant ``|x_0 - r_0|_Q^2`` is zero and the objective values are equal too;
* rate bounds: do-mpc has none on ``u_k - u_{k-1}``, so the model carries the previous input as two extra
  states (``u_last``, next value ``u``; its initial value is ``u(k-1)``) and the bounds are hard
  ``set_nl_cons`` rows; the weight ``S`` is written in the ``lterm`` on the same difference (do-mpc's own
  ``rterm`` is left at zero);
* IPOPT options: the ones dmpc uses (``print_level 0``, ``tol 1e-6``, acceptable tolerance and
  iterations, ``max_iter``, MUMPS), warm-started with the same ``warm_start_*`` options; do-mpc keeps its
  default warm start (the previous primal-dual solution, not shifted).

The three controllers run interleaved step by step, each in its own closed loop on the exact unicycle
(inputs held over ``T``), so all three see the same machine load.  Timed per step, with every piece of
Python the loop runs: dmpc = ``shift`` + ``input_reference`` + ``solve`` (the chain of
``dmpc.controllers.nmpc.team.decide``); do-mpc = ``input_reference`` + filling the time-varying parameters +
``make_step``.  The solver-internal time is reported separately: CasADi's ``t_wall_total`` of the IPOPT
call (IPOPT with its function evaluations) for dmpc-IPOPT and do-mpc, and the DAQP call plus the
linearisation call for RTI.

Usage::

    python benchmarks/nmpc_dompc.py                           # 200 steps, prints the table
    python benchmarks/nmpc_dompc.py --steps 200 --out docs/benchmarks/nmpc
"""

from __future__ import annotations

import argparse
import csv
import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from dmpc import UnicycleNMPC
from dmpc.controllers.nmpc.controller import _IPOPT_DEFAULTS, _IPOPT_WARM, _NLPSOL_KEYS
from dmpc.controllers.nmpc.team import input_reference
from dmpc.io import to_jsonable, versions
from dmpc.plants.kinematics import casadi_rk4, exact_step
from dmpc.scenarios.nmpc_unicycle import LINE_CIRCLE_PARAMS, line_circle_pose

HP, T = 20, 0.1
#: The bounds of the line-plus-circle scenario (``_nmpc_params`` of ``dmpc/scenarios/nmpc_unicycle.py``).
BOUNDS = {"v_bounds": 0.8, "omega_bounds": 2.0, "dv_bounds": 0.1, "domega_bounds": 0.4}
#: The path and the start (defaults of ``LINE_CIRCLE_PARAMS``).
PATH = {p.name: p.default for p in LINE_CIRCLE_PARAMS}
#: IPOPT's linear solver, named explicitly for both (it is IPOPT's default in CasADi and do-mpc's).
LINEAR_SOLVER = "mumps"
METHODS = ("dmpc-rti", "dmpc-ipopt", "do-mpc")


def import_dompc() -> Any:
    """Import do-mpc with its optional-feature warnings (PyTorch, ONNX, OPC UA) silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc

    return do_mpc


def controller(method: str, tol: float | None = None) -> UnicycleNMPC:
    """Return the dmpc controller of the benchmark (``method`` "ipopt" or "rti"; ``tol``: IPOPT tolerance)."""
    opts: dict[str, Any] = {"linear_solver": LINEAR_SOLVER, "record_time": True}  # record_time: stats() has t_wall
    if tol is not None:
        opts.update(tol=tol, acceptable_tol=tol, max_iter=1000)
    return UnicycleNMPC(T=T, Hp=HP, method=method, solver_options=opts, **BOUNDS)


def ipopt_options(ctrl: UnicycleNMPC) -> dict[str, Any]:
    """Return the ``nlpsol`` options dmpc's warm-started solver uses (defaults, user options, warm start)."""
    opts = dict(_IPOPT_DEFAULTS)
    for key, val in ctrl.settings.solver_options.items():
        opts[key if key in _NLPSOL_KEYS or key.startswith("ipopt.") else f"ipopt.{key}"] = val
    opts.update(_IPOPT_WARM)
    return opts


class DoMPCTracker:
    """do-mpc's MPC of the same NLP as ``ctrl`` (see the module docstring).

    Parameters
    ----------
    ctrl : UnicycleNMPC
        The dmpc controller whose settings (horizon, RK4 substeps, weights, bounds) are copied.
    nlpsol_opts : dict
        Options of do-mpc's ``nlpsol`` call.
    """

    def __init__(self, ctrl: UnicycleNMPC, nlpsol_opts: dict[str, Any]):
        with warnings.catch_warnings():  # do-mpc's notices (rterm left at zero, numpy on casadi values)
            warnings.simplefilter("ignore")
            self._build(ctrl, nlpsol_opts)
        self._started = False

    def _build(self, ctrl: UnicycleNMPC, nlpsol_opts: dict[str, Any]) -> None:
        import casadi as ca

        do_mpc = import_dompc()
        s = ctrl.settings
        if s.collision_radius is not None or s.consistency > 0 or s.shooting != "multiple":
            raise ValueError("only the tracking NLP (multiple shooting, no avoidance, no consistency) is mirrored")
        self.Hp = s.Hp
        model = do_mpc.model.Model("discrete", "SX")
        pose = model.set_variable("_x", "pose", shape=(3, 1))
        u_last = model.set_variable("_x", "u_last", shape=(2, 1))
        u = model.set_variable("_u", "u", shape=(2, 1))
        r = model.set_variable("_tvp", "r", shape=(3, 1))
        ur = model.set_variable("_tvp", "u_ref", shape=(2, 1))
        model.set_rhs("pose", casadi_rk4(s.T, s.substeps)(pose, u))
        model.set_rhs("u_last", u)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = s.Hp
        mpc.settings.t_step = s.T
        mpc.settings.n_robust = 0
        mpc.settings.nlpsol_opts = dict(nlpsol_opts)
        e, du, dd = pose - r, u - ur, u - u_last
        Q, R, Qf, S = (ca.DM(w) for w in (s.Q, s.R, s.Qf, s.S))
        lterm = ca.bilin(Q, e, e) + ca.bilin(R, du, du) + ca.bilin(S, dd, dd)
        mterm = ca.bilin(Qf, e, e)
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.bounds["lower", "_u", "u"] = s.u_lower
        mpc.bounds["upper", "_u", "u"] = s.u_upper
        if s.rate_bounded:
            mpc.set_nl_cons("du_upper", dd, ub=s.du_upper)
            mpc.set_nl_cons("du_lower", -dd, ub=-s.du_lower)
        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t_now: self._tvp)
        mpc.setup()
        self.mpc = mpc
        # The template is (Hp + 1) blocks (r (3), u_ref (2)): written as one vector (41 structured
        # assignments per step would cost a third of do-mpc's step). The layout is checked once.
        self._buf = np.zeros((s.Hp + 1, 5))
        self._fast = self._tvp.cat.shape[0] == self._buf.size
        if self._fast:
            probe = np.arange(self._buf.size, dtype=float).reshape(self._buf.shape)
            self._tvp.master = ca.DM(probe.reshape(-1, 1))
            got = [np.asarray(self._tvp["_tvp", k, n]).reshape(-1) for k in (0, s.Hp) for n in ("r", "u_ref")]
            want = [probe[0, :3], probe[0, 3:], probe[s.Hp, :3], probe[s.Hp, 3:]]
            self._fast = all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
        self._DM = ca.DM

    def set_problem(self, x: np.ndarray, reference: np.ndarray, u_ref: np.ndarray | None) -> None:
        """Write the references: stage 0 the pose ``x`` (3,), stages 1..Hp ``reference`` (Hp, 3); ``u_ref`` (Hp, 2)."""
        if self._fast:
            buf = self._buf
            buf[0, :3] = x
            buf[1:, :3] = reference
            buf[:-1, 3:] = 0.0 if u_ref is None else u_ref
            self._tvp.master = self._DM(buf.reshape(-1, 1))
            return
        tvp = self._tvp
        tvp["_tvp", 0, "r"] = x
        for k in range(self.Hp):
            tvp["_tvp", k + 1, "r"] = reference[k]
            tvp["_tvp", k, "u_ref"] = np.zeros(2) if u_ref is None else u_ref[k]
        tvp["_tvp", self.Hp, "u_ref"] = np.zeros(2)

    def step(self, x: np.ndarray, u_prev: np.ndarray, reference: np.ndarray, u_ref: np.ndarray | None) -> np.ndarray:
        """Return the first input (2,) of the NLP from pose ``x`` after the input ``u_prev`` (``make_step``)."""
        x_aug = np.concatenate([x, u_prev])
        self.set_problem(x, reference, u_ref)
        if not self._started:  # cold start as dmpc's: the pose held, zero inputs
            self.mpc.x0 = x_aug
            self.mpc.u0 = np.zeros(2)
            self.mpc.set_initial_guess()
            self._started = True
        return np.asarray(self.mpc.make_step(x_aug)).reshape(-1)

    def plan(self) -> np.ndarray:
        """Return the optimal inputs (Hp, 2) of the last ``make_step``."""
        return np.array([np.asarray(self.mpc.opt_x_num["_u", k, 0]).reshape(-1) for k in range(self.Hp)])

    @property
    def stats(self) -> dict[str, Any]:
        """IPOPT statistics of the last call (CasADi ``stats()``)."""
        return self.mpc.solver_stats


def fixed_problem(ctrl: UnicycleNMPC) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return one fixed problem: pose (3,), previous input (2,), reference (Hp, 3) and feedforward (Hp, 2).

    The robot is 0.3 m off the path's line segment and turned by 0.4 rad, moving at 0.2 m/s, with the rate
    bounds binding on the first inputs.  ``ctrl`` gives the feedforward (:func:`input_reference`).
    """
    ref = line_circle_pose(2.0, PATH["v_ref"], PATH["radius"], PATH["t_line"])  # defined up to t = 7 s
    window = np.array([ref(4.5 + k * T) for k in range(1, HP + 1)])
    x = ref(4.5) + np.array([-0.1, 0.3, -0.4])
    u_prev = np.array([0.2, 0.0])
    return x, u_prev, window, input_reference(ctrl, x, window)


def solve_fixed(tol: float = 1e-10) -> dict[str, Any]:
    """Solve :func:`fixed_problem` with dmpc (IPOPT) and do-mpc from the same cold start to ``tol``.

    Returns
    -------
    dict
        ``"dmpc"`` and ``"do-mpc"``: optimal inputs (Hp, 2); ``"dmpc_status"``, ``"dompc_status"``: IPOPT
        return statuses; ``"u_ref"`` (Hp, 2) and ``"u_prev"`` (2,): the problem's feedforward and previous input.
    """
    ctrl = controller("ipopt", tol=tol)
    x, u_prev, window, u_ref = fixed_problem(ctrl)
    U, info = ctrl.solve(x, window, u_prev=u_prev, u_ref=u_ref)
    opts = dict(_IPOPT_DEFAULTS)
    opts.update({"ipopt.tol": tol, "ipopt.acceptable_tol": tol, "ipopt.max_iter": 1000,
                 "ipopt.linear_solver": LINEAR_SOLVER, "record_time": True})  # fmt: skip
    dm = DoMPCTracker(ctrl, opts)
    dm.step(x, u_prev, window, u_ref)
    return {"dmpc": U, "do-mpc": dm.plan(), "dmpc_status": info.status,
            "dompc_status": str(dm.stats.get("return_status")), "u_ref": u_ref, "u_prev": u_prev}  # fmt: skip


def circle_pose(v: float = 0.3, radius: float = 1.0) -> Any:
    """Return the pose ``t -> (x, y, theta)`` of a circle of ``radius`` (m) about the origin at ``v`` (m/s).

    Counter-clockwise from ``(radius, 0)``, heading ``pi/2 + v t / radius`` (not wrapped).
    """
    w = v / radius

    def pose(t: float) -> np.ndarray:
        return np.array([radius * np.cos(w * t), radius * np.sin(w * t), np.pi / 2 + w * t])

    return pose


#: The closed loops of the side-by-side suite: the line-plus-circle path of thesis 5.4.1 from its start, and a
#: rate-limited circle from cold, far starts (2-3.5 m away, turned away from the path, or at its centre).
SUITE = (
    ("line-circle", "line_circle", (-2.0, -2.0, 0.0)),
    ("circle-far-1", "circle", (-2.5, 2.0, -2.5)),
    ("circle-far-2", "circle", (2.5, -2.0, 1.0)),
    ("circle-centre", "circle", (0.0, 0.0, np.pi)),
    ("circle-far-3", "circle", (2.0, 2.0, -np.pi / 2)),
    ("circle-far-4", "circle", (-1.5, -2.5, 0.5)),
)


def references(kind: str, steps: int) -> np.ndarray:
    """Return the reference poses at ``t = kT``, ``k = 0..steps+HP+1`` (N, 3) of a ``SUITE`` path."""
    if kind == "line_circle":
        ref = line_circle_pose(steps * T + 1.0, PATH["v_ref"], PATH["radius"], PATH["t_line"])
    else:
        ref = circle_pose(PATH["v_ref"], PATH["radius"])
    return np.array([ref(k * T) for k in range(steps + HP + 2)])


def stage_cost(ctrl: UnicycleNMPC, x: np.ndarray, r: np.ndarray, u: np.ndarray, u_ref: np.ndarray,
               u_prev: np.ndarray) -> float:  # fmt: skip
    """Return the NLP's stage cost on the realised loop (heading error wrapped).

    ``|x - r|_Q^2 + |u - u_ref|_R^2 + |u - u_prev|_S^2``.
    """
    s = ctrl.settings
    e = np.asarray(x, dtype=float) - r
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    du, dd = u - u_ref, u - u_prev
    return float(e @ s.Q @ e + du @ s.R @ du + dd @ s.S @ dd)


def run(steps: int, refs: np.ndarray | None = None, x0: Any = None,
        align: bool = False) -> tuple[list[dict[str, Any]], dict[str, Any]]:  # fmt: skip
    """Run the three closed loops interleaved for ``steps`` steps; return the per-step rows and the summary.

    ``refs`` (steps + HP + 2, 3): reference poses (default: the line-plus-circle path); ``x0``: the start
    (default its start); ``align``: shift each window's headings by a multiple of ``2 pi`` next to the
    robot's (for starts turned away from the path).  A failed solve applies the previous input (clipped)
    and is counted, never stops the run; a fallback of RTI to IPOPT is counted too.
    """
    if refs is None:
        refs = references("line_circle", steps)
    rti, ipopt = controller("rti"), controller("ipopt")
    dm = DoMPCTracker(ipopt, ipopt_options(ipopt))
    x0 = np.asarray(PATH["pose0"] if x0 is None else x0, dtype=float)
    state = {m: {"x": x0.copy(), "u_prev": np.zeros(2), "sol": None} for m in METHODS}
    rows: list[dict[str, Any]] = []
    for k in range(steps):
        for m in METHODS:
            st = state[m]
            x, u_prev = st["x"], st["u_prev"]
            window = refs[k + 1 : k + 1 + HP].copy()
            if align:
                window[:, 2] -= 2 * np.pi * np.round((window[0, 2] - x[2]) / (2 * np.pi))
            iters: int
            fallback = False
            if m == "do-mpc":
                t0 = time.perf_counter()
                ur = input_reference(ipopt, x, window)
                u = dm.step(x, u_prev, window, ur)
                wall = time.perf_counter() - t0
                stats = dm.stats
                inner, iters, ok = float(stats["t_wall_total"]), int(stats["iter_count"]), bool(stats["success"])
            else:
                c = rti if m == "dmpc-rti" else ipopt
                t0 = time.perf_counter()
                warm = c.shift(st["sol"], x) if st["sol"] is not None else None
                ur = input_reference(c, x, window)
                U, info = c.solve(x, window, u_prev=u_prev, u_ref=ur, warm_start=warm)
                wall = time.perf_counter() - t0
                if m == "dmpc-rti":
                    inner = info.details["qp_wall"] + info.details["lin_time"] + info.details.get("ipopt_time", 0.0)
                    fallback = info.details.get("fallback") == "ipopt"
                else:
                    inner = float((c._warm if info.warm else c._cold).stats()["t_wall_total"])
                iters, ok, u = info.iterations, info.success, U[0]
                st["sol"] = info.solution if ok else warm
            if not ok:
                u = np.clip(u_prev, rti.settings.u_lower, rti.settings.u_upper)
            cost = stage_cost(rti, x, refs[k], u, ur[0], u_prev)
            st["u_prev"] = u
            st["x"] = exact_step(x, u, T)
            err = float(np.linalg.norm(st["x"][:2] - refs[k + 1, :2]))
            rows.append({"step": k, "method": m, "wall_s": wall, "solver_s": inner, "iterations": iters,
                         "v": float(u[0]), "omega": float(u[1]), "tracking_error_m": err, "stage_cost": cost,
                         "failed": not ok, "fallback": fallback})  # fmt: skip
    summary: dict[str, Any] = {}
    for m in METHODS:
        r = [row for row in rows if row["method"] == m and row["step"] > 0]  # step 0 is a cold start
        wall = np.array([row["wall_s"] for row in r])
        inner = np.array([row["solver_s"] for row in r])
        mine = [row for row in rows if row["method"] == m]
        err = np.array([row["tracking_error_m"] for row in mine])
        summary[m] = {
            "median_wall_ms": float(np.median(wall) * 1e3),
            "p95_wall_ms": float(np.percentile(wall, 95) * 1e3),
            "median_solver_ms": float(np.median(inner) * 1e3),
            "p95_solver_ms": float(np.percentile(inner, 95) * 1e3),
            "median_python_ms": float(np.median(wall - inner) * 1e3),
            "median_iterations": float(np.median([row["iterations"] for row in r])),
            "sum_sq_error_m2": float(np.sum(err**2)),
            "final_error_m": float(err[-1]),
            "closed_loop_cost": float(sum(row["stage_cost"] for row in mine)),
            "failures": int(sum(row["failed"] for row in mine)),
            "fallbacks": int(sum(row["fallback"] for row in mine)),
            "cold_step_ms": float(mine[0]["wall_s"] * 1e3),
        }
    return rows, summary


def ratios(summary: dict[str, Any]) -> dict[str, float]:
    """Return the ratios of the targets (median wall time per step; closed-loop costs of RTI to IPOPT)."""
    d = summary["do-mpc"]["median_wall_ms"]
    ip = summary["dmpc-ipopt"]
    return {
        "rti_over_dompc": summary["dmpc-rti"]["median_wall_ms"] / d,
        "ipopt_over_dompc": ip["median_wall_ms"] / d,
        "rti_cost_over_ipopt": summary["dmpc-rti"]["closed_loop_cost"] / ip["closed_loop_cost"],
        "dompc_cost_over_ipopt": summary["do-mpc"]["closed_loop_cost"] / ip["closed_loop_cost"],
        "rti_sq_error_over_ipopt": summary["dmpc-rti"]["sum_sq_error_m2"] / ip["sum_sq_error_m2"],
    }


def reference_dot_us(n: int = 2000) -> float:
    """Return the median wall time (us) of ``np.dot`` of a 7x20 and a 20x7 matrix (a gauge of the machine's load)."""
    a, b = np.ones((7, 20)), np.ones((20, 7))
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        np.dot(a, b)
        out.append(time.perf_counter() - t0)
    return float(np.median(out) * 1e6)


def _load() -> list[str] | None:
    path = Path("/proc/loadavg")
    return path.read_text().split()[:3] if path.exists() else None


def main(argv: list[str] | None = None) -> int:
    """Run the check of the identical NLPs and the closed loops; print the table, optionally write the files."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=200, help="closed-loop steps per controller (default 200)")
    p.add_argument("--out", type=Path, default=None, help="directory for dompc_*.csv / dompc_meta.json")
    p.add_argument("--force", action="store_true", help="overwrite existing files in --out")
    p.add_argument("--suite", action="store_true",
                   help="also run the SUITE of closed loops (rate-limited circle from cold, far starts)")  # fmt: skip
    p.add_argument("--suite-steps", type=int, default=150, help="steps of each suite loop (default 150)")
    args = p.parse_args(argv)
    if args.steps < 2 or args.suite_steps < 2:
        p.error("--steps and --suite-steps must be at least 2")
    files = None
    if args.out is not None:
        names = ["dompc_summary.csv", "dompc_steps.csv", "dompc_meta.json"]
        names += ["dompc_suite.csv"] if args.suite else []
        files = {n: args.out / n for n in names}
        if not args.force and any(f.exists() for f in files.values()):
            p.error(f"files exist in {args.out}; pass --force to overwrite")
    fixed = solve_fixed()
    diff = float(np.max(np.abs(fixed["dmpc"] - fixed["do-mpc"])))
    print(f"identical NLP check: max |U_dmpc - U_do-mpc| = {diff:.2e} (tol 1e-10)")
    load_before, dot_before = _load(), reference_dot_us()
    rows, summary = run(args.steps)
    load_after, dot_after = _load(), reference_dot_us()
    print(f"load average before {load_before}, after {load_after}")
    print(f"np.dot 7x20 @ 20x7 before / after: {dot_before:.1f} / {dot_after:.1f} us")
    for m, s in summary.items():
        print(f"{m:11s} " + ", ".join(f"{k} {v:.4g}" for k, v in s.items()))
    rat = ratios(summary)
    print(", ".join(f"{k} {v:.3f}" for k, v in rat.items()))
    suite: list[dict[str, Any]] = []
    if args.suite:
        from tqdm.auto import tqdm

        for entry in tqdm(SUITE, desc="suite", unit="loop"):
            name, kind, x0 = entry
            _, sm = run(args.suite_steps, references(kind, args.suite_steps), x0, align=kind == "circle")
            for m, row in sm.items():
                suite.append({"scenario": name, "method": m, **row,
                              "cost_over_ipopt": row["closed_loop_cost"] / sm["dmpc-ipopt"]["closed_loop_cost"],
                              "wall_over_dompc": row["median_wall_ms"] / sm["do-mpc"]["median_wall_ms"]})  # fmt: skip
        keys = ("closed_loop_cost", "cost_over_ipopt", "median_wall_ms", "wall_over_dompc", "cold_step_ms", "failures",
                "fallbacks")  # fmt: skip
        for row in suite:
            print(f"{row['scenario']:14s} {row['method']:11s} " + ", ".join(f"{k} {row[k]:.4g}" for k in keys))
        rti_rows = [r for r in suite if r["method"] == "dmpc-rti"]
        print(f"suite: RTI/IPOPT closed-loop cost max {max(r['cost_over_ipopt'] for r in rti_rows):.4f}, "
              f"RTI/do-mpc median step time max {max(r['wall_over_dompc'] for r in rti_rows):.4f}")  # fmt: skip
    if files is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with files["dompc_summary.csv"].open("w", newline="") as fh:
            w = csv.writer(fh)
            keys = list(next(iter(summary.values())))
            w.writerow(["method", *keys])
            for m, s in summary.items():
                w.writerow([m, *(f"{s[k]:.6g}" for k in keys)])
        with files["dompc_steps.csv"].open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            for row in rows:
                w.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
        if suite:
            with files["dompc_suite.csv"].open("w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(suite[0]))
                w.writeheader()
                for row in suite:
                    w.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
        meta = {
            "benchmark": "benchmarks/nmpc_dompc.py",
            "problem": {"Hp": HP, "T": T, "substeps": 1, **BOUNDS, **PATH, "shooting": "multiple",
                        "Q": "diag(10, 10, 1)", "Qf": "5 Q", "R": "diag(0.5, 0.1)", "S": "diag(0.5, 1.0)"},
            "ipopt_options": ipopt_options(controller("ipopt")),
            "steps": args.steps,
            "timed": {"dmpc": "shift + input_reference + solve", "do-mpc": "input_reference + tvp + make_step",
                      "solver": "CasADi t_wall_total of the IPOPT call; RTI: DAQP call + linearisation call"},
            "seed": None,
            "deterministic": "no random numbers are drawn",
            "identical_nlp_max_abs_input_difference": diff,
            "identical_nlp_statuses": [str(fixed["dmpc_status"]), str(fixed["dompc_status"])],
            "summary": summary,
            "ratios": rat,
            "suite": {"loops": [{"scenario": n, "path": k, "x0": list(x)} for n, k, x in SUITE],
                      "steps": args.suite_steps, "rows": suite} if suite else None,
            "closed_loop_cost": "sum over the steps of |x - r|_Q^2 + |u - u_ref|_R^2 + |u - u_prev|_S^2 "
                                "(heading error wrapped), the NLP's stage cost on the realised loop",
            "loadavg_before": load_before,
            "loadavg_after": load_after,
            "reference_dot_us_before_after": [dot_before, dot_after],
            "cpu_count": __import__("os").cpu_count(),
            "versions": {**versions(), "do-mpc": import_dompc().__version__},
        }  # fmt: skip
        files["dompc_meta.json"].write_text(json.dumps(to_jsonable(meta), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
