r"""Monte Carlo settling-time study of the fixed-time protocols (thesis ch. 2 claims).

For each protocol (single integrator with the 2.3.2 parameters, double integrator
with the 2.4.2 parameters and, when :class:`dmpc.fixedtime.UnicycleProtocol` is
available, the unicycle protocol with the 2.6.2 parameters), each magnitude scale
``s`` in {1e-3, 1e-1, 1e1, 1e3, 1e4} and each mode, ``--n`` random initial
conditions are drawn: every follower state *and* every observer estimate
uniformly in ``[-s, s]``.  Modes: continuous time (implicit scheme); 10 Hz
sampled data with the implicit discretisation and the protocol's default
exchange rounds per sample (``sampled-implicit``: 3 Jacobi sweeps for the linear
protocols, 30 for the unicycle); the same with one exchange per sample
(``sampled-implicit-one-exchange``, ``rounds=1``); and 10 Hz sampled data with
the explicit (forward-Euler) digital law of the thesis (``sampled-explicit``,
one exchange: more rounds change nothing there).  The sampled modes run every
follower as an agent of :mod:`dmpc.fixedtime.agents` in :func:`dmpc.simulate`
(recorded at the samples).  The measured settling time (last entry into the
tolerance band, :func:`dmpc.metrics.settling_time`) is compared with the bound;
the sampled linear protocols are also measured against their lag band
``Ts (u0_max max((I - J^r)^-1 1) + d_max)``, ``J = D^-1 A``, ``r`` the rounds
(``band_tol``).

The runs go to worker processes (``--workers``, default the CPU count) or to Dask
(``--dask local`` or ``--dask tcp://HOST:PORT``) through :func:`dmpc.studies.run`.

``--modes`` reruns a subset of the modes; with ``--merge`` the rows of the other
modes are read back from the existing ``montecarlo.csv`` in ``--out`` so that the
table still covers every mode (the continuous engine is unchanged by the
sampled-mode work, so its rows need not be recomputed).

Outputs in ``--out`` (default ``docs/fixedtime/``): ``montecarlo.csv`` (one row
per run), ``montecarlo_meta.json`` (parameters, versions, seed), ``montecarlo_table.md``,
``montecarlo.png``, ``chattering.csv`` (implicit vs explicit steady-state band).

Usage::

    python experiments/fixedtime_montecarlo.py            # full study (>= 100 ICs per cell)
    python experiments/fixedtime_montecarlo.py --quick    # a few ICs per cell
    python experiments/fixedtime_montecarlo.py --dask local --workers 2    # on a Dask LocalCluster
    python experiments/fixedtime_montecarlo.py --dask tcp://HOST:8786      # on a running Dask cluster
    python experiments/fixedtime_montecarlo.py --merge \
        --modes sampled-implicit,sampled-implicit-one-exchange,sampled-explicit
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmpc import studies
from dmpc.experiment_cli import experiment_parser
from dmpc.graphs import thesis_fig22_followers
from dmpc.io import to_jsonable, versions

SCALES = (1e-3, 1e-1, 1e1, 1e3, 1e4)
MODES = ("continuous", "sampled-implicit", "sampled-implicit-one-exchange", "sampled-explicit")
SAMPLE_PERIOD = 0.1  # Minilab: 10 Hz (thesis 5.4)
TOL = {"continuous": 1e-3, "sampled-implicit": 5e-2, "sampled-implicit-one-exchange": 5e-2, "sampled-explicit": 5e-2}
#: Exchange rounds per sample of each sampled mode (None: the protocol's default, ``exchange_rounds``; the
#: explicit law reads only the values of t_k, more rounds would change nothing).
ROUNDS = {"sampled-implicit": None, "sampled-implicit-one-exchange": 1, "sampled-explicit": 1}


def si_u0(t: float) -> np.ndarray:
    return np.array([0.1 * math.sin(t)])


def si_d(t: float, x: np.ndarray) -> np.ndarray:
    return np.full((x.shape[0], 1), 0.2 * math.sin(t))


def uni_u0(t: float) -> np.ndarray:
    return np.array([0.1 * math.sin(t), -0.5 * math.cos(0.5 * t)])


def uni_d(t: float, x: np.ndarray) -> np.ndarray:
    return np.column_stack([0.2 * np.sin(x[:, 0]), np.full(x.shape[0], 0.3 * math.exp(-t))])


@dataclass(frozen=True)
class Case:
    """One protocol with its thesis parameter set."""

    name: str
    n: int
    leader_x0: tuple[float, ...]
    params: dict[str, Any]


def _cases(with_unicycle: bool) -> list[Case]:
    cases = [
        Case("single-integrator (2.3.2)", 1, (3.0,), {"alpha": 0.5, "beta": 0.5, "a": 0.3, "eps": math.pi}),
        Case(
            "double-integrator (2.4.2)",
            2,
            (3.0, 2.0),
            {"alpha1": 20, "beta1": 20, "alpha2": 10, "beta2": 10, "a": 0.3, "eps": 4.18},
        ),
    ]
    if with_unicycle:
        cases.append(
            Case(
                "unicycle (2.6.2)",
                4,
                (3.0, 2.0, 2.0, 0.5),
                {"alpha1": 5.12, "beta1": 5.12, "alpha2": 2.56, "beta2": 2.56, "a": 0.3, "b": 0.8},
            )
        )
    return cases


def unicycle_available() -> bool:
    try:
        from dmpc.fixedtime import UnicycleProtocol  # noqa: F401
    except ImportError:
        return False
    return True


_PROTOCOLS: dict[str, Any] = {}


def build(case: Case) -> Any:
    """Construct (once per worker process) the protocol of ``case``."""
    if case.name in _PROTOCOLS:
        return _PROTOCOLS[case.name]
    from dmpc import fixedtime as ft

    net = ft.LeaderFollowerNetwork(*thesis_fig22_followers())
    p = case.params
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if case.n == 1:
            proto = ft.SingleIntegratorProtocol(net, p["alpha"], p["beta"], p["a"], p["eps"], u0_max=0.1, d_max=0.2)
        elif case.n == 2:
            proto = ft.DoubleIntegratorProtocol(
                net, p["alpha1"], p["beta1"], p["alpha2"], p["beta2"], p["a"], p["eps"], u0_max=0.1, d_max=0.2
            )
        else:
            proto = ft.UnicycleProtocol(
                net,
                p["alpha1"],
                p["beta1"],
                p["alpha2"],
                p["beta2"],
                p["a"],
                p["b"],
                rho=(10.0, 10.1, 10.0, 10.5),
                sigma=24.0,
                u0_max=(0.1, 0.5),
                d_max=(0.2, 0.3),
            )
    _PROTOCOLS[case.name] = proto
    return proto


def mode_rounds(case: Case, mode: str) -> int | None:
    """Exchange rounds per sample of ``mode`` (``None`` in continuous time)."""
    if mode == "continuous":
        return None
    return ROUNDS[mode] if ROUNDS[mode] is not None else int(build(case).exchange_rounds)


def band_tolerance(case: Case, mode: str) -> float:
    """Lag band of the sampled linear protocols: ``Ts (u0_max L_r + d_max)``, ``L_r = max((I - J^r)^-1 1)``.

    With ``r`` exchange rounds (Jacobi sweeps) per sample, near consensus the estimation errors obey
    ``e(k+1) = J^r e(k) + (leader's change over Ts)``, ``J = D^-1 A``: they lag a leader of speed (SI) or
    acceleration (DI, velocity channel) ``u0_max`` by at most ``Ts u0_max L_r`` (the fixed point,
    tests/fixedtime/test_agents.py), and the held input lets the disturbance act for one sample.  Continuous
    mode: the tolerance itself; unicycle: NaN (not derived).
    """
    if mode == "continuous":
        return TOL[mode]
    if case.n == 4:
        return float("nan")
    a, b = thesis_fig22_followers()
    J = np.linalg.matrix_power(a / (a.sum(axis=1) + b)[:, None], int(mode_rounds(case, mode) or 1))
    lag = float(np.linalg.solve(np.eye(a.shape[0]) - J, np.ones(a.shape[0])).max())
    return SAMPLE_PERIOD * (0.1 * lag + 0.2)


def run_one(task: tuple[Case, int, int, str, int, int]) -> dict[str, Any]:
    """Simulate one initial condition; returns one CSV row."""
    case, case_idx, scale_idx, mode, k, seed = task
    scale = SCALES[scale_idx]
    proto = build(case)
    rng = np.random.default_rng([seed, case_idx, scale_idx, k])
    x0 = rng.uniform(-scale, scale, (6, case.n))
    xh0 = rng.uniform(-scale, scale, (6, case.n))
    bound = float(proto.settling_bound)
    tight = float(getattr(proto, "remark1_bound", getattr(proto, "settling_bound_tight", float("nan"))))
    sampled = mode != "continuous"
    t_final = bound + (2.0 if sampled else 1.0)
    if case.n == 4:
        u0, dist = uni_u0, uni_d
    else:
        u0, dist = si_u0, si_d
    band = band_tolerance(case, mode)
    rounds = mode_rounds(case, mode)
    row: dict[str, Any] = {"protocol": case.name, "scale": scale, "mode": mode, "ic": k, "tol": TOL[mode],
                           "band_tol": band, "rounds": float("nan") if rounds is None else rounds}  # fmt: skip
    start = time.perf_counter()
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            res = proto.simulate(
                x0,
                np.array(case.leader_x0),
                t_final,
                leader_input=u0,
                disturbance=dist,
                xhat0=xh0,
                sample_period=SAMPLE_PERIOD if sampled else None,
                scheme="explicit" if mode == "sampled-explicit" else "implicit",
                rounds=rounds,
            )
        err = res.tracking_error()
        # a diverged sampled run (estimates overflowed; the agents then hold a zero input) has no band
        diverged = bool(res.meta.get("diverged", False))
        row.update(
            settling_time=res.settling_time(TOL[mode]),
            settling_time_band=res.settling_time(band) if np.isfinite(band) else float("nan"),
            observer_settling_time=res.observer_settling_time(TOL[mode]),
            final_error=float("inf") if diverged else float(err[-1].max()),
            steady_band=float("inf") if diverged else float(np.nanmax(err[res.t >= min(bound, res.t[-1])])),
            peak_abs_u=float(np.nanmax(np.abs(res.u))) if np.isfinite(res.u).any() else float("inf"),
            status="diverged" if diverged else "ok",
        )
    except Exception as exc:  # a run that fails is a result of the study, not a crash of it
        row.update(
            settling_time=float("inf"),
            settling_time_band=float("inf"),
            observer_settling_time=float("inf"),
            final_error=float("nan"),
            steady_band=float("nan"),
            peak_abs_u=float("nan"),
            status=f"error: {type(exc).__name__}: {exc}"[:200],
        )
    row.update(
        runtime_s=time.perf_counter() - start,
        bound=bound,
        tight_bound=tight,
        observer_time=float(proto.observer_time),
        max_abs_x0=float(np.abs(x0).max()),
        max_abs_xhat0=float(np.abs(xh0).max()),
    )
    return row


def chattering_rows() -> list[dict[str, Any]]:
    """Steady-state band ``max |x_i - x_0|``, same IC: 10 Hz (default rounds and one exchange) and continuous."""
    rows = []
    settings = (("sampled 10 Hz", SAMPLE_PERIOD, None, None, ("implicit", "explicit")),
                ("sampled 10 Hz, one exchange", SAMPLE_PERIOD, None, 1, ("implicit",)),
                ("continuous dt=1e-3", None, 1e-3, None, ("implicit", "explicit")))  # fmt: skip
    for case in _cases(False):
        proto = build(case)
        x0 = np.column_stack([np.linspace(-1, 1, 6)] + [np.zeros(6)] * (case.n - 1))
        t_final = proto.settling_bound + 6.0
        for mode, ts, dt, rounds, schemes in settings:
            for scheme in schemes:
                with warnings.catch_warnings(), np.errstate(all="ignore"):
                    warnings.simplefilter("ignore")
                    r = proto.simulate(x0, np.array(case.leader_x0), t_final, si_u0, si_d, sample_period=ts, dt=dt,
                                       scheme=scheme, rounds=rounds)  # fmt: skip
                err = r.tracking_error()
                win = r.t >= t_final - 5.0
                held = win[:-1]  # u[k] is held from t_k on
                if r.meta.get("diverged"):  # the estimates overflowed: no band (inf), as before the redesign
                    err = np.full_like(err, np.inf)
                rows.append(
                    {
                        "protocol": case.name,
                        "mode": mode,
                        "scheme": scheme,
                        "rounds": r.meta.get("rounds"),
                        "band_max": float(np.nanmax(err[win])) if np.isfinite(err[win]).all() else float("inf"),
                        "band_rms": float(np.sqrt(np.nanmean(err[win] ** 2))),
                        "peak_du": float(np.nanmax(np.abs(np.diff(r.u[held], axis=0))))
                        if np.isfinite(err).all()
                        else float("inf"),
                        "runtime_s": float(r.meta["runtime_s"]),
                    }
                )
    return rows


def _fmt(v: float) -> str:
    if not np.isfinite(v):
        return "inf"
    return f"{v:.3g}" if abs(v) < 1e3 else f"{v:.2e}"


def summarise(rows: list[dict[str, Any]]) -> tuple[str, list[dict[str, Any]]]:
    """Markdown table per protocol/mode/scale and the worst cases."""
    lines = [
        "| protocol | mode | scale | runs | settled | <= bound | median [s] | p95 [s] | max [s] | band tol "
        "| <= bound at band tol | max at band tol [s] | bound T [s] | tighter [s] | median runtime [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    worst = []
    keys = sorted({(r["protocol"], r["mode"]) for r in rows}, key=lambda k: (k[0], MODES.index(k[1])))
    for proto, mode in keys:
        sub_all = [r for r in rows if r["protocol"] == proto and r["mode"] == mode]
        for scale in SCALES:
            sub = [r for r in sub_all if r["scale"] == scale]
            if not sub:
                continue
            ts = np.array([r["settling_time"] for r in sub], dtype=float)
            fin = ts[np.isfinite(ts)]
            bound = sub[0]["bound"]
            band = float(sub[0].get("band_tol", float("nan")))
            tb = np.array([r.get("settling_time_band", float("nan")) for r in sub], dtype=float)
            band_cols = "- | - | -" if not np.isfinite(band) else \
                f"{band:.3g} | {int(np.sum(tb <= bound))}/{len(sub)} | {_fmt(tb.max())}"  # fmt: skip
            lines.append(
                f"| {proto} | {mode} | {scale:g} | {len(sub)} | {fin.size}/{len(sub)} | "
                f"{int(np.sum(ts <= bound))}/{len(sub)} | {_fmt(np.median(ts))} | "
                f"{_fmt(np.percentile(ts, 95))} | {_fmt(ts.max())} | {band_cols} | {bound:.3f} | "
                f"{sub[0]['tight_bound']:.3f} | {np.median([r['runtime_s'] for r in sub]):.2f} |"
            )
        ts_all = np.array([r["settling_time"] for r in sub_all], dtype=float)
        i = int(np.argmax(np.where(np.isfinite(ts_all), ts_all, np.inf)))
        worst.append(sub_all[i])
    return "\n".join(lines), worst


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    protos = sorted({r["protocol"] for r in rows})
    fig, axes = plt.subplots(len(protos), len(MODES), figsize=(4.2 * len(MODES), 3.2 * len(protos)), squeeze=False)
    for i, proto in enumerate(protos):
        for j, mode in enumerate(MODES):
            ax = axes[i][j]
            sub = [r for r in rows if r["protocol"] == proto and r["mode"] == mode]
            if not sub:
                ax.set_visible(False)
                continue
            bound = sub[0]["bound"]
            cap = 1.6 * bound
            for s_idx, scale in enumerate(SCALES):
                ts = np.array([r["settling_time"] for r in sub if r["scale"] == scale], dtype=float)
                if ts.size == 0:
                    continue
                shown = np.where(np.isfinite(ts), np.minimum(ts, cap), cap)
                jitter = np.random.default_rng(s_idx).uniform(-0.25, 0.25, ts.size)
                ax.scatter(s_idx + jitter, shown, s=6, alpha=0.5, c=np.where(np.isfinite(ts), "tab:blue", "tab:red"))
            ax.axhline(bound, color="tab:red", ls="--", lw=1, label=f"bound T = {bound:.2f} s")
            ax.axhline(sub[0]["tight_bound"], color="tab:green", ls=":", lw=1, label="tighter bound")
            ax.axhline(sub[0]["observer_time"], color="tab:gray", ls=":", lw=1, label="T_o")
            ax.set_xticks(range(len(SCALES)), [f"{s:g}" for s in SCALES])
            ax.set_ylim(0, cap * 1.05)
            ax.set_title(f"{proto}\n{mode} (tol {TOL[mode]:g})", fontsize=8)
            ax.set_xlabel("initial-condition scale")
            ax.set_ylabel("settling time [s] (red: not settled)")
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


_NUMERIC = ("scale", "tol", "band_tol", "rounds", "settling_time", "settling_time_band", "observer_settling_time",
            "final_error", "steady_band", "peak_abs_u", "runtime_s", "bound", "tight_bound", "observer_time",
            "max_abs_x0", "max_abs_xhat0")  # fmt: skip


def _kept_rows(path: Path, protocols: set[str], rerun: list[str]) -> list[dict[str, Any]]:
    """Rows of ``path`` for ``protocols`` whose mode is not rerun (numbers parsed back; missing columns NaN)."""
    if not path.exists():
        return []
    kept = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            if row["protocol"] not in protocols or row["mode"] in rerun:
                continue
            out: dict[str, Any] = dict(row)
            for key in _NUMERIC:
                out[key] = float(row.get(key) or "nan")
            if row["mode"] == "continuous" and not np.isfinite(out["band_tol"]):
                out["band_tol"], out["settling_time_band"] = out["tol"], out["settling_time"]
            out["ic"] = int(row["ic"])
            kept.append(out)
    return kept


def main(argv: list[str] | None = None) -> int:
    parser = experiment_parser(__doc__, out="docs/fixedtime", quick="a few initial conditions per cell", seed=20261213)
    parser.add_argument("--n", type=int, default=None, help="initial conditions per cell (default 100, quick 4)")
    parser.add_argument(
        "--n-continuous", type=int, default=None, help="initial conditions per continuous-mode cell (default --n)"
    )
    parser.add_argument(
        "--protocols", default="si,di,unicycle", help="comma-separated subset of si,di,unicycle (default all)"
    )
    parser.add_argument("--no-chattering", action="store_true", help="skip the chattering measurement")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma-separated subset of {','.join(MODES)}")
    parser.add_argument(
        "--merge", action="store_true", help="keep the other modes' rows of the existing montecarlo.csv in --out"
    )
    studies.add_arguments(parser)
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or set(modes) - set(MODES):
        parser.error(f"--modes must be a subset of {MODES}, got {args.modes!r}")
    n = args.n if args.n is not None else (4 if args.quick else 100)
    n_cont = args.n_continuous if args.n_continuous is not None else n
    wanted = {p.strip() for p in args.protocols.split(",")}
    with_uni = unicycle_available() and "unicycle" in wanted
    cases = [c for c in _cases(with_uni) if {1: "si", 2: "di", 4: "unicycle"}[c.n] in wanted]
    tasks = [
        (case, ci, si, mode, k, args.seed)
        for ci, case in enumerate(cases)
        for si in range(len(SCALES))
        for mode in modes
        for k in range(n_cont if mode == "continuous" else n)
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    report: dict[str, Any] = {}
    rows: list[dict[str, Any]] = studies.run(run_one, tasks, chunksize=4, desc="fixed-time Monte Carlo",
                                             report=report, **studies.options(args))  # fmt: skip
    wall = time.perf_counter() - start
    kept = _kept_rows(args.out / "montecarlo.csv", {c.name for c in cases}, modes) if args.merge else []
    rows = kept + rows
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(args.out / "montecarlo.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, restval="nan")
        writer.writeheader()
        writer.writerows(rows)
    chat = [] if args.no_chattering else chattering_rows()
    if chat:
        with open(args.out / "chattering.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(chat[0].keys()))
            writer.writeheader()
            writer.writerows(chat)
    table, worst = summarise(rows)
    head = "| protocol | mode | scheme | steady band max [x] | band rms | peak input jump | runtime [s] |"
    chat_table = "\n".join(
        [head, "|---|---|---|---|---|---|---|"]
        + [
            f"| {c['protocol']} | {c['mode']} | {c['scheme']} | {_fmt(c['band_max'])} | {_fmt(c['band_rms'])} | "
            f"{_fmt(c['peak_du'])} | {c['runtime_s']:.2f} |"
            for c in chat
        ]
    )
    worst_lines = "\n".join(
        f"- {w['protocol']}, {w['mode']}: settling {_fmt(w['settling_time'])} s (bound {w['bound']:.3f} s) "
        f"at scale {w['scale']:g}, IC #{w['ic']} (max |x_i(0)| = {_fmt(w['max_abs_x0'])}, "
        f"max |xhat_i(0)| = {_fmt(w['max_abs_xhat0'])}), status {w['status']}"
        for w in worst
    )
    (args.out / "montecarlo_table.md").write_text(
        f"{table}\n\nWorst cases:\n\n{worst_lines}\n\nChattering (same IC, last 5 s):\n\n{chat_table}\n"
    )
    plot(rows, args.out / "montecarlo.png")
    meta = {
        "script": "experiments/fixedtime_montecarlo.py",
        "seed": args.seed,
        "rerun_modes": modes,
        "kept_rows": len(kept),
        "kept_rows_note": "rows of the other modes read back from the previous montecarlo.csv (--merge)"
        if kept
        else None,
        "sampled_mode": "followers as agents of dmpc.fixedtime.agents in dmpc.simulate, exchanging "
        "their provisional estimates `rounds` times per sample (dmpc.strategies.ExchangeRounds)",
        "rounds": {c.name: {m: mode_rounds(c, m) for m in MODES if m != "continuous"} for c in cases},
        "band_tolerances": {c.name: {m: band_tolerance(c, m) for m in MODES if m != "continuous"} for c in cases},
        "n_per_cell": n,
        "n_per_continuous_cell": n_cont,
        "scales": SCALES,
        "modes": MODES,
        "tolerances": TOL,
        "sample_period": SAMPLE_PERIOD,
        "initial_conditions": "x_i(0) and xhat_i(0) i.i.d. uniform in [-scale, scale] per component",
        "horizon": "bound + 1 s (continuous), bound + 2 s (sampled)",
        "graph": "thesis_fig22_followers (SPEC section 6 stand-in for Fig. 2.2)",
        "cases": [c.__dict__ for c in cases],
        "leader_input": {"si/di": "0.1 sin t", "unicycle": "(0.1 sin t, -0.5 cos 0.5t)"},
        "disturbance": {"si/di": "0.2 sin t", "unicycle": "(0.2 sin x1, 0.3 exp(-t))"},
        "protocols": [c.name for c in cases],
        "workers": report.get("workers"),
        "runner": report,
        "cpu_count": os.cpu_count(),
        "wall_time_s": wall,
        "wall_time_covers": f"the {len(rows) - len(kept)} runs of the modes {modes}",
        "versions": versions(),
    }
    (args.out / "montecarlo_meta.json").write_text(json.dumps(to_jsonable(meta), indent=2))
    print(table)
    print(worst_lines)
    print(chat_table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
