"""Fixed-time protocol versus leader-follower DMPC on one leader-follower task.

The task is the thesis's chapter 5.2.2 single-integrator consensus (Minilab
robots moving along x): six followers on the Fig. 2.2 stand-in graph (SPEC
section 6: edges 1-2, 2-3, 3-4, 4-5, 5-6, 6-1, 2-5; leader pinned to 2 and
5), initial positions ``(3, 2, 1, -1, -2, -3)`` m, a leader starting at 0 and
moving at ``u0 = 0.2`` m/s, and an unknown matched disturbance
``d_i(t) = 0.1 sin(t + i)`` m/s.  Both controllers get the same information:
followers hear their neighbours' states and the pinned followers the
leader's *current* state (no preview of its motion).

Methods
-------
* ``fixed-time``: observer (2.7) + controller (2.17) with the thesis's 5.2.2
  gains (``alpha = beta = 1``, ``a_i = 1``, ``T_o = 5 s``), continuous time,
  and sampled at 10 Hz with the explicit (thesis Algorithm 2) and the implicit
  (Acary-Brogliato) discretisation: every follower an agent of
  :mod:`dmpc.fixedtime.agents` in :func:`dmpc.simulate`, recorded at the
  samples; the implicit law with the protocol's default 3 exchange rounds per
  sample (Jacobi sweeps of its implicit observer step) and with one exchange
  per sample (``rounds=1``, what the DMPC agents and the thesis's robots do);
* ``dmpc``: the leader-follower DMPC (``Q = R = 1``, ``Hp = 10``, ``Hu = 3``,
  T = 0.1 s), exchanging states (thesis reference (3.14)) or predicted
  trajectories; and, with more information than the fixed-time protocol
  gets, with a preview of the leader's planned motion, without and with the
  agents' disturbance estimate.

Each is run unconstrained and with the Minilab's velocity cap
``|u| <= 0.8`` m/s (thesis 5.4).  Outputs: ``comparison.csv``,
``comparison.json`` (parameters, versions), ``fixedtime_vs_dmpc.png``.

Usage::

    python experiments/fixedtime_vs_dmpc.py [--out DIR] [--t-final 20] [--quick] [--disturbance 0.1]
"""

from __future__ import annotations

import copy
import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from tqdm.auto import tqdm

import dmpc
from dmpc import fixedtime as ft
from dmpc import graphs, models
from dmpc.experiment_cli import experiment_parser
from dmpc.io import to_jsonable, versions
from dmpc.metrics import settling_time

#: Parameters of the task (thesis 5.2.2, plus a bounded disturbance).
TASK: dict[str, Any] = {
    "x0": [3.0, 2.0, 1.0, -1.0, -2.0, -3.0],
    "leader_x0": 0.0,
    "leader_speed": 0.2,
    "disturbance_amplitude": 0.1,
    "T": 0.1,
    "u_max": 0.8,
    "tol": 0.03,  # 1% of the initial largest tracking error (3 m)
    "tol_loose": 0.1,
}
FIXED_TIME_GAINS = {"alpha": 1.0, "beta": 1.0, "a": 1.0, "eps": np.pi / 5.0}
DMPC_SETTINGS = {"Hp": 10, "Hu": 3, "Q": 1.0, "R": 1.0}


def leader_input(t: float) -> np.ndarray:
    """Leader velocity ``u0(t)`` (m/s), shape (1,)."""
    return np.array([TASK["leader_speed"]])


def leader_position(t: float) -> np.ndarray:
    """Leader state ``x0(t)``, shape (1,)."""
    return np.array([TASK["leader_x0"] + TASK["leader_speed"] * t])


def disturbance(t: float, x: np.ndarray) -> np.ndarray:
    """Unknown matched disturbance ``d_i(t) = A sin(t + i)``, shape (N, 1)."""
    N = x.shape[0]
    return TASK["disturbance_amplitude"] * np.sin(t + np.arange(N))[:, None]


def saturated(protocol: ft.FixedTimeSystem, u_max: float) -> ft.FixedTimeSystem:
    """Return a copy of ``protocol`` whose control law is clipped to ``|u| <= u_max``."""
    base = type(protocol)

    class Saturated(base):  # type: ignore[misc, valid-type]
        def control(self, t, x, xhat, rows=slice(None)):
            return np.clip(base.control(self, t, x, xhat, rows), -u_max, u_max)

        def control_implicit(self, t, h, x, xhat_next, d, rows=slice(None)):
            return np.clip(base.control_implicit(self, t, h, x, xhat_next, d, rows), -u_max, u_max)

    clipped = copy.copy(protocol)
    clipped.__class__ = Saturated
    return clipped


def _metrics(t: np.ndarray, err: np.ndarray, u: np.ndarray, tol: float, bound: float) -> dict[str, float]:
    """Settling time, steady band, peak |u| and input energy from sampled trajectories.

    ``err`` (K,) is ``max_i |x_i - x_0|`` at the samples ``t`` (K,); ``u`` (K-1, N) the inputs, ``u[k]`` held
    on ``[t_k, t_{k+1})``.  Settling follows :func:`dmpc.metrics.settling_time`.
    """
    if not (np.all(np.isfinite(err)) and np.all(np.isfinite(u))):  # diverged
        nan = float("nan")
        return {"settling_time_s": float("inf"), "settling_time_loose_s": float("inf"), "settling_bound_s": bound,
                "steady_band": float("inf"), "peak_abs_u": nan, "input_energy": nan}  # fmt: skip
    energy = float(np.sum((u**2).sum(axis=1) * np.diff(t)))
    tail = t >= t[-1] - 5.0
    return {
        "settling_time_s": settling_time(t, err, tol),
        "settling_time_loose_s": settling_time(t, err, TASK["tol_loose"]),
        "settling_bound_s": bound,
        "steady_band": float(err[tail].max()),
        "peak_abs_u": float(np.abs(u).max()),
        "input_energy": energy,
    }


def run_fixed_time(
    t_final: float, mode: str, scheme: str, u_max: float | None, rounds: int | None = None
) -> dict[str, Any]:
    """Run the fixed-time protocol; ``mode`` is ``"continuous"`` or ``"10 Hz"``.

    ``rounds``: exchange rounds per sample of the 10 Hz agents (``None``: the protocol's default, 3 with the
    implicit scheme, 1 with the explicit one).
    """
    net = ft.LeaderFollowerNetwork(*graphs.thesis_fig22_followers())
    protocol = ft.SingleIntegratorProtocol(
        net, u0_max=TASK["leader_speed"], d_max=TASK["disturbance_amplitude"], **FIXED_TIME_GAINS
    )
    system = protocol if u_max is None else saturated(protocol, u_max)
    start = time.perf_counter()
    continuous = mode == "continuous"
    res = ft.simulate(
        system,
        np.array(TASK["x0"])[:, None],
        [TASK["leader_x0"]],
        t_final,
        leader_input=leader_input,
        disturbance=disturbance,
        sample_period=None if continuous else TASK["T"],  # 10 Hz: agents in dmpc.simulate, recorded at the samples
        scheme=scheme,
        rounds=rounds,
        record_dt=0.01 if continuous else None,
    )
    runtime = time.perf_counter() - start
    err = res.tracking_error().max(axis=1)
    if res.meta.get("diverged"):  # the estimates overflowed (the agents then hold a zero input): not a band
        err = np.full_like(err, np.nan)
    used = res.meta["rounds"]
    variant = f"{mode}, {scheme}"
    if scheme == "implicit" and used is not None:
        variant += ", one exchange" if used == 1 else f", {used} rounds"
    row = {"method": "fixed-time", "variant": variant, "saturated": u_max is not None}
    row |= _metrics(res.t, err, res.u[:, :, 0], TASK["tol"], protocol.settling_bound)
    row["runtime_s"] = runtime
    row["rounds"] = used
    return {"row": row, "t": res.t, "err": err, "u": res.u[:, :, 0]}


def run_dmpc(
    t_final: float, exchange: str, u_max: float | None, preview: bool = False, estimate: bool = False
) -> dict[str, Any]:
    """Run the leader-follower DMPC at 10 Hz on the same task.

    ``preview=True`` lets the pinned followers receive the leader's next ``Hp``
    positions (a planned leader), information the fixed-time protocol does not get;
    ``estimate=True`` turns on the agents' disturbance estimate.
    """
    adjacency, pinning = graphs.thesis_fig22_followers()
    mpc = dmpc.CondensedMPC(
        models.single_integrator(TASK["T"]),
        u_bounds=None if u_max is None else (-u_max, u_max),
        **DMPC_SETTINGS,
    )
    steps = round(t_final / TASK["T"])
    start = time.perf_counter()
    res = dmpc.simulate(
        mpc,
        adjacency,
        np.array(TASK["x0"])[:, None],
        steps,
        dmpc.TeamOptions(
            leader=leader_position,
            pinning=pinning,
            leader_preview=preview,
            weighted=True,
            exchange=exchange,
            disturbance=disturbance,
            estimate_disturbance=estimate,
            solver="osqp",
        ),
    )
    runtime = time.perf_counter() - start
    err = res.tracking_error()
    u = res.u[:, :, 0]  # (steps, N), held input
    variant = (
        f"10 Hz, {exchange} exchange" + (", leader preview" if preview else "") + (", d estimate" if estimate else "")
    )
    row = {"method": "dmpc", "variant": variant, "saturated": u_max is not None}
    row |= _metrics(res.t, err, u, TASK["tol"], float("nan"))
    row["runtime_s"] = runtime
    row["fallbacks"] = res.solver_failures()
    return {"row": row, "t": res.t, "err": err, "u": u}


def run_comparison(t_final: float = 20.0, quick: bool = False) -> list[dict[str, Any]]:
    """Run every method, unconstrained and saturated; return one record per run."""
    cases: list[tuple[str, tuple]] = []
    for u_max in (None, TASK["u_max"]):
        cases += [("ft", ("continuous", "implicit", u_max)), ("ft", ("10 Hz", "explicit", u_max))]
        if not quick:
            cases += [("ft", ("10 Hz", "implicit", u_max)), ("ft", ("10 Hz", "implicit", u_max, 1))]
        cases += [("dmpc", ("state", u_max))]
        if not quick:
            cases += [("dmpc", ("plan", u_max)), ("dmpc", ("plan", u_max, True)), ("dmpc", ("plan", u_max, True, True))]
    runs = []
    for kind, args in tqdm(cases, desc="fixed-time vs DMPC", disable=None):
        runs.append(run_fixed_time(t_final, *args) if kind == "ft" else run_dmpc(t_final, *args))
    return runs


def figure(runs: list[dict[str, Any]]) -> Figure:
    """Tracking error (log scale) and inputs of every run, unconstrained (left) and saturated (right)."""
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for col, sat in enumerate((False, True)):
        for run in (r for r in runs if r["row"]["saturated"] == sat):
            label = f"{run['row']['method']} ({run['row']['variant']})"
            axes[0, col].semilogy(run["t"], np.maximum(run["err"], 1e-8), label=label)
            axes[1, col].step(run["t"][:-1], np.abs(run["u"]).max(axis=1), where="post", label=label)
        axes[0, col].axhline(TASK["tol"], color="k", ls=":", lw=0.8)
        axes[0, col].set_title(("saturated |u| <= 0.8 m/s" if sat else "unconstrained") + ": max_i |x_i - x_0|")
        axes[1, col].set_title("max_i |u_i| (m/s)")
        axes[1, col].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Fixed-time protocol (2.7)+(2.17) vs leader-follower DMPC, thesis 5.2.2 task with disturbance")
    return fig


def save(runs: list[dict[str, Any]], out: Path, t_final: float) -> None:
    """Write ``comparison.csv``, ``comparison.json`` and the figure to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [r["row"] for r in runs]
    keys = list(dict.fromkeys(k for row in rows for k in row))
    with open(out / "comparison.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    meta = {"task": TASK, "fixed_time_gains": FIXED_TIME_GAINS, "dmpc": DMPC_SETTINGS, "t_final": t_final,
            "graph": "thesis Fig. 2.2 stand-in (SPEC 6)", "versions": versions(), "seed": None}  # fmt: skip
    (out / "comparison.json").write_text(json.dumps(to_jsonable(meta), indent=2))
    figure(runs).savefig(out / "fixedtime_vs_dmpc.png", dpi=120)


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Return the rows as a Markdown table."""
    head = (
        f"| method | variant | saturated | settling to {TASK['tol']} m (s) | to {TASK['tol_loose']} m (s) | bound (s) "
        "| steady band (m) | peak abs u (m/s) | energy |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sat = "yes" if r["saturated"] else "no"
        if not np.isfinite(r["steady_band"]):
            bound = f"{r['settling_bound_s']:.2f}"
            lines.append(
                f"| {r['method']} | {r['variant']} | {sat} | diverged | diverged | {bound} | diverged | - | - |"
            )
            continue
        lines.append(
            f"| {r['method']} | {r['variant']} | {'yes' if r['saturated'] else 'no'} | {r['settling_time_s']:.2f} | "
            f"{r['settling_time_loose_s']:.2f} | "
            f"{r['settling_bound_s']:.2f} | {r['steady_band']:.1e} | {r['peak_abs_u']:.3g} | {r['input_energy']:.3g} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = experiment_parser(__doc__, out="results/fixedtime_vs_dmpc", quick="fewer variants, for CI")
    parser.add_argument("--t-final", type=float, default=20.0)
    parser.add_argument("--disturbance", type=float, default=TASK["disturbance_amplitude"], help="amplitude (m/s)")
    args = parser.parse_args(argv)
    TASK["disturbance_amplitude"] = args.disturbance
    runs = run_comparison(args.t_final, args.quick)
    save(runs, args.out, args.t_final)
    print(markdown_table([r["row"] for r in runs]))
    print(f"tolerance {TASK['tol']} m; written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
