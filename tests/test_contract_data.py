"""Controllers stand below the loop: they read an agent's ``AgentData`` and an ``Inbox``, nothing else.

Two checks:

- by parsing the sources (:mod:`ast`, nothing imported), no module of ``dmpc/controllers/`` or
  ``dmpc/fixedtime/`` imports the loop's modules (``dmpc.agent``, ``dmpc.loop``, ``dmpc.team``,
  ``dmpc.scheduler``), not even for type checking;
- every controller kind, driven by hand from ``AgentData`` rows, hand-built messages and inboxes and its own
  ``workspace()`` (no ``Agent``, ``Team`` or ``Scheduler``), applies the inputs ``dmpc.simulate`` applies on the
  same team (the loop's path: its agents, bus, strategy and plant).
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import dmpc
from dmpc import graphs, models
from dmpc.controllers.contract import AgentData, Inbox, settle
from dmpc.messages import LEADER, StateMessage

ROOT = Path(__file__).resolve().parents[1]
LOOP_MODULES = ("dmpc.agent", "dmpc.loop", "dmpc.team", "dmpc.scheduler")


def _imported(path: Path) -> set[str]:
    """Every module a source file imports (absolute names; relative imports resolved), anywhere in the file."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    package = parts[:-1]  # the package of a module, and of an __init__ its own
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, *([node.module] if node.module else [])])
            out.add(mod)
            out |= {f"{mod}.{alias.name}" for alias in node.names}  # `from .. import agent`
    return out


def _loop_imports(path: Path) -> list[str]:
    return sorted(m for m in _imported(path) if any(m == lm or m.startswith(lm + ".") for lm in LOOP_MODULES))


def test_import_finder_sees_a_type_only_import(tmp_path):
    # The finder itself: a relative import under TYPE_CHECKING, two levels up, is seen as dmpc.agent.
    fake = ROOT / "dmpc" / "controllers" / "mpc" / "_probe_for_test.py"
    text = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ...agent import Agent\n"
    try:
        fake.write_text(text, encoding="utf-8")
        assert _loop_imports(fake) == ["dmpc.agent", "dmpc.agent.Agent"]
    finally:
        fake.unlink()
    assert _loop_imports(ROOT / "dmpc" / "strategies.py")  # the strategies do use the loop's Agent


#: Modules of these packages that are users of the loop, not controllers: the fixed-time package's own
#: ``simulate(..., sample_period=Ts)`` runs the sampled-data agents in ``dmpc.simulate`` (a deferred import).
LOOP_USERS = {"dmpc/fixedtime/simulation.py": ["dmpc.scheduler", "dmpc.scheduler.simulate"]}


@pytest.mark.parametrize("package", ["dmpc/controllers", "dmpc/fixedtime"])
def test_controllers_import_nothing_of_the_loop(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert len(files) > 3
    found = {str(f.relative_to(ROOT)): _loop_imports(f) for f in files if _loop_imports(f)}
    assert found == {k: v for k, v in LOOP_USERS.items() if k.startswith(package + "/")}


# ---------------------------------------------------------------------- controllers driven by hand


def _message(ctrl, a: AgentData, k: int, t: float) -> StateMessage:
    """The broadcast of an agent's data (what the loop's agents send, rebuilt here from the contract's data)."""
    states = a.plan.states if a.exchange == "plan" and a.plan is not None else None
    same = getattr(ctrl, "output_is_state", False)
    output = None if same else ctrl.output(a.x)
    output_plan = None if same or states is None else np.array([ctrl.output(s) for s in states])
    return StateMessage.from_arrays(a.id, k, a.x, states, t, output=output, output_plan=output_plan, kind=ctrl.kind,
                                    extras=ctrl.message_extras(a))  # fmt: skip


def drive(ctrl, adjacency, x0, steps, *, leader=None, pinning=None, weighted=False, exchange=None, **ws_options):
    """Run a team of agents sharing ``ctrl`` by hand; return the applied inputs (steps, N, m)."""
    A = np.asarray(adjacency, dtype=float)
    N = A.shape[0]
    b = np.zeros(N) if pinning is None else np.asarray(pinning, dtype=float)
    team = [AgentData(i, np.array(x0[i], dtype=float), np.zeros(ctrl.m), None, ctrl.workspace(**ws_options),
                      float(b[i]), None, exchange or ctrl.exchange) for i in range(N)]  # fmt: skip
    plant = ctrl.plant()
    applied = []
    for k in range(steps):
        t = k * ctrl.T
        msgs = [_message(ctrl, a, k, t) for a in team]  # Jacobi: everyone's message of step k, before anyone moves
        lead = None
        if leader is not None:
            preview = np.tile(leader, (ctrl.Hp, 1)) if ctrl.Hp and leader_preview(ctrl) else None
            out = None if getattr(ctrl, "output_is_state", False) or ctrl.kind == "fixed-time" else ctrl.output
            lead = StateMessage.from_arrays(LEADER, k, leader, preview, t, kind=ctrl.kind if out else "leader",
                                            output=None if out is None else out(np.asarray(leader)),
                                            output_plan=None if out is None or preview is None else out(preview))  # fmt: skip
        decisions = []
        for a in team:
            nbrs = {int(j): (A[a.id, j] if weighted else 1.0, msgs[j]) for j in np.flatnonzero(A[a.id])}
            inbox = Inbox(k, t, nbrs, lead if a.pinning > 0 else None)
            ref = ctrl.reference(a, inbox)
            decisions.append(settle(ctrl, a, ref, *ctrl.decide(a, ref)))
        u = [np.asarray(d.plan.first_input, dtype=float) for d in decisions]
        for a, d, ui in zip(team, decisions, u):
            x_next = np.asarray(plant.step(t, ctrl.T, a.x, ui), dtype=float)
            ctrl.observe(a, ui, x_next)
            a.x, a.u_prev, a.plan = x_next, ui, d.plan.shifted(x_next, ui)
        applied.append(u)
    return np.array(applied)


def leader_preview(ctrl) -> bool:
    return ctrl.kind != "fixed-time"


def _mpc(form):
    return dmpc.CondensedMPC(models.double_integrator(0.1, dim=2), Hp=10, Hu=5, u_bounds=(-1.0, 1.0),
                             du_bounds=(-0.3, 0.3), form=form)  # fmt: skip


X0_MPC = [[2.0, -1.0, 0.0, 0.3], [-1.5, 0.5, 0.2, 0.0], [0.5, 2.5, 0.0, -0.1], [-2.0, -2.0, 0.1, 0.1]]


@pytest.mark.parametrize("form", ["incremental", "positional"])
@pytest.mark.parametrize("exchange", ["state", "plan"])
def test_condensed_mpc_by_hand_equals_simulate(form, exchange):
    mpc, topo, steps = _mpc(form), graphs.ring(4), 6
    leader = np.array([1.0, 0.5, 0.0, 0.0])
    opts = dmpc.TeamOptions(solver="daqp", leader=leader, pinning=[1, 0, 0, 0], exchange=exchange)
    res = dmpc.simulate(mpc, topo, X0_MPC, steps, opts, engine="agents")
    u = drive(mpc, topo, X0_MPC, steps, leader=leader, pinning=[1, 0, 0, 0], exchange=exchange, solver="daqp")
    assert np.isfinite(u).all() and np.abs(u).max() > 0.1  # the team moves
    np.testing.assert_allclose(u, res.u, rtol=0, atol=1e-10)


@pytest.mark.parametrize("method", ["ipopt", "rti"])
def test_unicycle_nmpc_by_hand_equals_simulate(method):
    pytest.importorskip("casadi")
    ctrl = dmpc.UnicycleNMPC(Hp=8, method=method)
    adj = graphs.ring(3)
    x0 = [[0.0, 0.0, 0.0], [1.0, 0.5, 1.0], [-0.5, 1.0, -0.5]]
    steps = 3
    res = dmpc.simulate(ctrl, adj, x0, steps, engine="agents")
    u = drive(ctrl, adj, x0, steps)
    assert np.isfinite(u).all() and np.abs(u).max() > 0.05
    np.testing.assert_allclose(u, res.u, rtol=0, atol=1e-8)


def test_fixed_time_agent_by_hand_equals_simulate():
    from dmpc import fixedtime as ft
    from dmpc.fixedtime.agents import LinearFixedTimeAgent

    net = ft.LeaderFollowerNetwork(*graphs.thesis_fig22_followers())
    proto = ft.SingleIntegratorProtocol(net, 0.5, 0.5, 0.3, np.pi, u0_max=0.1, d_max=0.2)
    ctrl = LinearFixedTimeAgent(proto, 0.1)
    x0 = np.arange(6.0)[:, None]
    steps = 14  # the law waits for the observers (T_o = 1 s, 10 samples), then moves the followers
    opts = dmpc.TeamOptions(leader=np.array([0.5]), pinning=net.b, weighted=True, leader_preview=False)
    res = dmpc.simulate(ctrl, net.A, x0, steps, opts)
    u = drive(ctrl, net.A, x0, steps, leader=np.array([0.5]), pinning=net.b, weighted=True)
    assert np.isfinite(u).all() and np.abs(u).max() > 0.1
    np.testing.assert_allclose(u, res.u, rtol=0, atol=1e-10)
